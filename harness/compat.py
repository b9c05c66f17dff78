"""Public module paths that moved, kept importable for plugins written against them.

The paths below were the documented plugin API before the package was layered
(``core ← sb3 ← engine ← plugins ← pipeline``).  Importing one still works and gives the module
at its new path — the very same module object, so what it returns is unchanged — with a
``DeprecationWarning`` that names the new path.

Deprecation policy: a public path that moves stays importable this way for at least one
release (``harness.__version__`` minor version) after the move, and is removed only with a
note in the changelog.  Public paths today: ``harness.core.registry`` (``register_attack``,
``register_defense``, ``make_attack``, ``make_defense``, the specs), ``harness.attacks.base``
(``Attack``, ``FitContext``), ``harness.defenses.base`` (``Defense``, ``TrainContext``),
``harness.defenses.ppo`` (``PPODefense``), ``harness.sb3.victim`` (``Victim``,
``action_params``), ``harness.core.protocol`` and ``harness.results``.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import warnings

MOVED = {
    "harness.registry": "harness.core.registry",
    "harness.protocol": "harness.core.protocol",
    "harness.threat": "harness.core.threat",
    "harness.io": "harness.core.io",
    "harness.seeding": "harness.core.seeding",
    "harness.provenance": "harness.core.provenance",
    "harness.victim": "harness.sb3.victim",
    "harness.normalization": "harness.sb3.normalization",
    "harness.progress": "harness.sb3.progress",
    "harness.evaluate": "harness.engine.evaluate",
    "harness.mhat": "harness.engine.mhat",
    "harness.demos": "harness.engine.demos",
}
"""Old public path -> where the module lives now (moved by the layering, release 0.1)."""


class _MovedModuleLoader(importlib.abc.Loader):
    def __init__(self, new: str):
        self.new = new

    def create_module(self, spec):
        warnings.warn(
            f"{spec.name} moved to {self.new}; import it from there (the old path is deprecated "
            "and will be removed after the next release)",
            DeprecationWarning,
            stacklevel=2,
        )
        return importlib.import_module(self.new)

    def exec_module(self, module) -> None:  # the module is the new one, already executed
        pass


class _MovedModuleFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path=None, target=None):
        new = MOVED.get(fullname)
        if new is None:
            return None
        return importlib.machinery.ModuleSpec(fullname, _MovedModuleLoader(new))


def install() -> None:
    """Make the old paths importable (idempotent; ``import harness`` calls it)."""
    if not any(isinstance(f, _MovedModuleFinder) for f in sys.meta_path):
        sys.meta_path.append(_MovedModuleFinder())
