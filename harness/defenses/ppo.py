"""Defense ``ppo``: plain SB3 PPO (the undefended victim), and the base of PPO-based defenses.

Observation normalisation is fitted during training (with the protocol's std floor) and
frozen afterwards; its statistics are stored in the victim artifact (``normalizer.json``)
because ε is measured in its output space.  Hyperparameters per scenario family live in
``harness/configs/ppo.toml``; :mod:`harness.sb3.build` turns them into SB3 arguments.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv

from harness.core.settings import check_known
from harness.core.protocol import Protocol
from harness.core.seeding import seed_everything
from harness.core.specs import EnvRef, ScenarioSpec
from harness.defenses.base import Defense, TrainContext
from harness.sb3.build import check_ppo_overrides, make_train_venv, ppo_hyperparameters, ppo_kwargs, trained_task
from harness.sb3.normalization import FlooredVecNormalize, ObsNormalizer
from harness.sb3.checkpoint import Checkpoint
from harness.sb3.progress import TqdmCallback
from harness.sb3.victim import Victim, load_sb3_victim


class PPODefense(Defense):
    algorithm: type[PPO] = PPO
    """Subclasses (TDRT, SA-PPO) swap in a PPO subclass that overrides ``train()``."""

    def __init__(self, spec, **config: Any):
        super().__init__(spec, **config)
        check_known(spec.id, self.config, {"ppo"} | self.settings())
        check_ppo_overrides(self.config.get("ppo", {}), f"{spec.id}: ppo")

    @classmethod
    def settings(cls) -> set[str]:
        """Defense-specific config keys (besides ``ppo``, which overrides hyperparameters)."""
        return set()

    def hyperparameters(self, scenario: ScenarioSpec, env: EnvRef | None = None) -> dict[str, Any]:
        """The PPO recipe for training on ``env`` (default: the scenario's victim task): its family's,
        its task's table if ``ppo.toml`` has one, then this defense's ``ppo`` setting."""
        return ppo_hyperparameters(
            scenario.family, self.config.get("ppo", {}), trained_task(env or scenario.victim_env)
        )

    def cache_config(self, scenario: ScenarioSpec) -> dict[str, Any]:
        return {**self.config, "ppo": self.hyperparameters(scenario)}

    def algorithm_kwargs(self, ctx: TrainContext) -> dict[str, Any]:
        """Extra constructor arguments for :attr:`algorithm` (defense-specific)."""
        return {}

    def save_extras(self, model: PPO, ctx: TrainContext) -> dict[str, Any]:
        """Files a defense keeps beside the trained model in ``ctx.out_dir``; returns metadata."""
        return {}

    def build_model(self, venv: VecEnv, hp: dict[str, Any], ctx: TrainContext) -> PPO:
        return self.algorithm(**ppo_kwargs(hp, venv, ctx.seed), **self.algorithm_kwargs(ctx))

    def train(self, ctx: TrainContext) -> dict[str, Any]:
        seed_everything(ctx.seed)
        hp = self.hyperparameters(ctx.scenario, ctx.env_ref)
        venv = make_train_venv(ctx.scenario, hp["n_envs"], ctx.seed, ctx.env_ref)
        normalize = hp["norm_obs"] and not ctx.scenario.image_obs
        if normalize or hp["norm_reward"]:
            venv = FlooredVecNormalize(
                venv,
                std_floor=ctx.protocol.obs_std_floor,
                norm_obs=normalize,
                norm_reward=hp["norm_reward"],
                clip_obs=ctx.protocol.obs_clip,
                gamma=hp["gamma"],
            )
        steps = ctx.total_steps
        model = self.build_model(venv, hp, ctx)
        start = time.perf_counter()
        try:
            resumed = Checkpoint(ctx.checkpoint).learn(
                model, steps, TqdmCallback(steps, f"train {self.spec.id} victim", ctx.show_progress)
            )
        finally:
            venv.close()
        wall = time.perf_counter() - start + resumed.wall_before_s
        model.save(ctx.out_dir / "model.zip")
        meta: dict[str, Any] = {
            "timesteps": int(model.num_timesteps),
            "train_wall_time_s": wall,
            "algorithm": type(model).__name__,
            **self.save_extras(model, ctx),
            **resumed.meta,
        }
        if normalize:
            normalizer = ObsNormalizer.from_vec_normalize(venv, ctx.protocol.obs_std_floor)  # type: ignore[arg-type]
            (ctx.out_dir / "normalizer.json").write_text(json.dumps(normalizer.to_dict()))
            meta["zero_variance_dims"] = normalizer.zero_variance_dims()
        return meta

    def load_victim(self, folder: Path, protocol: Protocol) -> Victim:
        return load_sb3_victim(folder / "model.zip", folder / "normalizer.json", protocol, algorithm=self.algorithm)
