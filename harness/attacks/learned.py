"""Shared pieces of the attacks that learn an adversary with PPO on M̂ (SA-RL, PA-AD)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from harness.attacks.base import FitContext
from harness.sb3.build import ppo_hyperparameters, ppo_kwargs
from harness.sb3.progress import TqdmCallback


def adversary_hyperparameters(family: str, overrides: dict[str, Any]) -> dict[str, Any]:
    """The victim recipe for the family (REFERENCE-NOTES), with the attack's overrides.

    Adversaries act on M̂, whose observations are flat vectors, so their policy is an MLP
    whatever the victim's is."""
    return {**ppo_hyperparameters(family, overrides), "policy": "MlpPolicy"}


def make_ppo_adversary(env: VecEnv, hp: dict[str, Any], seed: int) -> PPO:
    return PPO(**ppo_kwargs(hp, env, seed))


def train_ppo_adversary(ctx: FitContext, venv: VecEnv, hp: dict[str, Any], desc: str) -> tuple[PPO, dict[str, Any]]:
    """PPO on ``venv`` (M̂ or a wrapper of it) with reward normalisation, for adversary_steps."""
    env = VecNormalize(venv, norm_obs=False, norm_reward=True, gamma=hp["gamma"])
    model = make_ppo_adversary(env, hp, ctx.seed)
    steps = ctx.budget.adversary_steps
    start = time.perf_counter()
    try:
        model.learn(steps, callback=TqdmCallback(steps, desc, ctx.show_progress))
    finally:
        env.close()
    model.save(ctx.out_dir / "adversary.zip")
    return model, {"timesteps": int(model.num_timesteps), "train_wall_time_s": time.perf_counter() - start,
                   "generator": "PPO"}


def falsify(adversary, s: np.ndarray, epsilon: float) -> np.ndarray:
    """ŝ = s + ε·a for an adversary policy acting on M̂ (its action a ∈ [-1, 1]^d)."""
    a, _ = adversary.predict(s, deterministic=True)
    return s + epsilon * np.clip(a, -1.0, 1.0).reshape(s.shape)
