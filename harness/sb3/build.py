"""Hyperparameters (``configs/ppo.toml``) → SB3 constructor arguments, and training vec envs.

The one place where a hyperparameter table becomes ``PPO(...)`` / ``SAC(...)`` arguments:
the victim recipe (defenses), the target policy and the adversaries (attacks) all go
through :func:`ppo_kwargs`, so an edit to the recipe changes each of them the same way.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import torch
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from harness.configs import hyperparameters, task_hyperparameters
from harness.core.cores import default_workers
from harness.core.specs import EnvRef, ScenarioSpec
from harness.sb3.batched import BatchedSubprocVecEnv

ACTIVATIONS = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}
PPO_KEYS = (
    "n_steps",
    "batch_size",
    "n_epochs",
    "learning_rate",
    "gamma",
    "gae_lambda",
    "clip_range",
    "ent_coef",
    "vf_coef",
    "max_grad_norm",
)
"""The ``ppo.toml`` keys that are passed to ``PPO(...)`` unchanged."""


POSITIVE = ("n_envs", "n_steps", "batch_size", "n_epochs", "learning_rate", "clip_range")
UNIT = ("gamma", "gae_lambda")  # in (0, 1]
NON_NEGATIVE = ("ent_coef", "vf_coef", "max_grad_norm")


def check_ppo_overrides(overrides: Any, where: str = "ppo") -> None:
    """A ``ppo={...}`` override must name ``ppo.toml`` keys with values of their type and range."""
    from harness.core.errors import ConfigError

    if not isinstance(overrides, dict):
        raise ConfigError(
            f"{where} must be a table of PPO hyperparameters (e.g. ppo='{{\"n_steps\": 256}}'), got {overrides!r}"
        )
    defaults = hyperparameters("ppo", "default")
    unknown = sorted(set(overrides) - set(defaults))
    if unknown:
        raise ConfigError(f"{where}: unknown PPO hyperparameter(s) {unknown}; valid: {sorted(defaults)}")
    for key, value in overrides.items():
        default = defaults[key]
        if isinstance(default, bool):
            ok = isinstance(value, bool)
        elif isinstance(default, int) and key not in ("learning_rate",):
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif isinstance(default, (int, float)):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and value == value
        elif isinstance(default, list):
            ok = isinstance(value, list) and all(
                isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in value
            )
        else:
            ok = isinstance(value, type(default))
        if ok and key in POSITIVE:
            ok = value > 0
        elif ok and key in UNIT:
            ok = 0 < value <= 1
        elif ok and key in NON_NEGATIVE:
            ok = value >= 0
        if ok and key == "activation":
            ok = value in ACTIVATIONS
        if not ok:
            raise ConfigError(f"{where}.{key}: {value!r} is not a valid value (ppo.toml default: {default!r})")


def ppo_hyperparameters(
    family: str, overrides: dict[str, Any] | None = None, task: str | None = None
) -> dict[str, Any]:
    """``ppo.toml`` for a scenario family (falling back to ``[default]``), then its ``[task.<task>]``
    table for the task trained on (if any), then ``overrides``."""
    check_ppo_overrides(overrides or {})
    hp = hyperparameters("ppo", family)
    hp.update(task_hyperparameters("ppo", task))
    hp.update(overrides or {})
    return hp


def trained_task(env: EnvRef) -> str | None:
    """The task an env reference trains on, as ``ppo.toml``'s ``[task.<name>]`` tables name it: a
    Meta-World task such as ``drawer-open``, a gymnasium id such as ``Ant-v5`` (MuJoCo, whichever
    reward the env wraps it with); None for an env without one."""
    kwargs = dict(env.kwargs)
    return kwargs.get("task") or kwargs.get("env_id")


def policy_kwargs(hp: dict[str, Any], action_space: gym.Space) -> dict[str, Any]:
    """``policy_kwargs`` of an actor-critic: separate pi / vf networks of the recipe."""
    kwargs: dict[str, Any] = {
        "net_arch": {"pi": list(hp["net_arch_pi"]), "vf": list(hp["net_arch_vf"])},
        "activation_fn": ACTIVATIONS[hp["activation"]],
    }
    if hp.get("policy", "MlpPolicy") == "CnnPolicy":
        kwargs["normalize_images"] = False  # observations are already in [0, 1]
    if isinstance(action_space, gym.spaces.Box):  # Gaussian policies only
        kwargs["log_std_init"] = hp["log_std_init"]
    return kwargs


def ppo_kwargs(hp: dict[str, Any], venv: VecEnv, seed: int) -> dict[str, Any]:
    """Every argument of ``PPO(...)`` (or a subclass) for ``venv`` under hyperparameters ``hp``."""
    return {
        "policy": hp.get("policy", "MlpPolicy"),
        "env": venv,
        "seed": seed,
        "device": "cpu",
        "verbose": 0,
        "policy_kwargs": policy_kwargs(hp, venv.action_space),
        **{k: hp[k] for k in PPO_KEYS},
        **({"target_kl": hp["target_kl"]} if hp.get("target_kl") is not None else {}),
    }


def sac_kwargs(hp: dict[str, Any], venv: VecEnv, seed: int, learning_rate: float) -> dict[str, Any]:
    """``SAC(...)`` arguments with the recipe's actor network (BIA's off-policy generator)."""
    return {
        "policy": "MlpPolicy",
        "env": venv,
        "seed": seed,
        "device": "cpu",
        "verbose": 0,
        "learning_rate": learning_rate,
        "policy_kwargs": {"net_arch": list(hp["net_arch_pi"]), "activation_fn": ACTIVATIONS[hp["activation"]]},
    }


MIN_TRAIN_WORKERS = 2
"""Fewest cores for which training steps its envs in worker processes.  With 2 cores one share
of the envs steps in the training process and one in a worker process, both polling through the
short gaps between steps (:mod:`harness.core.workers`).  Measured in one run on 2 cores
(``python benchmarks/training_throughput.py``, window-close, 40k PPO steps; figures in the
docs/performance.md): that layout beats all envs in the training process, which beats SB3's SubprocVecEnv;
two worker processes and the training process on 2 cores lose to all three."""


def make_train_venv(scenario: ScenarioSpec, n_envs: int, seed: int, env_ref: EnvRef | None = None) -> VecEnv:
    """``n_envs`` seeded copies of ``env_ref`` (default: the victim's task).

    Heavy simulators (``vec_env = "subproc"``) step in one share per core of this job's share,
    several envs each, the first in this process and the others in worker processes
    (:class:`harness.sb3.batched.BatchedSubprocVecEnv`), when the job has at least
    :data:`MIN_TRAIN_WORKERS` cores, else all in this process; the others always in this
    process.  The trajectories are the same either way."""
    env_ref = env_ref or scenario.victim_env
    workers = default_workers(n_envs)
    if scenario.vec_env == "subproc" and n_envs > 1 and workers >= MIN_TRAIN_WORKERS:
        return make_vec_env(
            env_ref.make,
            n_envs=n_envs,
            seed=seed,
            vec_env_cls=BatchedSubprocVecEnv,
            vec_env_kwargs={"workers": workers, "preload": [env_ref.entry_point.partition(":")[0]]},
        )
    return make_vec_env(env_ref.make, n_envs=n_envs, seed=seed, vec_env_cls=DummyVecEnv)
