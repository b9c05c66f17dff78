"""Plugin registry: frozen specs with lazy ``module:Class`` entry points.

Modelled on Gymnasium's ``envs/registration.py``: each registry is a plain
``dict[str, Spec]``; :func:`register` stores a frozen spec and :func:`make_attack` /
:func:`make_defense` import the entry point only when the plugin is used.  ``import
harness`` registers only the harness's own plugins; third-party plugins (entry-point
groups ``harness.attacks`` / ``harness.defenses`` and ``submissions/*/``) are loaded by an
explicit call to :func:`load_external_plugins`, which the CLI makes.
"""

from __future__ import annotations

import dataclasses
import difflib
import enum
import importlib
import importlib.util
import sys
from importlib import metadata
from pathlib import Path
from typing import Any, Callable


class AccessModel(str, enum.Enum):
    """What the adversary may query of the victim (paper Table 1, "access model")."""

    NO_BOX = "no-box"  # observations only
    BLACK_BOX = "black-box"  # observations and the victim's actions
    WHITE_BOX = "white-box"  # also the victim's torch module (gradients)


class UnknownPluginError(KeyError):
    """An id that names no registered plugin; the message lists the valid ids."""

    def __init__(self, kind: str, name: str, valid: list[str]):
        self.kind, self.name, self.valid = kind, name, valid
        close = difflib.get_close_matches(name, valid, n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        super().__init__(f"unknown {kind} {name!r}.{hint} Valid {kind} ids: {', '.join(valid)}")

    def __str__(self) -> str:  # KeyError would quote the message
        return self.args[0]


class PluginContractError(TypeError):
    """A plugin that does not match its spec (missing method or declaration)."""


@dataclasses.dataclass(frozen=True)
class AttackSpec:
    id: str
    entry_point: str
    description: str
    access: AccessModel
    knowledge: str
    version: str = "1"
    source: str = "harness"  # "harness", a distribution "name==version", or a submission path


@dataclasses.dataclass(frozen=True)
class DefenseSpec:
    id: str
    entry_point: str
    description: str
    version: str = "1"
    source: str = "harness"


attack_registry: dict[str, AttackSpec] = {}
defense_registry: dict[str, DefenseSpec] = {}


def _load_entry_point(entry_point: str) -> Any:
    module_name, _, attr = entry_point.partition(":")
    module = importlib.import_module(module_name)
    return getattr(module, attr)


def register_attack(id: str, entry_point: str, description: str, access: AccessModel | str,
                    knowledge: str, version: str = "1", source: str = "harness") -> AttackSpec:
    spec = AttackSpec(id, entry_point, description, AccessModel(access), knowledge, version, source)
    attack_registry[id] = spec
    return spec


def register_defense(id: str, entry_point: str, description: str, version: str = "1",
                     source: str = "harness") -> DefenseSpec:
    spec = DefenseSpec(id, entry_point, description, version, source)
    defense_registry[id] = spec
    return spec


def attack_spec(id: str) -> AttackSpec:
    try:
        return attack_registry[id]
    except KeyError:
        raise UnknownPluginError("attack", id, sorted(attack_registry)) from None


def defense_spec(id: str) -> DefenseSpec:
    try:
        return defense_registry[id]
    except KeyError:
        raise UnknownPluginError("defense", id, sorted(defense_registry)) from None


def make_attack(id: str, **config: Any):
    """Instantiate a registered attack (imports its entry point lazily)."""
    spec = attack_spec(id)
    cls = _load_entry_point(spec.entry_point)
    attack = cls(spec=spec, **config)
    check_attack(attack)
    return attack


def make_defense(id: str, **config: Any):
    spec = defense_spec(id)
    cls = _load_entry_point(spec.entry_point)
    defense = cls(spec=spec, **config)
    check_defense(defense)
    return defense


def check_attack(attack: Any) -> None:
    """Reject an attack that does not implement the contract of :class:`harness.attacks.base.Attack`."""
    from harness.attacks.base import Attack

    if not isinstance(attack, Attack):
        raise PluginContractError(f"{type(attack).__name__} does not subclass harness.attacks.base.Attack")
    for name in ("perturb",):
        if getattr(type(attack), name) is getattr(Attack, name):
            raise PluginContractError(f"attack {attack.spec.id!r} does not implement {name}()")


def check_defense(defense: Any) -> None:
    from harness.defenses.base import Defense

    if not isinstance(defense, Defense):
        raise PluginContractError(f"{type(defense).__name__} does not subclass harness.defenses.base.Defense")
    if getattr(type(defense), "train") is getattr(Defense, "train"):
        raise PluginContractError(f"defense {defense.spec.id!r} does not implement train()")


def resolve_ids(kind: str, value: str | list[str], registry: dict[str, Any]) -> list[str]:
    """Turn ``"all"`` or a comma-separated list into validated ids (in the given order)."""
    items = value if isinstance(value, list) else [v.strip() for v in value.split(",") if v.strip()]
    if items == ["all"]:
        return list(registry)
    for item in items:
        if item not in registry:
            raise UnknownPluginError(kind, item, sorted(registry))
    return items


# --- third-party plugins ---------------------------------------------------------------

def load_external_plugins(submissions_dir: str | Path | None = "submissions") -> list[str]:
    """Load plugins from installed entry points and from ``submissions/*/plugin.py``.

    Called explicitly by the CLI (never on ``import harness``).  An entry point names a
    function that registers the distribution's plugins; a submission module registers its
    plugins with :func:`register_attack` / :func:`register_defense` when imported, under a
    private module name so that two submissions cannot collide.  Returns the ids added.
    """
    before = set(attack_registry) | {f"defense:{d}" for d in defense_registry}
    for group in ("harness.attacks", "harness.defenses"):
        for ep in metadata.entry_points(group=group):
            register_fn: Callable[[], None] = ep.load()
            register_fn()
    if submissions_dir is not None and Path(submissions_dir).is_dir():
        for plugin in sorted(Path(submissions_dir).glob("*/plugin.py")):
            name = f"_bench_submission_{plugin.parent.name.replace('-', '_')}"
            if name in sys.modules:
                continue
            spec = importlib.util.spec_from_file_location(name, plugin)
            assert spec is not None and spec.loader is not None
            module = importlib.util.module_from_spec(spec)
            sys.modules[name] = module
            spec.loader.exec_module(module)
    after = set(attack_registry) | {f"defense:{d}" for d in defense_registry}
    return sorted(after - before)


# --- scenarios -------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class EnvRef:
    """A lazily built environment: ``entry_point(**kwargs)`` returns a ``gymnasium.Env``."""

    entry_point: str
    kwargs: tuple[tuple[str, Any], ...] = ()

    def make(self):
        return _load_entry_point(self.entry_point)(**dict(self.kwargs))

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
    vec_env: str = "subproc"  # "subproc" for heavy simulators, "dummy" for tiny envs
    target_env: EnvRef | None = None  # where the target policy is trained (default: adversary_env)


scenario_registry: dict[str, ScenarioSpec] = {}
suite_registry: dict[str, tuple[str, ...]] = {}


def register_scenario(spec: ScenarioSpec) -> ScenarioSpec:
    scenario_registry[spec.id] = spec
    return spec


def register_suite(name: str, scenario_ids: list[str], description: str = "") -> None:
    suite_registry[name] = tuple(scenario_ids)
    suite_descriptions[name] = description


suite_descriptions: dict[str, str] = {}


def scenario_spec(id: str) -> ScenarioSpec:
    try:
        return scenario_registry[id]
    except KeyError:
        raise UnknownPluginError("scenario", id, sorted(scenario_registry)) from None


def suite(name: str) -> tuple[str, ...]:
    try:
        return suite_registry[name]
    except KeyError:
        raise UnknownPluginError("suite", name, sorted(suite_registry)) from None
