"""The smoothing regulariser R = mean_i w_{t_i} · max_{ŝ ∈ B_ε(s_i)} KL(π(·|s_i) ‖ π(·|ŝ)).

TDRT weights w_t = γ^t; SA-PPO w_t = 1 (paper §Defense method).  The inner maximisation is
sign-PGD (``pgd``) or an upper bound (:mod:`.bounds`).
"""

from __future__ import annotations

import dataclasses

import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy

from harness.core.settings import check_choice, check_number
from harness.defenses.smoothing.bounds import bound_kl
from harness.sb3.victim import action_params


def policy_kl(policy: ActorCriticPolicy, clean: th.Tensor, perturbed: th.Tensor) -> th.Tensor:
    """Per-sample D_KL(π(·|s) ‖ π(·|ŝ)) from action parameters; ``clean`` must be detached."""
    if isinstance(policy.action_space, spaces.Discrete):
        log_p = F.log_softmax(clean, dim=-1)
        return (log_p.exp() * (log_p - F.log_softmax(perturbed, dim=-1))).sum(-1)
    var = th.exp(2 * policy.log_std.detach())
    return ((perturbed - clean) ** 2 / (2 * var)).sum(-1)


def pgd_max_kl(
    policy: ActorCriticPolicy, obs: th.Tensor, clean: th.Tensor, epsilon: float, steps: int = 10, noise: float = 1e-6
) -> th.Tensor:
    """ŝ ≈ argmax_{‖ŝ − s‖∞ ≤ ε} KL: random corner start, then ``steps`` sign steps of ε/steps.

    Gradients are taken with respect to ŝ only (``autograd.grad``), so the search leaves no
    gradient on the policy's parameters.  ``obs`` and ``clean`` are left unchanged; the step's
    arithmetic runs in place, as on image batches the temporaries cost as much as the backward.
    """
    step = epsilon / steps
    low, high = obs - epsilon, obs + epsilon
    x = obs + step * th.sign(th.rand_like(obs) - 0.5)
    for _ in range(steps):
        x = x.detach().requires_grad_(True)
        kl = policy_kl(policy, clean, action_params(policy, x)).sum()
        (grad,) = th.autograd.grad(kl, x)
        with th.no_grad():
            direction = th.randn_like(grad).mul_(noise).add_(grad).sign_().mul_(step)
            x = x.detach().add_(direction).clamp_(low, high)
    return x.detach()


@dataclasses.dataclass(frozen=True)
class SmoothingConfig:
    weighting: str = "discounted"  # "discounted" (TDRT: w_t = γ^t) or "uniform" (SA-PPO: w_t = 1)
    lam: float = 0.3  # λ, the regulariser's coefficient (paper: 0.3 on Meta-World)
    epsilon: float = 0.3  # the defender's ball radius (normalised observation units)
    eps_ramp: float = 0.75  # ε grows linearly from 0 over this fraction of training
    solver: str = "pgd"  # "pgd", "ibp" or "crown-ibp"
    pgd_steps: int = 10  # K
    discount: float | None = None  # γ in w_t; None = the PPO discount

    def __post_init__(self):
        check_choice(None, "weighting", self.weighting, ("discounted", "uniform"))
        check_choice(None, "solver", self.solver, ("pgd", "ibp", "crown-ibp"))

        def number(name, low, high=None, integer=False, optional=False):
            check_number(None, name, getattr(self, name), low, high, integer=integer, optional=optional)

        number("lam", 0)
        number("epsilon", 0)
        number("eps_ramp", 0, 1)
        number("pgd_steps", 1, integer=True)
        number("discount", 0, 1, optional=True)


def smoothing_weights(timesteps: th.Tensor, weighting: str, discount: float) -> th.Tensor:
    if weighting == "uniform":
        return th.ones_like(timesteps)
    return discount**timesteps


def smoothing_regularizer(
    policy: ActorCriticPolicy,
    obs: th.Tensor,
    timesteps: th.Tensor,
    cfg: SmoothingConfig,
    epsilon: float,
    discount: float,
    beta: float = 1.0,
    weights: th.Tensor | None = None,
) -> th.Tensor:
    """R = mean_i w_{t_i} · max_ŝ KL(π(·|s_i) ‖ π(·|ŝ)) for one minibatch (differentiable).

    ``beta`` mixes IBP into CROWN-IBP for ``solver="crown-ibp"`` (ramped 0 → 1 in training).
    ``weights`` (one per state) replace the timestep weights (WocaR's state-importance weights).
    """
    if epsilon <= 0:
        return th.zeros((), device=obs.device)
    obs = obs.float()  # buffers keep the env's dtype (Meta-World: float64)
    with th.no_grad():
        clean = action_params(policy, obs)
    if cfg.solver == "pgd":
        s_hat = pgd_max_kl(policy, obs, clean, epsilon, cfg.pgd_steps)
        kl = policy_kl(policy, clean, action_params(policy, s_hat))
    else:
        kl = bound_kl(policy, obs, clean, epsilon, cfg.solver, beta)
    if weights is None:
        weights = smoothing_weights(timesteps, cfg.weighting, discount)
    return (weights * kl).mean()
