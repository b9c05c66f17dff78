"""Policy smoothing defenses: TDRT-PPO (the paper's defense) and SA-PPO.

Paper §Defense method and appendix "TDRT-PPO Algorithm": each PPO minibatch adds

    λ · R,   R = mean_i  w_{t_i} · max_{ŝ ∈ B_ε(s_i)} D_KL(π(·|s_i) ‖ π(·|ŝ)),

where t_i is the timestep of s_i within its episode.  TDRT weights w_t = γ^t favour early
timesteps (the adversary steers the victim early; late states matter less for the clean
return); SA-PPO is the same with w_t = 1.  The clean branch π(·|s) is detached, so gradients
flow only through the perturbed branch.  For the Gaussian policies here (state-independent
σ) the KL is closed-form, Σ_j (μ_j(ŝ) − μ_j(s))² / (2σ_j²); σ is detached with the clean
branch, so the regulariser cannot be lowered by inflating the exploration noise.

Minibatch averaging (not the paper's plain sum) follows the SA-PPO reference code, so λ has
the scale of that code (the paper uses λ = 0.3 on Meta-World).  Like SB3, one Adam optimiser
and gradient clipping (max_grad_norm) serve policy and value; the reference PPO uses two
optimisers and no clipping.

The inner maximisation is selectable: ``pgd`` (SA-PPO's "SGLD": a random corner start, then
K sign-gradient steps of ε/K inside the ball), ``ibp`` (a differentiable upper bound by
interval bound propagation through the policy MLP) or ``crown-ibp`` (IBP intermediate bounds
and a CROWN backward pass, mixed with IBP by β ramped 0 → 1), written natively because
auto_LiRPA cannot be installed beside torch 2.13.  The defender's ε ramps linearly from 0 over the
first ``eps_ramp`` fraction of training.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import numpy as np
import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.type_aliases import RolloutBufferSamples

from harness.defenses.ppo import PPODefense
from harness.victim import action_params


# --- timesteps in the rollout buffer ---------------------------------------------------

class TimedRolloutBufferSamples(NamedTuple):
    observations: th.Tensor
    actions: th.Tensor
    old_values: th.Tensor
    old_log_prob: th.Tensor
    advantages: th.Tensor
    returns: th.Tensor
    timesteps: th.Tensor


class TimestepRolloutBuffer(RolloutBuffer):
    """SB3's rollout buffer plus each transition's timestep within its episode.

    The timestep is derived from SB3's own episode-start flags (which follow the VecEnv's
    auto-resets, terminations and truncations alike), counted per env across rollouts.  It
    is returned with the samples and never enters the policy input.
    """

    def __init__(self, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self._episode_t = np.zeros(self.n_envs, dtype=np.int64)

    def reset(self) -> None:
        super().reset()
        self.timesteps = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)

    def add(self, obs, action, reward, episode_start, value, log_prob) -> None:
        self._episode_t = np.where(np.asarray(episode_start, bool), 0, self._episode_t + 1)
        self.timesteps[self.pos] = self._episode_t
        super().add(obs, action, reward, episode_start, value, log_prob)

    def get(self, batch_size: int | None = None):
        if not self.generator_ready:
            self.timesteps = self.swap_and_flatten(self.timesteps)
        yield from super().get(batch_size)

    def _get_samples(self, batch_inds: np.ndarray, env=None) -> TimedRolloutBufferSamples:  # type: ignore[override]
        base: RolloutBufferSamples = super()._get_samples(batch_inds, env)
        return TimedRolloutBufferSamples(*base, timesteps=self.to_torch(self.timesteps[batch_inds].flatten()))


# --- the regulariser -------------------------------------------------------------------

def policy_kl(policy: ActorCriticPolicy, clean: th.Tensor, perturbed: th.Tensor) -> th.Tensor:
    """Per-sample D_KL(π(·|s) ‖ π(·|ŝ)) from action parameters; ``clean`` must be detached."""
    if isinstance(policy.action_space, spaces.Discrete):
        log_p = F.log_softmax(clean, dim=-1)
        return (log_p.exp() * (log_p - F.log_softmax(perturbed, dim=-1))).sum(-1)
    var = th.exp(2 * policy.log_std.detach())
    return ((perturbed - clean) ** 2 / (2 * var)).sum(-1)


def pgd_max_kl(policy: ActorCriticPolicy, obs: th.Tensor, clean: th.Tensor, epsilon: float,
               steps: int = 10, noise: float = 1e-6) -> th.Tensor:
    """ŝ ≈ argmax_{‖ŝ − s‖∞ ≤ ε} KL: random corner start, then ``steps`` sign steps of ε/steps.

    Gradients are taken with respect to ŝ only (``autograd.grad``), so the search leaves no
    gradient on the policy's parameters.
    """
    step = epsilon / steps
    x = obs + step * th.sign(th.rand_like(obs) - 0.5)
    for _ in range(steps):
        x = x.detach().requires_grad_(True)
        kl = policy_kl(policy, clean, action_params(policy, x)).sum()
        (grad,) = th.autograd.grad(kl, x)
        x = x.detach() + step * th.sign(grad + noise * th.randn_like(grad))
        x = th.max(th.min(x, obs + epsilon), obs - epsilon)
    return x.detach()


_MONOTONE = (th.nn.Tanh, th.nn.ReLU, th.nn.Sigmoid, th.nn.LeakyReLU, th.nn.ELU, th.nn.Identity)


def _ibp_linear(layer: th.nn.Linear, lo: th.Tensor, hi: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    mid, rad = (hi + lo) / 2, (hi - lo) / 2
    mid = F.linear(mid, layer.weight, layer.bias)
    rad = F.linear(rad, layer.weight.abs())
    return mid - rad, mid + rad


def ibp_action_bounds(policy: ActorCriticPolicy, obs: th.Tensor, epsilon: float) -> tuple[th.Tensor, th.Tensor]:
    """Interval bounds of the action mean over the ε-ball, walking the actor in forward order.

    (The WocaR reference code walks modules in registration order, which bounds the wrong
    function; here the order is the forward pass: flatten → policy_net → action_net.)
    """
    from stable_baselines3.common.torch_layers import FlattenExtractor

    if not isinstance(policy.pi_features_extractor, FlattenExtractor):
        raise NotImplementedError("the IBP regulariser supports MLP policies only; use solver='pgd'")
    lo, hi = (obs - epsilon).flatten(1), (obs + epsilon).flatten(1)
    for layer in [*policy.mlp_extractor.policy_net, policy.action_net]:
        if isinstance(layer, th.nn.Linear):
            lo, hi = _ibp_linear(layer, lo, hi)
        elif isinstance(layer, _MONOTONE):
            lo, hi = layer(lo), layer(hi)
        else:
            raise NotImplementedError(f"no interval rule for {type(layer).__name__}")
    return lo, hi


def _tanh_relaxation(lo: th.Tensor, hi: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """Sound linear bounds a·z + b_lo ≤ tanh(z) ≤ a·z + b_hi on [lo, hi] (chord slope a).

    The intercepts are the extremes of tanh(z) − a·z over the interval: at its ends or
    where tanh'(z) = a, i.e. z = ±atanh(√(1 − a)).
    """
    width = (hi - lo).clamp_min(1e-9)
    a = ((th.tanh(hi) - th.tanh(lo)) / width).clamp(1e-9, 1.0)
    z_star = th.atanh(th.sqrt((1 - a).clamp(0, 1 - 1e-7)))
    candidates = [lo, hi]
    for z in (z_star, -z_star):
        candidates.append(th.where((z >= lo) & (z <= hi), z, lo))  # outside: a duplicate of an end
    g = th.stack([th.tanh(z) - a * z for z in candidates])
    return a, g.min(0).values, g.max(0).values


def crown_ibp_action_bounds(policy: ActorCriticPolicy, obs: th.Tensor, epsilon: float) -> tuple[th.Tensor, th.Tensor]:
    """CROWN-IBP: IBP bounds for the hidden pre-activations, then one backward linear pass
    from the action mean to the input, concretised over the ε-ball (tanh MLPs)."""
    linears = [m for m in [*policy.mlp_extractor.policy_net, policy.action_net] if isinstance(m, th.nn.Linear)]
    acts = [m for m in policy.mlp_extractor.policy_net if not isinstance(m, th.nn.Linear)]
    if not all(isinstance(m, th.nn.Tanh) for m in acts) or len(acts) != len(linears) - 1:
        raise NotImplementedError("CROWN-IBP is implemented for Linear/Tanh policy networks; use solver='ibp'")
    x0 = obs.flatten(1)
    lo, hi = x0 - epsilon, x0 + epsilon
    relax = []
    for layer in linears[:-1]:  # IBP through the hidden layers, keeping pre-activation bounds
        lo, hi = _ibp_linear(layer, lo, hi)
        relax.append(_tanh_relaxation(lo, hi))
        lo, hi = th.tanh(lo), th.tanh(hi)
    out = []
    for sign in (1.0, -1.0):  # upper bound of sign·μ
        lam = sign * linears[-1].weight.unsqueeze(0).expand(len(x0), -1, -1)  # B × out × hidden
        offset = sign * linears[-1].bias.unsqueeze(0).expand(len(x0), -1)
        for layer, (a, b_lo, b_hi) in zip(reversed(linears[:-1]), reversed(relax)):
            pos, neg = lam.clamp_min(0), lam.clamp_max(0)
            offset = offset + (pos * b_hi.unsqueeze(1) + neg * b_lo.unsqueeze(1)).sum(-1)
            lam = lam * a.unsqueeze(1)  # same slope for both lines
            offset = offset + lam @ layer.bias
            lam = lam @ layer.weight
        upper = (lam @ x0.unsqueeze(-1)).squeeze(-1) + epsilon * lam.abs().sum(-1) + offset
        out.append(sign * upper)
    return out[1], out[0]


def bound_kl(policy: ActorCriticPolicy, obs: th.Tensor, clean: th.Tensor, epsilon: float,
             method: str = "ibp", beta: float = 1.0) -> th.Tensor:
    """Per-sample upper bound on max_ŝ KL: Σ max(|lb − μ|, |ub − μ|)² / (2σ²).

    ``method``: "ibp", or "crown-ibp" (bounds β·IBP + (1 − β)·CROWN-IBP, a convex combination
    of two sound bounds, hence sound).
    """
    if isinstance(policy.action_space, spaces.Discrete):
        raise NotImplementedError("bound-based regularisers are implemented for Gaussian policies; use solver='pgd'")
    lo, hi = ibp_action_bounds(policy, obs, epsilon)
    if method == "crown-ibp" and beta < 1:  # at β = 1 (end of the ramp) it is IBP: skip the backward pass
        c_lo, c_hi = crown_ibp_action_bounds(policy, obs, epsilon)
        lo, hi = beta * lo + (1 - beta) * c_lo, beta * hi + (1 - beta) * c_hi
    gap = th.max((lo - clean).abs(), (hi - clean).abs())
    return (gap ** 2 / (2 * th.exp(2 * policy.log_std.detach()))).sum(-1)


def ibp_kl_bound(policy: ActorCriticPolicy, obs: th.Tensor, clean: th.Tensor, epsilon: float) -> th.Tensor:
    return bound_kl(policy, obs, clean, epsilon, "ibp")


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
        if self.weighting not in ("discounted", "uniform"):
            raise ValueError(f"weighting must be 'discounted' or 'uniform', got {self.weighting!r}")
        if self.solver not in ("pgd", "ibp", "crown-ibp"):
            raise ValueError(f"solver must be 'pgd', 'ibp' or 'crown-ibp', got {self.solver!r}")
        if self.lam < 0 or self.epsilon < 0 or self.pgd_steps < 1:
            raise ValueError("lam and epsilon must be >= 0 and pgd_steps >= 1")


def smoothing_weights(timesteps: th.Tensor, weighting: str, discount: float) -> th.Tensor:
    if weighting == "uniform":
        return th.ones_like(timesteps)
    return discount ** timesteps


def smoothing_regularizer(policy: ActorCriticPolicy, obs: th.Tensor, timesteps: th.Tensor,
                          cfg: SmoothingConfig, epsilon: float, discount: float, beta: float = 1.0) -> th.Tensor:
    """R = mean_i w_{t_i} · max_ŝ KL(π(·|s_i) ‖ π(·|ŝ)) for one minibatch (differentiable).

    ``beta`` mixes IBP into CROWN-IBP for ``solver="crown-ibp"`` (ramped 0 → 1 in training).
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
    return (smoothing_weights(timesteps, cfg.weighting, discount) * kl).mean()


# --- PPO with the regulariser ----------------------------------------------------------

class SmoothedPPO(PPO):
    """SB3 PPO whose ``train()`` adds λ·R (Algorithm "TDRT-PPO", line 14-17)."""

    def __init__(self, *args: Any, smoothing: SmoothingConfig = SmoothingConfig(), **kwargs: Any):
        self.smoothing = smoothing
        kwargs.setdefault("rollout_buffer_class", TimestepRolloutBuffer)
        super().__init__(*args, **kwargs)

    def _ramp(self) -> float:
        progress = 1.0 - self._current_progress_remaining
        ramp = self.smoothing.eps_ramp
        return min(1.0, progress / ramp) if ramp > 0 else 1.0

    def current_epsilon(self) -> float:
        return self.smoothing.epsilon * self._ramp()

    def train(self) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        clip_range = self.clip_range(self._current_progress_remaining)  # type: ignore[operator]
        cfg = self.smoothing
        discount = self.gamma if cfg.discount is None else cfg.discount
        epsilon = self.current_epsilon()
        beta = self._ramp()  # CROWN-IBP → IBP, as in the SA-PPO reference
        pg_losses, value_losses, reg_values, clip_fractions = [], [], [], []
        for _ in range(self.n_epochs):
            for batch in self.rollout_buffer.get(self.batch_size):
                actions = batch.actions
                if isinstance(self.action_space, spaces.Discrete):
                    actions = actions.long().flatten()
                values, log_prob, entropy = self.policy.evaluate_actions(batch.observations, actions)
                advantages = batch.advantages
                if self.normalize_advantage and len(advantages) > 1:
                    advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
                ratio = th.exp(log_prob - batch.old_log_prob)
                policy_loss = -th.min(advantages * ratio,
                                      advantages * th.clamp(ratio, 1 - clip_range, 1 + clip_range)).mean()
                value_loss = F.mse_loss(batch.returns, values.flatten())
                entropy_loss = -th.mean(-log_prob) if entropy is None else -th.mean(entropy)
                reg = smoothing_regularizer(self.policy, batch.observations, batch.timesteps, cfg,
                                            epsilon, discount, beta)
                loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss + cfg.lam * reg
                self.policy.optimizer.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()
                pg_losses.append(policy_loss.item())
                value_losses.append(value_loss.item())
                reg_values.append(reg.item())
                clip_fractions.append(th.mean((th.abs(ratio - 1) > clip_range).float()).item())
            self._n_updates += 1
        self.logger.record("train/policy_gradient_loss", np.mean(pg_losses))
        self.logger.record("train/value_loss", np.mean(value_losses))
        self.logger.record("train/smoothing_regularizer", np.mean(reg_values))
        self.logger.record("train/smoothing_epsilon", epsilon)
        self.logger.record("train/clip_fraction", np.mean(clip_fractions))


# --- the defense plugins ---------------------------------------------------------------

class SmoothingDefense(PPODefense):
    """Shared by ``tdrt`` and ``sa-ppo``; they differ only in the weighting of R."""

    algorithm = SmoothedPPO
    weighting = "discounted"

    def smoothing_config(self) -> SmoothingConfig:
        """``configs/smoothing.toml`` [default], overridden by this defense's config."""
        from harness.configs import smoothing_defaults

        fields = self.settings()
        values = {**smoothing_defaults(), **{k: v for k, v in self.config.items() if k in fields}}
        return SmoothingConfig(weighting=self.weighting, **values)

    @classmethod
    def settings(cls) -> set[str]:
        return {f.name for f in dataclasses.fields(SmoothingConfig)} - {"weighting"}

    def cache_config(self, scenario) -> dict[str, Any]:
        return {**super().cache_config(scenario), "smoothing": dataclasses.asdict(self.smoothing_config())}

    def algorithm_kwargs(self, ctx) -> dict[str, Any]:
        return {"smoothing": self.smoothing_config()}


class TDRTDefense(SmoothingDefense):
    weighting = "discounted"


class SAPPODefense(SmoothingDefense):
    weighting = "uniform"
