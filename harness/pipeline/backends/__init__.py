"""The backends that run a job graph, one per module, all driven by one scheduler
(:func:`harness.pipeline.backends.base.schedule`) and running one job function
(:func:`harness.pipeline.backends.base.run_one`):

- ``serial`` (:mod:`.serial`): this process, one job at a time;
- ``local`` (:mod:`.local`): a pool of worker processes on this machine (:mod:`.pool`);
- ``ray`` (:mod:`.ray`): Ray tasks on a local or remote Ray cluster.

Workers share the artifact store and the results folder by path, so both must be reachable from
every worker (a shared filesystem on a real cluster; docs/scaling.md).
"""

from __future__ import annotations

from harness.core.cores import machine_cores
from harness.core.errors import UnsupportedError
from harness.pipeline.backends.base import Backend
from harness.pipeline.runners import JobContext

EXECUTORS = ("auto", "serial", "local", "ray")


def default_workers() -> int:
    """Jobs at a time for ``local`` and ``ray`` when ``--workers`` is not given: this machine's cores."""
    return machine_cores()


def make_backend(name: str, ctx: JobContext, workers: int | None = None, address: str | None = None) -> Backend:
    """The backend called ``name`` (one of :data:`EXECUTORS` but ``auto``)."""
    if name == "serial":
        from harness.pipeline.backends.serial import SerialBackend

        return SerialBackend(ctx)
    if name == "local":
        from harness.pipeline.backends.local import LocalBackend

        return LocalBackend(ctx, workers or default_workers())
    if name == "ray":
        from harness.pipeline.backends.ray import RayBackend

        return RayBackend(ctx, workers, address)
    raise UnsupportedError(f"executor {name!r} has no backend")
