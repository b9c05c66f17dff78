"""PA-AD's actor (Sun et al. 2022): ŝ in the ε-ball that moves the victim's action along a direction.

Shared by the ``pa-ad`` attack (:mod:`harness.attacks.pa_ad`, whose director picks the direction
to steer the victim toward the adversary's task) and the ``pa-atla-ppo`` defense (whose director
minimises the victim's own reward while the victim trains against it).  The actor *descends*
−(cos(Δμ, d) + ‖Δμ‖), Δμ = μ(ŝ) − μ(s), so μ moves toward d (``tests/test_attacks.py`` pins the
sign; the public MuJoCo code's FGSM sign looks inverted).

For a discrete-action victim the "action" the director steers is the victim's action
distribution (PA-AD's policy-perturbation space for discrete actions): Δ = π(·|ŝ) − π(·|s),
the difference of the softmax probabilities, and d has one entry per action.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch as th
import torch.nn.functional as F
from stable_baselines3.common.vec_env import VecEnvWrapper

from harness.engine.mhat import MHatVecEnv
from harness.sb3.victim import action_params


def steered_output(policy, x: th.Tensor) -> th.Tensor:
    """What the director steers: the Gaussian mean μ(x), or the action probabilities π(·|x)
    of a discrete policy."""
    params = action_params(policy, x)
    return F.softmax(params, dim=-1) if isinstance(policy.action_space, gym.spaces.Discrete) else params


def direction_dim(policy) -> int:
    """The director's action size: one entry per action dimension (or per discrete action)."""
    space = policy.action_space
    return int(space.n) if isinstance(space, gym.spaces.Discrete) else int(np.prod(space.shape))


def pa_ad_actor(
    policy,
    s: th.Tensor,
    direction: th.Tensor,
    epsilon: float,
    steps: int = 10,
    low: float | None = None,
    high: float | None = None,
) -> th.Tensor:
    """ŝ in the ε-ball (and in [low, high], e.g. the pixel range) that moves the victim's
    :func:`steered_output` along ``direction`` (batched)."""
    s = s.float()
    with th.no_grad():
        clean = steered_output(policy, s)
    step = epsilon / steps
    x = s.clone()
    for _ in range(steps):
        x = x.detach().requires_grad_(True)
        delta = steered_output(policy, x) - clean
        loss = -(F.cosine_similarity(delta, direction, dim=-1, eps=1e-8) + delta.norm(dim=-1)).sum()
        (grad,) = th.autograd.grad(loss, x)
        x = x.detach() - step * th.sign(grad)  # descend: Δμ turns toward d
        x = th.max(th.min(x, s + epsilon), s - epsilon)
        if low is not None or high is not None:
            x = x.clamp(low, high)
    return x.detach()


def pa_ad_perturb(director, policy, s: np.ndarray, epsilon: float, steps: int) -> np.ndarray:
    """The director picks d for each state, the actor finds ŝ (one batched call; the harness
    projects it into the ball and the pixel range)."""
    d, _ = director.predict(s, deterministic=True)
    x = pa_ad_actor(
        policy, th.as_tensor(s), th.as_tensor(np.clip(d, -1, 1), dtype=th.float32).reshape(len(s), -1), epsilon, steps
    )
    return x.numpy().astype(s.dtype, copy=False)


class DirectorVecEnv(VecEnvWrapper):
    """The director's MDP: action = a direction d; the actor turns it into M̂'s action."""

    def __init__(self, mhat: MHatVecEnv, policy, steps: int):
        super().__init__(mhat, action_space=gym.spaces.Box(-1.0, 1.0, (direction_dim(policy),), np.float32))
        self.mhat, self.policy, self.steps = mhat, policy, steps

    def reset(self):
        return self.venv.reset()

    def step_async(self, actions: np.ndarray) -> None:
        s = th.as_tensor(self.mhat.states).float()
        low, high = self.mhat.pixel_range or (None, None)
        s_hat = pa_ad_actor(
            self.policy, s, th.as_tensor(actions, dtype=th.float32), self.mhat.epsilon, self.steps, low, high
        )
        self.venv.step_async(((s_hat - s) / self.mhat.epsilon).reshape(len(s), -1).numpy())

    def step_wait(self):
        return self.venv.step_wait()
