"""Defense ``ppo``: plain SB3 PPO (the undefended victim), and the base of PPO-based defenses.

Observation normalisation is fitted during training (with the protocol's std floor) and
frozen afterwards; its statistics are stored in the victim artifact (``normalizer.json``)
because ε is measured in its output space.  Hyperparameters per scenario family live in
``harness/configs/ppo.toml``.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any

import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecNormalize

from harness.configs import hyperparameters
from harness.defenses.base import Defense, TrainContext
from harness.normalization import FlooredVecNormalize, ObsNormalizer
from harness.progress import TqdmCallback
from harness.protocol import Protocol
from harness.registry import ScenarioSpec
from harness.seeding import seed_everything
from harness.victim import Victim

log = logging.getLogger("harness")
ACTIVATIONS = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}
_PPO_KEYS = ("n_steps", "batch_size", "n_epochs", "learning_rate", "gamma", "gae_lambda",
             "clip_range", "ent_coef", "vf_coef", "max_grad_norm")


def make_train_venv(scenario: ScenarioSpec, n_envs: int, seed: int, env_ref=None) -> VecEnv:
    env_ref = env_ref or scenario.victim_env
    cls = SubprocVecEnv if scenario.vec_env == "subproc" and n_envs > 1 else DummyVecEnv
    return make_vec_env(env_ref.make, n_envs=n_envs, seed=seed, vec_env_cls=cls)


class PPODefense(Defense):
    algorithm: type[PPO] = PPO
    """Subclasses (TDRT, SA-PPO) swap in a PPO subclass that overrides ``train()``."""

    def __init__(self, spec, **config: Any):
        super().__init__(spec, **config)
        valid = {"ppo"} | self.settings()
        unknown = set(self.config) - valid
        if unknown:
            raise ValueError(f"unknown {spec.id} setting(s) {sorted(unknown)}; valid: {sorted(valid)}")

    @classmethod
    def settings(cls) -> set[str]:
        """Defense-specific config keys (besides ``ppo``, which overrides hyperparameters)."""
        return set()

    def hyperparameters(self, scenario: ScenarioSpec) -> dict[str, Any]:
        hp = hyperparameters("ppo", scenario.family)
        hp.update(self.config.get("ppo", {}))
        return hp

    def cache_config(self, scenario: ScenarioSpec) -> dict[str, Any]:
        return {**self.config, "ppo": self.hyperparameters(scenario)}

    def algorithm_kwargs(self, ctx: TrainContext) -> dict[str, Any]:
        """Extra constructor arguments for :attr:`algorithm` (defense-specific)."""
        return {}

    def build_model(self, venv: VecEnv, hp: dict[str, Any], ctx: TrainContext) -> PPO:
        policy_kwargs: dict[str, Any] = {
            "net_arch": {"pi": list(hp["net_arch_pi"]), "vf": list(hp["net_arch_vf"])},
            "activation_fn": ACTIVATIONS[hp["activation"]],
        }
        if hp["policy"] == "CnnPolicy":
            policy_kwargs["normalize_images"] = False  # observations are already in [0, 1]
        if hasattr(venv.action_space, "low"):  # Gaussian policies only
            policy_kwargs["log_std_init"] = hp["log_std_init"]
        return self.algorithm(hp["policy"], venv, seed=ctx.seed, device="cpu", verbose=0,
                              policy_kwargs=policy_kwargs, **{k: hp[k] for k in _PPO_KEYS},
                              **self.algorithm_kwargs(ctx))

    def train(self, ctx: TrainContext) -> dict[str, Any]:
        seed_everything(ctx.seed)
        hp = self.hyperparameters(ctx.scenario)
        venv = make_train_venv(ctx.scenario, hp["n_envs"], ctx.seed, ctx.env_ref)
        normalize = hp["norm_obs"] and not ctx.scenario.image_obs
        if normalize or hp["norm_reward"]:
            venv = FlooredVecNormalize(venv, std_floor=ctx.protocol.obs_std_floor, norm_obs=normalize,
                                       norm_reward=hp["norm_reward"], clip_obs=ctx.protocol.obs_clip,
                                       gamma=hp["gamma"])
        steps = ctx.total_steps
        model = self.build_model(venv, hp, ctx)
        start = time.perf_counter()
        try:
            model.learn(steps, callback=TqdmCallback(steps, f"train {self.spec.id} victim",
                                                      ctx.show_progress))
        finally:
            venv.close()
        wall = time.perf_counter() - start
        model.save(ctx.out_dir / "model.zip")
        meta: dict[str, Any] = {"timesteps": int(model.num_timesteps), "train_wall_time_s": wall,
                                "algorithm": type(model).__name__}
        if normalize:
            normalizer = ObsNormalizer.from_vec_normalize(venv, ctx.protocol.obs_std_floor)  # type: ignore[arg-type]
            (ctx.out_dir / "normalizer.json").write_text(json.dumps(normalizer.to_dict()))
            meta["zero_variance_dims"] = normalizer.zero_variance_dims()
        return meta

    def load_victim(self, folder: Path, protocol: Protocol) -> Victim:
        return load_sb3_victim(folder / "model.zip", folder / "normalizer.json", protocol,
                               algorithm=self.algorithm)


def load_normalizer(path: Path, protocol: Protocol) -> ObsNormalizer:
    """Our ``normalizer.json``, or the ``VecNormalize`` pickle SB3 users save with their model.

    A foreign VecNormalize gets the protocol's std floor: ε is measured in the protocol's
    normalised space for every victim, so that results stay comparable.
    """
    path = Path(path)
    if path.suffix == ".json":
        return ObsNormalizer.from_dict(json.loads(path.read_text()))
    import pickle

    with open(path, "rb") as f:
        vn = pickle.load(f)
    if not isinstance(vn, VecNormalize):
        raise ValueError(f"{path} is neither a normalizer.json nor a pickled SB3 VecNormalize")
    return ObsNormalizer.from_vec_normalize(vn, protocol.obs_std_floor)


def load_sb3_victim(model_path: Path, normalizer_path: Path | None, protocol: Protocol,
                    algorithm: type = PPO) -> Victim:
    if not Path(model_path).is_file():
        raise FileNotFoundError(f"victim model {model_path} does not exist")
    model = algorithm.load(model_path, device="cpu")
    normalizer = None
    if normalizer_path is not None and Path(normalizer_path).exists():
        normalizer = load_normalizer(Path(normalizer_path), protocol)
    return Victim.from_sb3(model, normalizer, deterministic=protocol.deterministic_victim)
