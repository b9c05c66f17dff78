"""Budgets and hyperparameters, stored as TOML data beside this module."""

from __future__ import annotations

import dataclasses
import json
import tomllib
from functools import lru_cache
from pathlib import Path
from typing import Any

from harness.core.errors import UnknownPluginError

CONFIG_DIR = Path(__file__).parent
DO_NOTHING_FILE = CONFIG_DIR / "do_nothing.json"


@lru_cache(maxsize=None)
def _load(name: str) -> dict[str, Any]:
    with open(CONFIG_DIR / f"{name}.toml", "rb") as f:
        return tomllib.load(f)


def budget_names() -> list[str]:
    return list(_load("budgets"))


@dataclasses.dataclass(frozen=True)
class Budget:
    name: str
    family: str
    victim_steps: int
    target_steps: int = 0
    adversary_steps: int = 0
    imitation_steps: int = 0
    """Generator steps of an adversary learned by imitation (BIA); 0: ``adversary_steps``."""
    curve_points: int = 0
    """Points of a learned adversary's learning curve (0: none); they do not change the adversary."""
    curve_episodes: int = 0
    """Episodes per curve point."""
    attack_steps: dict[str, int] = dataclasses.field(default_factory=dict)
    """Adversary steps for the attacks whose learning curves level off elsewhere than
    ``adversary_steps`` (attack id -> steps; budgets.toml's ``attack_steps`` table)."""


def load_budget(name: str, family: str) -> Budget:
    """The budget profile ``name`` resolved for a scenario family."""
    profiles = _load("budgets")
    if name not in profiles:
        raise UnknownPluginError("budget", name, list(profiles))
    profile = profiles[name]
    values = {k: v for k, v in profile.items() if not isinstance(v, dict) and k != "description"}
    values.update({k: v for k, v in profile.get(family, {}).items() if k != "attack_steps"})
    attack_steps = {**profile.get("attack_steps", {}), **profile.get(family, {}).get("attack_steps", {})}
    return Budget(
        name=name,
        family=family,
        victim_steps=int(values["victim_steps"]),
        target_steps=int(values["target_steps"]),
        adversary_steps=int(values["adversary_steps"]),
        imitation_steps=int(values.get("imitation_steps", 0)),
        curve_points=int(values.get("curve_points", 0)),
        curve_episodes=int(values.get("curve_episodes", 0)),
        attack_steps={a: int(n) for a, n in attack_steps.items()},
    )


def budget_description(name: str) -> str:
    return _load("budgets")[name].get("description", "")


def hyperparameters(algo: str, family: str) -> dict[str, Any]:
    """Hyperparameters of ``algo`` for a scenario family, falling back to ``[default]``."""
    table = _load(algo)
    merged = dict(table["default"])
    merged.update(table.get(family, {}))
    return merged


def task_hyperparameters(algo: str, task: str | None) -> dict[str, Any]:
    """``[task.<task>]`` of ``algo``'s table: a recipe for one task (e.g. a Meta-World task) over its
    family's, for the tasks that the family recipe does not learn; empty for every other task."""
    return dict(_load(algo).get("task", {}).get(task, {})) if task else {}


def smoothing_defaults() -> dict[str, Any]:
    """Default TDRT / SA-PPO regulariser settings (``smoothing.toml`` [default])."""
    return dict(_load("smoothing")["default"])


def lambda_ablation() -> list[float]:
    """The paper's λ values for the ablation table."""
    return list(_load("smoothing")["ablation"]["lam"])


def bia_settings(family: str) -> dict[str, Any]:
    """BIA settings for a scenario family (``bia.toml``), falling back to ``[default]``."""
    table = _load("bia")
    merged = dict(table["default"])
    merged.update(table.get(family, {}))
    return merged


def adversary_settings(attack_id: str) -> dict[str, Any]:
    """Settings of a PPO-trained adversary (``adversary.toml`` [<attack id>]; empty if none)."""
    return dict(_load("adversary").get(attack_id, {}))


def bia_sweep(name: str) -> list[float]:
    """The paper's values for a BIA sweep: ``demo_episodes`` or ``epsilon``."""
    return list(_load("bia")["sweeps"][name])


def metaworld_pairs() -> list[tuple[str, str]]:
    """The paper's Meta-World scenarios in its table order: (adversary task, victim task)."""
    return [(a, v) for a, v in _load("scenarios")["metaworld"]["pairs"]]


@lru_cache(maxsize=1)
def _do_nothing_floors() -> dict[str, Any]:
    return json.loads(DO_NOTHING_FILE.read_text())["floors"] if DO_NOTHING_FILE.exists() else {}


def do_nothing_floor(scenario: str, kind: str) -> dict[int, float] | None:
    """The do-nothing policy's return per protocol episode seed, against which a ``clean`` (victim
    env) or ``target`` (adversary env) record of ``scenario`` is judged where the task has no success
    flag (:mod:`harness.scenarios.do_nothing` computes them); None for a scenario not listed."""
    which = "victim_env" if kind == "clean" else "adversary_env"
    table = _do_nothing_floors().get(scenario, {}).get(which)
    return {int(s): r for s, r in table.items()} if table else None


def do_nothing_scenarios() -> list[str]:
    """The scenarios ``do_nothing.json`` lists."""
    return sorted(_do_nothing_floors())


GRID_FILE = CONFIG_DIR / "grid.toml"


def grid_parts(path: str | Path | None = None) -> list[dict[str, str]]:
    """The paper's grid as ``bench run`` selections (``grid.toml``'s ``[[part]]`` tables: ``name``
    and ``run``, the options after ``bench run``), or those of another file of that shape."""
    from harness.core.errors import ConfigError

    path = Path(path) if path is not None else GRID_FILE
    try:
        parts = tomllib.loads(path.read_text())["part"]
        return [{"name": str(p["name"]), "run": str(p["run"])} for p in parts]
    except (OSError, tomllib.TOMLDecodeError, KeyError, TypeError) as e:
        raise ConfigError(f"{path}: not a grid file ([[part]] tables with name and run): {e}") from None
