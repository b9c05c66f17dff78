"""Shared pieces of the attacks that learn an adversary with PPO on M̂ (SA-RL, PA-AD)."""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np

from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from harness.attacks.base import FitContext
from harness.configs import hyperparameters
from harness.defenses.ppo import ACTIVATIONS
from harness.progress import TqdmCallback

PPO_KEYS = ("n_steps", "batch_size", "n_epochs", "learning_rate", "gamma", "gae_lambda", "clip_range",
            "ent_coef", "vf_coef", "max_grad_norm")


def adversary_hyperparameters(family: str, overrides: dict[str, Any]) -> dict[str, Any]:
    """The victim recipe for the family (REFERENCE-NOTES), with the attack's overrides."""
    hp = hyperparameters("ppo", family)
    hp.update(overrides)
    return hp


def train_ppo_adversary(ctx: FitContext, venv: VecEnv, hp: dict[str, Any], desc: str,
                        wrap: Callable[[VecEnv], VecEnv] | None = None) -> tuple[PPO, dict[str, Any]]:
    """PPO on ``venv`` (M̂ or a wrapper of it) with reward normalisation, for adversary_steps."""
    env = VecNormalize(venv, norm_obs=False, norm_reward=True, gamma=hp["gamma"])
    policy_kwargs = {"net_arch": {"pi": list(hp["net_arch_pi"]), "vf": list(hp["net_arch_vf"])},
                     "activation_fn": ACTIVATIONS[hp["activation"]], "log_std_init": hp["log_std_init"]}
    model = PPO("MlpPolicy", env, seed=ctx.seed, device="cpu", verbose=0, policy_kwargs=policy_kwargs,
                **{k: hp[k] for k in PPO_KEYS})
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
