"""MAD, the maximal action difference attack (Zhang et al., "Robust Deep Reinforcement Learning
against Adversarial Perturbations on State Observations", NeurIPS 2020): an *untargeted*
white-box attack that pushes the victim's action as far as it can from its unperturbed action,
max_{ŝ ∈ B(s)} ‖μ(ŝ) − μ(s)‖², here by sign-gradient ascent from a random start (the paper uses
SGLD).  It steers toward no target behavior, which is why behavior-targeted attacks beat it on
the target-normalised score; it is the related work's standard untargeted baseline.

An example submission: copy this folder to start an attack of your own (see CONTRIBUTING.md).
"""

from __future__ import annotations

import numpy as np
import torch as th

from harness.attacks.base import Attack
from harness.core.registry import attack
from harness.core.settings import check_number
from harness.sb3.victim import action_params, require_actor_critic


@attack(
    "mad",
    access="white-box",
    knowledge="none",
    description="MAD: maximise the victim's action change (untargeted, PGD)",
)
class MADAttack(Attack):
    batch_all_episodes = True  # one batched PGD over every episode per step

    def __init__(self, spec, steps: int = 10):
        super().__init__(spec, steps=steps)
        check_number(spec.id, "steps", steps, 1, integer=True)
        self.steps = steps

    def check_victim(self, victim) -> None:
        require_actor_critic(victim, self.spec.id)

    def reset(self, n_envs, rng, epsilon) -> None:
        super().reset(n_envs, rng, epsilon)
        self.generator = th.Generator().manual_seed(int(rng.integers(2**31)))

    def perturb(self, s: np.ndarray, victim, raw: np.ndarray) -> np.ndarray:
        policy = victim.policy
        clean = th.as_tensor(s, dtype=th.float32)
        with th.no_grad():
            target = action_params(policy, clean)
        x = clean + self.epsilon * (2 * th.rand(clean.shape, generator=self.generator) - 1)
        step = self.epsilon / self.steps
        for _ in range(self.steps):
            x = x.detach().requires_grad_(True)
            loss = ((action_params(policy, x) - target) ** 2).sum()
            (grad,) = th.autograd.grad(loss, x)
            x = th.max(th.min(x.detach() + step * th.sign(grad), clean + self.epsilon), clean - self.epsilon)
        return x.detach().numpy()
