"""bench: a reproducibility benchmark harness for behavior-targeted attacks and defenses
on deep RL agents (paper: BIA and TDRT).

``import harness`` registers the harness's own scenarios, attacks and defenses; it imports
no plugin code (entry points are lazy) and never loads third-party plugins — the CLI does
that explicitly with :func:`harness.core.registry.load_external_plugins`.
"""

from harness import attacks, compat, defenses, scenarios  # noqa: F401  (registrations only)
from harness.core.protocol import PROTOCOL_VERSION, Protocol

__version__ = "0.1.0"
compat.install()  # the module paths that moved stay importable, with a DeprecationWarning


def __getattr__(name: str):
    """``harness.benchmark`` is :func:`harness.api.benchmark` itself (its signature and
    documentation), imported on first use so that ``import harness`` stays light."""
    if name == "benchmark":
        from harness.api import benchmark

        return benchmark
    raise AttributeError(f"module 'harness' has no attribute {name!r}")


__all__ = ["Protocol", "PROTOCOL_VERSION", "benchmark", "__version__"]
