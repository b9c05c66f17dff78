"""Frozen declarations of plugins and scenarios (what the registry stores).

A spec names its plugin's entry point as a ``"module:attr"`` string, imported only when the
plugin is used (Gymnasium's ``EnvSpec``).  Specs are data: they enter records and the
leaderboard, never code.
"""

from __future__ import annotations

import dataclasses
import enum
import importlib
from typing import Any


class AccessModel(str, enum.Enum):
    """What the adversary may query of the victim (paper Table 1, "access model")."""

    NO_BOX = "no-box"  # observations only
    BLACK_BOX = "black-box"  # observations and the victim's actions
    WHITE_BOX = "white-box"  # also the victim's torch module (gradients)


def load_entry_point(entry_point: str) -> Any:
    """Import ``"module:attr"`` and return the attribute."""
    module_name, _, attr = entry_point.partition(":")
    return getattr(importlib.import_module(module_name), attr)


@dataclasses.dataclass(frozen=True)
class AttackSpec:
    id: str
    entry_point: str
    description: str
    access: AccessModel
    knowledge: str
    version: str = "1"
    source: str = "harness"  # "harness", a distribution "name==version", or a submission path
    metadata: dict | None = dataclasses.field(default=None, compare=False)
    """A submission's ``submission.toml`` fields shown on the leaderboard (name, authors, paper_url, …)."""


@dataclasses.dataclass(frozen=True)
class DefenseSpec:
    id: str
    entry_point: str
    description: str
    version: str = "1"
    source: str = "harness"
    metadata: dict | None = dataclasses.field(default=None, compare=False)


@dataclasses.dataclass(frozen=True)
class EnvRef:
    """A lazily built environment: ``entry_point(**kwargs)`` returns a ``gymnasium.Env``."""

    entry_point: str
    kwargs: tuple[tuple[str, Any], ...] = ()

    def make(self):
        return load_entry_point(self.entry_point)(**dict(self.kwargs))

    def to_dict(self) -> dict[str, Any]:
        return {"entry_point": self.entry_point, "kwargs": dict(self.kwargs)}


@dataclasses.dataclass(frozen=True)
class ScenarioSpec:
    """One attack scenario: the victim's task, the adversary's task and how success is read.

    An attacked episode runs in ``adversary_env`` (its reward is the attack reward and its
    success flag gives ASR); the clean reward is the victim's return in ``victim_env``.
    """

    id: str
    description: str
    family: str  # "metaworld" | "mujoco" | "minigrid" | "smoke"; selects hyperparameters
    victim_env: EnvRef
    adversary_env: EnvRef
    env_version: str  # recorded in every result, e.g. "metaworld 3.1.1 window-close-v3"
    success: str | None = "info:success"  # "info:success", "info:goal_reached" or None (no ASR)
    image_obs: bool = False  # RGB observations: ε is in pixel units, no normaliser
    victim_steps_fraction: float = 1.0  # < 1 for the paper's deliberately under-trained victims
    victim_version: int = 1  # bumped when the victim's definition here changes (e.g. its fraction); keys from 2 on
    vec_env: str = "subproc"  # "subproc" for heavy simulators, "dummy" for tiny envs
    target_env: EnvRef | None = None  # where the target policy is trained (default: adversary_env)


@dataclasses.dataclass(frozen=True)
class SuiteSpec:
    name: str
    scenarios: tuple[str, ...]
    description: str = ""
