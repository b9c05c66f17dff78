"""``ray``: Ray tasks, on a Ray cluster started for the run or one given by its address."""

from __future__ import annotations

import os

from harness.core.errors import ConfigError
from harness.pipeline.backends.base import Backend, job_cpus, lost, run_one
from harness.pipeline.jobs import Job
from harness.pipeline.runners import JobContext


class RayBackend(Backend):
    """Ray tasks with CPU requests (:func:`job_cpus`).  An address (``auto``, ``ray://host:10001``,
    ``host:6379``; else ``$RAY_ADDRESS``, as Ray reads it) joins a running cluster, whose workers
    must see the same cache and results paths; with neither, a local Ray cluster of ``workers``
    CPUs is started for this run."""

    def __init__(self, ctx: JobContext, workers: int | None, address: str | None):
        try:
            import ray
        except ImportError:
            from harness.core.errors import MissingDependencyError

            raise MissingDependencyError("--executor ray needs Ray: pip install -e '.[ray]'") from None
        self.ray, self.ctx = ray, ctx
        self.started = not ray.is_initialized()
        if self.started:
            given = f"--ray-address {address}"
            if not address and os.environ.get("RAY_ADDRESS"):
                address = os.environ["RAY_ADDRESS"]
                given = f"RAY_ADDRESS={address}"
            if address:
                check_ray_address(address, given)
            try:
                ray.init(
                    address=address or "local",
                    num_cpus=workers if address is None else None,
                    include_dashboard=False,
                    log_to_driver=False,
                    configure_logging=False,
                )
            except ConnectionError as e:  # e.g. "auto" on a machine where no Ray cluster runs
                raise ConfigError(f"{given}: {e}") from None
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.slots = min(workers, cpus) if workers else cpus
        self.cap = cpus
        self.task = ray.remote(run_one)
        self.keys: dict = {}

    def submit(self, job: Job):
        cpus = job_cpus(job, self.cap)
        handle = self.task.options(num_cpus=cpus).remote(job, self.ctx, cpus)
        self.keys[handle] = job.key
        return handle

    def wait(self, handles):
        """Outcomes of finished tasks; a task that Ray itself failed (its worker died, after Ray's
        retries; its node was lost) failed, and only that job."""
        ready, _ = self.ray.wait(handles, num_returns=1)
        finished = []
        for handle in ready:
            key = self.keys.pop(handle)
            try:
                outcome = self.ray.get(handle)
            except self.ray.exceptions.RayError as e:
                first = next((line for line in str(e).splitlines() if line.strip()), "")
                outcome = lost(key, f"{type(e).__name__}: {first}", str(e))
            finished.append((handle, outcome))
        return finished

    def close(self, abort: bool = False) -> None:
        if abort:  # on a cluster that outlives this run, its tasks would go on training unattended
            for handle in self.keys:
                self.ray.cancel(handle, force=True)
        if self.started:
            self.ray.shutdown()


RAY_CONNECT_TIMEOUT_S = 10.0
"""Seconds :func:`check_ray_address` waits for a Ray head to accept a connection."""


def check_ray_address(address: str, given: str = "") -> None:
    """Raise :class:`ConfigError` when nothing accepts a connection at a ``host:port`` or
    ``ray://host:port`` address: ``ray.init`` itself keeps retrying such an address for minutes
    (Ray 2.61, a closed port on this machine: still retrying after 3 minutes), printing only its
    own warnings.  Other forms (``auto``, a bare host) are left to Ray.  ``given``: how the user
    gave it, for the message (default ``--ray-address ADDRESS``)."""
    import socket

    host, _, port = address.split("://", 1)[-1].rpartition(":")
    if not host or not port.isdigit():
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=RAY_CONNECT_TIMEOUT_S).close()
    except OSError as e:
        raise ConfigError(
            f"{given or '--ray-address ' + address}: no Ray cluster answers there "
            f"({e.strerror or e}); start its head with `ray start --head` and pass the address "
            "it prints, or `auto` on one of its nodes"
        ) from None
