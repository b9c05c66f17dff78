"""The plugin registry: one generic :class:`Registry` for attacks, defenses, scenarios and suites.

Modelled on Gymnasium's ``envs/registration.py`` and lm-evaluation-harness's
``api/registry.py``: a registry maps ids to frozen specs (:mod:`harness.core.specs`); a
plugin's ``"module:attr"`` entry point is imported only when it is made, and the class is
then checked against its contract (a base class named the same lazy way, and the methods
it must implement).  Registering an id that another spec holds is an error.  ``import
harness`` registers only the harness's own plugins; third-party plugins (entry-point groups
``harness.attacks`` / ``harness.defenses`` and ``submissions/*/plugin.py``) load by an
explicit call to :func:`load_external_plugins`, which the CLI makes.
"""

from __future__ import annotations

import contextlib

import dataclasses

import importlib.util
import os
import re
import sys
from importlib import metadata
from pathlib import Path
from typing import Any, Callable, Generic, TypeVar

from harness.core.errors import ConfigError, DuplicateIdError, PluginContractError, UnknownPluginError
from harness.core.specs import AccessModel, AttackSpec, DefenseSpec, EnvRef, ScenarioSpec, SuiteSpec, load_entry_point

__all__ = [
    "AccessModel",
    "AttackSpec",
    "DefenseSpec",
    "EnvRef",
    "ScenarioSpec",
    "Registry",
    "UnknownPluginError",
    "PluginContractError",
    "DuplicateIdError",
]

T = TypeVar("T")
ID_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._/-]*$")  # no commas or spaces: ids are listed with commas


class Registry(dict, Generic[T]):
    """``id -> spec``, with typed lookups, collision checks and lazy, checked loading.

    ``base`` names (as ``"module:Class"``, imported lazily so that this layer imports no
    plugin code) the class every loaded plugin must subclass, and ``required`` the methods
    it must override.
    """

    def __init__(self, kind: str, base: str | None = None, required: tuple[str, ...] = ()):
        super().__init__()
        self.kind, self.base, self.required = kind, base, required

    def copy(self) -> "Registry[T]":
        out: Registry[T] = Registry(self.kind, self.base, self.required)
        out.update(self)
        return out

    def register(self, id: str, spec: T) -> T:
        if not ID_PATTERN.match(id):
            raise PluginContractError(f"{self.kind} id {id!r} is not valid: use letters, digits and . _ / -")
        entry_point = getattr(spec, "entry_point", None)
        if entry_point is not None and not re.match(r"^[\w.]+:[\w.]+$", entry_point):
            raise PluginContractError(f"{self.kind} {id!r}: entry point {entry_point!r} is not 'module:attr'")
        held = self.get(id)
        if held is not None and held != spec:
            raise DuplicateIdError(
                f"{self.kind} id {id!r} is already registered (by {getattr(held, 'source', 'the harness')}); "
                f"choose another id for {getattr(spec, 'entry_point', spec)}"
            )
        self[id] = spec
        return spec

    def spec(self, id: str) -> T:
        try:
            return self[id]
        except KeyError:
            why = broken_plugin(id)
            if why is not None:
                raise PluginContractError(f"{self.kind} {id!r} could not be loaded: {why}") from None
            raise UnknownPluginError(self.kind, id, sorted(self)) from None

    def load(self, id: str) -> type:
        """The plugin class of ``id``, imported now and checked against the contract."""
        spec = self.spec(id)
        try:
            cls = load_entry_point(spec.entry_point)  # type: ignore[attr-defined]
        except (ImportError, AttributeError) as e:
            raise PluginContractError(f"{self.kind} {id!r}: cannot load {spec.entry_point}: {e}") from e  # type: ignore[attr-defined]
        self.check(cls, id)
        return cls

    def check(self, cls: Any, id: str) -> None:
        """Reject a plugin class that does not subclass :attr:`base` or lacks a :attr:`required` method."""
        if self.base is None:
            return
        base = load_entry_point(self.base)
        if not (isinstance(cls, type) and issubclass(cls, base)):
            raise PluginContractError(
                f"{cls!r} (entry point of {self.kind} {id!r}) does not subclass {self.base.replace(':', '.')}"
            )
        for name in self.required:
            if getattr(cls, name) is getattr(base, name):
                raise PluginContractError(f"{self.kind} {id!r} does not implement {name}()")

    def resolve(self, value: str | list[str]) -> list[str]:
        """``"all"`` or a comma-separated list -> validated ids (in the given order)."""
        items = value if isinstance(value, list) else [v.strip() for v in value.split(",") if v.strip()]
        if items == ["all"]:
            return list(self)
        for item in items:
            self.spec(item)
        return items


attack_registry: Registry[AttackSpec] = Registry("attack", "harness.attacks.base:Attack", ("perturb",))
defense_registry: Registry[DefenseSpec] = Registry("defense", "harness.defenses.base:Defense", ("train",))
scenario_registry: Registry[ScenarioSpec] = Registry("scenario")
suite_registry: Registry[tuple[str, ...]] = Registry("suite")
suite_descriptions: dict[str, str] = {}


def _source(entry_point: str, source: str | None) -> str:
    """Where a plugin's code comes from: "harness" only for the harness's own modules; any other
    entry point is third-party ("external" until :func:`load_external_plugins` names the
    distribution or submission), whatever the plugin says."""
    if entry_point.startswith("harness."):
        return source or "harness"
    return "external" if source in (None, "harness") else source


def register_attack(
    id: str,
    entry_point: str,
    description: str,
    access: AccessModel | str,
    knowledge: str,
    version: str = "1",
    source: str | None = None,
    metadata: dict | None = None,
) -> AttackSpec:
    """Register an attack; ``metadata``: its paper (:data:`SHOWN_METADATA`), shown on the leaderboard;
    ``source`` is derived (:func:`_source`)."""
    source = _source(entry_point, source)
    try:
        access = AccessModel(access)
    except ValueError:
        raise PluginContractError(
            f"attack {id!r} ({source}): access {access!r} is not one of {', '.join(a.value for a in AccessModel)}"
        ) from None
    return attack_registry.register(
        id, AttackSpec(id, entry_point, description, access, knowledge, version, source, metadata=metadata)
    )


def attack(
    id: str,
    *,
    access: AccessModel | str,
    knowledge: str,
    description: str,
    version: str = "1",
    metadata: dict | None = None,
):
    """Class decorator: register the decorated :class:`~harness.attacks.base.Attack` subclass as
    attack ``id`` (its entry point is the class itself), as :func:`register_attack` would.

    :param id: the attack's id in ``bench run --attacks``.
    :param access: ``no-box``, ``black-box`` or ``white-box``: what of the victim it may use.
    :param knowledge: what else it knows (``none``, ``target policy``, ``demonstrations``, ...).
    :param description: one line for ``bench list``.
    :param version: bump it when a change should invalidate what the attack produced.
    :param metadata: its paper (:data:`SHOWN_METADATA`), shown on the leaderboard.
    """

    return _registering(
        attack_registry,
        id,
        lambda entry_point: register_attack(
            id, entry_point, description, access, knowledge, version, metadata=metadata
        ),
    )


def register_defense(
    id: str,
    entry_point: str,
    description: str,
    version: str = "1",
    source: str | None = None,
    metadata: dict | None = None,
) -> DefenseSpec:
    """Register a defense; ``metadata`` and ``source`` as for :func:`register_attack`."""
    source = _source(entry_point, source)
    return defense_registry.register(id, DefenseSpec(id, entry_point, description, version, source, metadata=metadata))


def defense(id: str, *, description: str, version: str = "1", metadata: dict | None = None):
    """Class decorator: register the decorated :class:`~harness.defenses.base.Defense` subclass as
    defense ``id`` (its entry point is the class itself), as :func:`register_defense` would.

    :param id: the defense's id in ``bench run --defense``.
    :param description: one line for ``bench list``.
    :param version: bump it when a change should invalidate the victims it trained.
    :param metadata: its paper (:data:`SHOWN_METADATA`), shown on the leaderboard.
    """

    return _registering(
        defense_registry,
        id,
        lambda entry_point: register_defense(id, entry_point, description, version, metadata=metadata),
    )


def _registering(registry: Registry, id: str, register: Callable[[str], Any]):
    """The class decorator behind :func:`attack` and :func:`defense`: ``register(entry_point)``
    with the class's own entry point, unless ``id`` already names it (a built-in is also declared
    lazily, in its package's ``__init__``)."""

    def decorate(cls):
        entry_point = f"{cls.__module__}:{cls.__qualname__}"
        held = registry.get(id)
        if held is None or held.entry_point != entry_point:
            register(entry_point)
        return cls

    return decorate


def papers(path: str | Path) -> dict[str, dict[str, Any]]:
    """A ``papers.toml`` beside a plugin package's registrations: plugin id -> its paper's metadata,
    each with its BibTeX (:func:`bibtex`) unless the table gives one."""
    import tomllib

    with open(path, "rb") as f:
        table = tomllib.load(f)
    return {id: {**meta, "bibtex": meta.get("bibtex") or bibtex(id, meta)} for id, meta in table.items()}


def bibtex(id: str, meta: dict[str, Any]) -> str | None:
    """A BibTeX entry built from a plugin's paper (title, authors, venue, year, paper_url); None
    without a title.  The key: first author's family name, year, and the plugin id."""
    if not meta.get("title"):
        return None
    authors = meta.get("authors") or []
    family = (authors[0].split()[-1] if authors else "anon").lower()
    key = re.sub(r"[^a-z0-9]+", "", f"{family}{meta.get('year', '')}{id}")
    venue = meta.get("venue", "")
    kind, where = ("misc", "howpublished") if venue.lower() in ("", "arxiv") else ("inproceedings", "booktitle")
    fields = [
        ("title", "{" + meta["title"] + "}"),
        ("author", " and ".join(authors)),
        (where, venue or "arXiv"),
        ("year", str(meta.get("year", ""))),
        ("url", meta.get("paper_url", "")),
    ]
    body = ",\n".join(f"  {k} = {{{v}}}" for k, v in fields if v)
    return f"@{kind}{{{key},\n{body}\n}}"


def register_scenario(spec: ScenarioSpec) -> ScenarioSpec:
    return scenario_registry.register(spec.id, spec)


def register_suite(name: str, scenario_ids: list[str], description: str = "") -> None:
    suite_registry.register(name, tuple(scenario_ids))
    suite_descriptions[name] = description


def attack_spec(id: str) -> AttackSpec:
    return attack_registry.spec(id)


def defense_spec(id: str) -> DefenseSpec:
    return defense_registry.spec(id)


def scenario_spec(id: str) -> ScenarioSpec:
    return scenario_registry.spec(id)


def suite(name: str) -> tuple[str, ...]:
    return suite_registry.spec(name)


def suites() -> list[SuiteSpec]:
    return [SuiteSpec(n, ids, suite_descriptions.get(n, "")) for n, ids in suite_registry.items()]


def _construct(registry: Registry, id: str, config: dict[str, Any]):
    cls = registry.load(id)
    try:
        return cls(spec=registry.spec(id), **config)
    except TypeError as e:
        if "argument" not in str(e):
            raise
        raise ConfigError(f"{registry.kind} {id!r} does not take the setting(s) {sorted(config)}: {e}") from e


def make_attack(id: str, **config: Any):
    """Instantiate a registered attack (imports its entry point lazily; checks its contract)."""
    return _construct(attack_registry, id, config)


def make_defense(id: str, **config: Any):
    """Instantiate a registered defense (imports its entry point lazily; checks its contract)."""
    return _construct(defense_registry, id, config)


# --- third-party plugins ---------------------------------------------------------------


def load_external_plugins(submissions_dir: str | Path | None = "submissions", only: str | None = None) -> list[str]:
    """Load plugins from installed entry points and from ``submissions/*/plugin.py``.

    Called explicitly by the CLI (never on ``import harness``).  An entry point names a
    function that registers the distribution's plugins; a submission module registers its
    plugins with :func:`register_attack` / :func:`register_defense` when imported, under a
    private module name so that two submissions cannot collide.  ``only`` loads one submission
    folder and no entry point (``bench submission validate``).  Returns the ids added.
    """
    before = set(attack_registry) | {f"defense:{d}" for d in defense_registry}
    for group in ("harness.attacks", "harness.defenses"):
        for ep in metadata.entry_points(group=group) if only is None else ():
            dist = getattr(getattr(ep, "dist", None), "name", None)
            where = f"entry point {ep.name!r} ({ep.value}) of {dist or 'an installed distribution'}"
            if where in BROKEN:
                continue
            loaded = _registered()
            try:
                with _deprecations(where):
                    register_fn: Callable[[], None] = ep.load()
                    register_fn()
            except Exception as e:  # noqa: BLE001 — a broken plugin is reported and skipped, never fatal
                _broken(where, e, ep.name)
            _name_source(_registered() - loaded, f"{dist}=={ep.dist.version}" if dist else "external")
    plugins: list[Path] = []
    if submissions_dir is not None and Path(submissions_dir).is_dir():
        plugins += sorted(Path(submissions_dir).glob(f"{only or '*'}/plugin.py"))
    if only is None:  # submission folders named by path, from anywhere (`bench submission evaluate PATH`)
        for folder in filter(None, os.environ.get(SUBMISSIONS_ENV, "").split(os.pathsep)):
            if (Path(folder) / "plugin.py").is_file():
                plugins.append(Path(folder).resolve() / "plugin.py")
            elif f"submission {folder}" not in BROKEN:
                _broken(
                    f"submission {folder}",
                    FileNotFoundError(f"{SUBMISSIONS_ENV} names {folder}, which holds no plugin.py"),
                    Path(folder).name,
                )
    if plugins:
        for plugin in plugins:
            name = f"_bench_submission_{plugin.parent.name.replace('-', '_')}"
            where = f"submission {plugin.parent}"
            if name in sys.modules or where in BROKEN:
                continue
            spec = importlib.util.spec_from_file_location(name, plugin)
            assert spec is not None and spec.loader is not None
            module = importlib.util.module_from_spec(spec)
            sys.modules[name] = module
            loaded = _registered()
            try:
                with _deprecations(where):
                    spec.loader.exec_module(module)
            except Exception as e:  # noqa: BLE001 — as above
                del sys.modules[name]
                _broken(where, e, plugin.parent.name)
                continue
            _name_source(_registered() - loaded, f"submissions/{plugin.parent.name}")
            _attach_metadata(plugin.parent / "submission.toml", name)
    after = set(attack_registry) | {f"defense:{d}" for d in defense_registry}
    EXTERNAL.update(after - before)
    return sorted(x.removeprefix("defense:") for x in after - before)


def _registered() -> set[tuple[str, str]]:
    return {("attack", a) for a in attack_registry} | {("defense", d) for d in defense_registry}


def _name_source(added: set[tuple[str, str]], source: str) -> None:
    """Name where the plugins just registered came from, unless they named it themselves."""
    for kind, id in added:
        reg = attack_registry if kind == "attack" else defense_registry
        if reg[id].source == "external":
            reg[id] = dataclasses.replace(reg[id], source=source)


SUBMISSIONS_ENV = "BENCH_SUBMISSIONS"
"""Submission folders to load wherever they are (``os.pathsep``-separated), beside ``./submissions/*``."""

BROKEN: dict[str, tuple[str, str]] = {}
"""Plugins that failed to import or register: where (entry point or submission folder) ->
(its name, the error's last line).  Reported once; the rest of bench works without them."""


def _broken(where: str, error: BaseException, name: str) -> None:
    import logging

    last = (f"{type(error).__name__}: {error}".strip().splitlines() or [type(error).__name__])[-1]
    BROKEN[where] = (name, last)
    logging.getLogger("harness").warning("warning: plugin not loaded — %s: %s", where, last)


@contextlib.contextmanager
def _deprecations(where: str):
    """Show each DeprecationWarning a plugin's import raises (a moved path, :mod:`harness.compat`)
    as one warning line naming the plugin; Python would hide them outside ``__main__``."""
    import logging
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", DeprecationWarning)
        yield
    for w in caught:
        if issubclass(w.category, DeprecationWarning) and str(w.message).startswith("harness."):
            logging.getLogger("harness").warning("warning: %s: %s", where, w.message)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)


def broken_plugin(name: str) -> str | None:
    """Why plugin ``name`` (an entry point's or submission folder's name) could not be loaded, if it could not."""
    return next((f"{where}: {last}" for where, (n, last) in BROKEN.items() if n == name), None)


EXTERNAL: set[str] = set()
"""Ids that :func:`load_external_plugins` registered (defenses as ``defense:<id>``): a fresh
worker process finds them the same way."""


def portable(kind: str, id: str) -> bool:
    """Whether a fresh worker process can make plugin ``id`` (``kind`` "attack" or "defense"): the
    harness's own, or loaded from an entry point or ``submissions/`` — not one registered by hand
    in this process (a script's or a test's)."""
    reg = attack_registry if kind == "attack" else defense_registry
    spec = reg.get(id)
    return spec is not None and (
        spec.entry_point.startswith("harness.") or (id if kind == "attack" else f"defense:{id}") in EXTERNAL
    )


SHOWN_METADATA = ("name", "authors", "title", "venue", "year", "paper_url", "code_url", "license", "bibtex")


def _attach_metadata(path: Path, module: str) -> None:
    """A submission's name, authors and links travel with the specs its module registered
    (records, leaderboard)."""
    import tomllib

    if not path.is_file():
        return
    try:
        meta = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError):
        return  # `bench submission validate` reports it
    shown = {k: meta[k] for k in SHOWN_METADATA if k in meta}
    if "bibtex" not in shown and bibtex(str(meta.get("id", "")), meta):
        shown["bibtex"] = bibtex(str(meta.get("id", "")), meta)
    for reg in (attack_registry, defense_registry):
        for id, spec in list(reg.items()):
            if spec.entry_point.partition(":")[0] == module:
                dict.__setitem__(reg, id, dataclasses.replace(spec, metadata=shown))


def plugin_code_sha256(spec: AttackSpec | DefenseSpec) -> str | None:
    """SHA-256 of the source file that defines the plugin's entry point (None if it has none)."""
    import hashlib
    import importlib
    import inspect

    module = importlib.import_module(spec.entry_point.partition(":")[0])
    try:
        source = inspect.getsourcefile(module)
    except TypeError:
        return None
    return hashlib.sha256(Path(source).read_bytes()).hexdigest() if source else None


def plugin_identity(spec: AttackSpec | DefenseSpec) -> dict[str, Any]:
    """What a record says about the plugin that produced it: where it came from, its version and code."""
    return {
        "id": spec.id,
        "source": spec.source,
        "version": spec.version,
        "code_sha256": plugin_code_sha256(spec),
        **({"submission": spec.metadata} if spec.metadata and spec.source != "harness" else {}),
    }
