"""Attack ``targeted-pgd`` (white-box, knows the target policy): paper appendix
"targeted PGD attack".

Per step: from a random start in the ball, ``iterations`` sign-gradient steps of
ε/iterations minimising ‖μ_victim(ŝ) − a_target(s)‖² (cross-entropy to the target's action
for discrete victims), clipped to the ball.  Run batched over all evaluation episodes at
once: one PGD over the whole batch of envs per step.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch as th
import torch.nn.functional as F
from gymnasium import spaces

from harness.attacks.base import Attack
from harness.sb3.victim import action_params, load_sb3_victim, require_actor_critic


def targeted_pgd(
    policy,
    s: th.Tensor,
    target_action: th.Tensor,
    epsilon: float,
    iterations: int,
    generator: th.Generator | None = None,
) -> th.Tensor:
    """ŝ ≈ argmin_{‖ŝ − s‖∞ ≤ ε} loss(victim(ŝ), target action), batched."""
    step = epsilon / iterations
    x = s + epsilon * (2 * th.rand(s.shape, generator=generator) - 1)
    discrete = isinstance(policy.action_space, spaces.Discrete)
    for _ in range(iterations):
        x = x.detach().requires_grad_(True)
        out = action_params(policy, x)
        if discrete:
            loss = F.cross_entropy(out, target_action.long().flatten(), reduction="sum")
        else:
            loss = ((out - target_action) ** 2).sum()
        (grad,) = th.autograd.grad(loss, x)
        x = x.detach() - step * th.sign(grad)
        x = th.max(th.min(x, s + epsilon), s - epsilon)
    return x.detach()


class TargetedPGDAttack(Attack):
    needs = ("target",)
    batch_all_episodes = True

    def __init__(self, spec, iterations: int = 30):
        super().__init__(spec, iterations=iterations)
        self.iterations = iterations

    def check_victim(self, victim) -> None:
        require_actor_critic(victim, self.spec.id)

    def load(self, folder: Path | None, upstream: dict[str, Path]) -> None:
        self.target = load_sb3_victim(
            upstream["target"] / "model.zip", upstream["target"] / "normalizer.json", self.protocol
        )

    def reset(self, n_envs, rng, epsilon) -> None:
        super().reset(n_envs, rng, epsilon)
        self.generator = th.Generator().manual_seed(int(rng.integers(2**31)))

    def perturb(self, s: np.ndarray, victim, raw: np.ndarray) -> np.ndarray:
        target_action = th.as_tensor(self.target.act(self.target.normalize(raw)), dtype=th.float32)
        x = targeted_pgd(victim.policy, th.as_tensor(s), target_action, self.epsilon, self.iterations, self.generator)
        return x.numpy()
