"""``ray``: Ray tasks, on a Ray cluster started for the run or one given by its address."""

from __future__ import annotations

import os
import sys
import time
from typing import Any

from harness.core.errors import ConfigError
from harness.pipeline.backends import shipping
from harness.pipeline.backends.base import Backend, job_cpus, lost, run_one
from harness.pipeline.jobs import Job
from harness.pipeline.runners import JobContext


class RayBackend(Backend):
    """Ray tasks with CPU requests (:func:`job_cpus`).  An address (``auto``, ``ray://host:10001``,
    ``host:6379``; else ``$RAY_ADDRESS``, as Ray reads it) joins a running cluster; with neither, a
    local Ray cluster of ``workers`` CPUs is started for this run.

    Files: at start one probe task per node checks whether it sees the head's cache and results
    folders (:mod:`harness.pipeline.backends.shipping`).  Where every node does, jobs read and write
    them directly, as on one machine.  Where one does not, every job's upstream artifacts travel
    to it through Ray's object store and its artifact or record comes back the same way, verified
    by checksum at each end; jobs whose output the head already has (cached, or in the zoo) run on
    the head and never travel."""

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
        self.token = shipping.mark_head(ctx)
        self.ship = bool(self._nodes_without_files())
        self.task = ray.remote(shipping.run_on_node)
        self.keys: dict = {}  # running task -> its job's key
        self.done: dict = {}  # handle of a job the head ran itself -> its outcome
        self.jobs: dict = {}  # handle -> job (to commit what comes back)
        self.packed: dict[str, Any] = {}  # artifact key -> its tar in the object store (put once)
        self.transfer = shipping.Transfer()
        self.shipped_jobs = 0

    def _nodes_without_files(self) -> list[str]:
        """The alive nodes that do not see the head's cache and results folders (one probe each)."""
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        probe = self.ray.remote(num_cpus=0)(shipping.shares_files)
        nodes = [n["NodeID"] for n in self.ray.nodes() if n.get("Alive")]
        probes = [
            probe.options(scheduling_strategy=NodeAffinitySchedulingStrategy(node, soft=False)).remote(
                self.ctx, self.token
            )
            for node in nodes
        ]
        answers = []
        for ref in probes:
            try:
                answers.append(self.ray.get(ref))
            except self.ray.exceptions.RayError:  # a node that died and is not yet marked so: not a node
                answers.append(True)
        return [node for node, shares in zip(nodes, answers) if not shares]

    def _upstream(self, job: Job) -> tuple[list[str], list[Any]]:
        keys = [k for k in job.deps if self.ctx.store.has(k, repair=False)]
        for key in keys:
            if key not in self.packed:
                self.packed[key] = self.ray.put(shipping.pack_artifact(self.ctx.store, key))
        return keys, [self.packed[k] for k in keys]

    def submit(self, job: Job):
        cpus = job_cpus(job, self.cap)
        if self.ship and not self.ctx.force and _head_has(job, self.ctx):
            handle = object()  # cached, or seeded from the zoo: nothing to compute, nothing to move
            self.done[handle] = run_one(job, self.ctx)
            return handle
        keys, refs = self._upstream(job) if self.ship else ([], [])
        handle = self.task.options(num_cpus=cpus, max_retries=0).remote(job, self.ctx, cpus, self.token, keys, *refs)
        self.keys[handle], self.jobs[handle] = job.key, job
        return handle

    def wait(self, handles):
        """Outcomes of finished tasks; a task that Ray itself failed (its worker died, its node was
        lost) failed, and only that job: Ray does not retry it (a retry could wait forever for a
        node that is gone), and the next run resumes it, as with the local pool.  What a node shipped back is
        committed to the head's cache or results folder before its outcome is reported."""
        ready = [h for h in handles if h in self.done]
        if ready:
            return [(h, self.done.pop(h)) for h in ready]
        ready, _ = self.ray.wait(list(handles), num_returns=1)
        finished = []
        for handle in ready:
            key, job = self.keys.pop(handle), self.jobs.pop(handle)
            try:
                outcome, data, transfer = self.ray.get(handle)
                if data is not None:
                    start = time.perf_counter()
                    shipping.commit_output(job, self.ctx, data)
                    transfer.seconds += time.perf_counter() - start
                if transfer.shipped:
                    self.transfer.add(transfer)
                    self.shipped_jobs += 1
            except self.ray.exceptions.RayError as e:
                first = next((line for line in str(e).splitlines() if line.strip()), "")
                outcome = lost(key, f"{type(e).__name__}: {first}", str(e))
            except Exception as e:  # noqa: BLE001  (what came back did not verify: that job fails alone)
                outcome = lost(key, f"TransferError: the job's output did not arrive intact ({e})")
            finished.append((handle, outcome))
        return finished

    def summary(self) -> str | None:
        """One line on what travelled through the object store, if anything did."""
        if not self.shipped_jobs:
            return None
        mb = lambda n: n / 1e6  # noqa: E731
        return (
            f"ray: {self.shipped_jobs} job(s) ran on nodes without the head's files: "
            f"{mb(self.transfer.bytes_in):.1f} MB of upstream artifacts sent, "
            f"{mb(self.transfer.bytes_out):.1f} MB of outputs returned, "
            f"{self.transfer.seconds:.1f} s packing, unpacking and verifying"
        )

    def close(self, abort: bool = False) -> None:
        if abort:  # on a cluster that outlives this run, its tasks would go on training unattended
            for handle in self.keys:
                self.ray.cancel(handle, force=True)
        line = self.summary()
        if line:
            print(line, file=sys.stderr, flush=True)
        if self.started:
            self.ray.shutdown()


def _head_has(job: Job, ctx: JobContext) -> bool:
    """Whether the head already holds the job's output, or can seed it from the zoo."""
    from harness.pipeline.runners import _zoo, is_done

    if is_done(job, ctx, repair=False):
        return True
    zoo = _zoo(ctx)
    return job.kind != "evaluate" and zoo is not None and job.key in zoo.shipped()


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
