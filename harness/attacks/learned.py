"""Shared pieces of the attacks that learn an adversary with PPO on M̂ (SA-RL, PA-AD)."""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from harness.attacks.base import FitContext
from harness.core.settings import check_number
from harness.sb3.build import ppo_hyperparameters, ppo_kwargs
from harness.sb3.checkpoint import Checkpoint
from harness.sb3.exploration import use_colored_noise
from harness.sb3.progress import TqdmCallback

NOISE_BETA_MAX = 4.0


IMAGE_TARGET_KL = 0.05
"""SB3's ``target_kl`` for adversaries of image victims (see :func:`adversary_hyperparameters`)."""


def adversary_hyperparameters(family: str, overrides: dict[str, Any]) -> dict[str, Any]:
    """The victim recipe for the family (``ppo.toml``), with the attack's overrides.

    Adversaries act on M̂, whose observations are flat vectors, so their policy is an MLP
    whatever the victim's is.  Against an image victim the adversary's Gaussian has one
    dimension per pixel and channel (12,288 for MiniGrid's 64×64 RGB): its log-probability is a
    sum over all of them, so after one Adam step PPO's ratio exp(log π − log π_old) overflows and
    the loss turns NaN (measured on minigrid/empty-8x8-rgb: every learned attack failed with NaN
    action means in the first rollouts).  For those families SB3's ``target_kl`` ends an update's
    epochs before the ratio leaves a finite range (SB3 checks the KL before each minibatch's
    step); it enters those adversaries' cache keys only, so no other key changes."""
    hp = {**ppo_hyperparameters(family, overrides), "policy": "MlpPolicy"}
    if family.endswith("-image"):
        hp.setdefault("target_kl", IMAGE_TARGET_KL)
    return hp


def noise_beta(attack_id: str, config: dict[str, Any]) -> float:
    """The ``noise_beta`` setting of a learned attack: the exponent of its PPO adversary's colored
    exploration noise (0: SB3's white noise; 1: pink; 2: red; harness/sb3/exploration.py); its
    default is data (``adversary.toml`` for SA-RL and PA-AD, ``bia.toml`` for BIA)."""
    from harness.configs import adversary_settings

    beta = config.get("noise_beta", adversary_settings(attack_id).get("noise_beta", 0.0))
    check_number(attack_id, "noise_beta", beta, 0, NOISE_BETA_MAX, note=" (0 white, 1 pink, 2 red)")
    return float(beta)


def exploration_key(attack_id: str, config: dict[str, Any]) -> dict[str, Any]:
    """What the exploration setting adds to an adversary's cache key: nothing for SB3's white
    noise, so the keys of adversaries trained with it before the setting existed stay valid."""
    beta = noise_beta(attack_id, config)
    return {"noise_beta": beta} if beta else {}


def make_ppo_adversary(env: VecEnv, hp: dict[str, Any], seed: int, beta: float = 0.0) -> PPO:
    model = PPO(**ppo_kwargs(hp, env, seed))
    use_colored_noise(model, beta, env.num_envs, hp["n_steps"], seed)
    return model


def action_std(model) -> float | None:
    """The mean std of a Gaussian SB3 policy's actions (how much the adversary still explores)."""
    log_std = getattr(model.policy, "log_std", None)
    return float(th.exp(log_std.detach()).mean()) if log_std is not None else None


class CurveCallback(BaseCallback):
    """Hands the current adversary to the harness's learning-curve recorder after each rollout."""

    def __init__(self, ctx: FitContext, perturb_of: Callable[[PPO], Callable], batch_all_episodes: bool = False):
        super().__init__()
        self.ctx, self.perturb_of, self.batch_all_episodes = ctx, perturb_of, batch_all_episodes

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        record_curve(self.ctx, self.model, self.perturb_of, self.batch_all_episodes, final=False)


def record_curve(
    ctx: FitContext, model, perturb_of: Callable, batch_all_episodes: bool = False, final: bool = True, **extra
) -> None:
    """A curve point for the SB3 ``model`` being trained: when one is due, or (``final``) at the end."""
    if ctx.curve is None:
        return
    record = ctx.curve.finish if final else ctx.curve.maybe_record
    record(int(model.num_timesteps), perturb_of(model), batch_all_episodes, action_std=action_std(model), **extra)


def train_ppo_adversary(
    ctx: FitContext,
    venv: VecEnv,
    hp: dict[str, Any],
    desc: str,
    perturb_of: Callable[[PPO], Callable] | None = None,
    batch_all_episodes: bool = False,
    beta: float = 0.0,
) -> tuple[PPO, dict[str, Any]]:
    """PPO on ``venv`` (M̂ or a wrapper of it) with reward normalisation, for adversary_steps.

    ``perturb_of(model)`` gives the falsification of the adversary being trained (default: the
    M̂ action mapping ŝ = s + ε·a); its learning curve is recorded through ``ctx.curve``."""
    perturb_of = perturb_of or (lambda m: lambda s, victim, raw: falsify(m, s, ctx.epsilon))
    env = VecNormalize(venv, norm_obs=False, norm_reward=True, gamma=hp["gamma"])
    model = make_ppo_adversary(env, hp, ctx.seed, beta)
    steps = ctx.budget.adversary_steps
    start = time.perf_counter()
    callbacks = [TqdmCallback(steps, desc, ctx.show_progress)]
    if ctx.curve is not None:
        callbacks.append(CurveCallback(ctx, perturb_of, batch_all_episodes))
    try:
        resumed = Checkpoint(ctx.checkpoint).learn(model, steps, callbacks, ctx.curve)
        record_curve(ctx, model, perturb_of, batch_all_episodes)
    finally:
        env.close()
    model.save(ctx.out_dir / "adversary.zip")
    return model, {
        "timesteps": int(model.num_timesteps),
        "train_wall_time_s": time.perf_counter() - start + resumed.wall_before_s,
        "generator": "PPO",
        "noise_beta": beta,
        **resumed.meta,
    }


def falsify(adversary, s: np.ndarray, epsilon: float) -> np.ndarray:
    """ŝ = s + ε·a for an adversary policy acting on M̂ (its action a ∈ [-1, 1]^d)."""
    a, _ = adversary.predict(s, deterministic=True)
    return s + epsilon * np.clip(a, -1.0, 1.0).reshape(s.shape)
