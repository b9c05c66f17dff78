"""Attack ``sa-rl`` (black-box, knows the adversary's reward): an adversary policy trained
with PPO on M̂ (paper Theorem 1) with the adversary task's reward.

The adversary observes the victim-normalised true state s and outputs a ∈ [-1, 1]^d;
the falsified observation is ŝ = s + ε·a.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3 import PPO

from harness.attacks.base import Attack, FitContext
from harness.attacks.learned import adversary_hyperparameters, exploration_key, falsify, noise_beta, train_ppo_adversary


class SARLAttack(Attack):
    needs_fit = True
    SETTINGS = ("noise_beta",)

    def __init__(self, spec, ppo: dict[str, Any] | None = None, **config: Any):
        super().__init__(spec, ppo=ppo or {}, **config)
        noise_beta(spec.id, self.config)

    def cache_config(self, scenario) -> dict[str, Any]:
        return {
            "ppo": adversary_hyperparameters(scenario.family, self.config["ppo"]),
            **exploration_key(self.spec.id, self.config),
        }

    def fit(self, ctx: FitContext) -> dict[str, Any]:
        hp = adversary_hyperparameters(ctx.scenario.family, self.config["ppo"])
        mhat = ctx.mhat(hp["n_envs"])
        _, meta = train_ppo_adversary(ctx, mhat, hp, "fit sa-rl adversary", beta=noise_beta(self.spec.id, self.config))
        meta["ball_violations"] = mhat.ball.violations
        return meta

    def load(self, folder: Path | None, upstream: dict[str, Path]) -> None:
        assert folder is not None
        self.adversary = PPO.load(folder / "adversary.zip", device="cpu")

    def perturb(self, s: np.ndarray, victim, raw: np.ndarray) -> np.ndarray:
        return falsify(self.adversary, s, self.epsilon)
