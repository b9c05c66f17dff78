"""The executors that run a job graph: ``serial`` (this process), ``local`` (a pool of worker
processes on this machine) and ``ray`` (Ray tasks, on a local or remote Ray cluster).

All three run the same job function (:func:`harness.pipeline.runners.execute`) and share one
scheduler (:func:`schedule`): a job starts as soon as the jobs it needs are finished — a
victim's attacks do not wait for the other victims — a failed job's dependents are skipped,
and independent jobs still run.  Workers share the artifact store and the results folder by
path, so both must be reachable from every worker (a shared filesystem on a real cluster;
docs/scaling.md).  Two workers or two ``bench`` processes that
need the same artifact never both build it: :func:`harness.pipeline.runners.execute` holds
a lock per cache key, and the second reuses what the first built.
"""

from __future__ import annotations

import dataclasses
import os
import time
import traceback
from typing import Any, Callable, Iterable

from harness.core.cores import machine_cores
from harness.core.errors import BenchError, ConfigError, StorageError, UnsupportedError, storage_error
from harness.core.progress import duration as _duration
from harness.pipeline.runners import JobContext, execute
from harness.pipeline.specs import Job

Echo = Callable[[str], None]


@dataclasses.dataclass(frozen=True)
class Outcome:
    """What a worker sends back for one job (plain data: it crosses process boundaries)."""

    key: str
    state: str  # "done" | "cached" | "zoo" | "failed"
    seconds: float = 0.0
    error: str | None = None  # "Type: message"
    traceback: str | None = None
    bench_error: bool = False  # a BenchError: its one line says it all
    storage: str | None = None  # the one-line StorageError of a full disk / unwritable folder


def lost(key: str, error: str, details: str = "") -> Outcome:
    """The outcome of a job whose process died under it: no traceback of its own, ``error`` says
    what happened (``details``, if any, go to its failure file)."""
    return Outcome(
        key, "failed", error=error, traceback=f"{error}\n" + (f"\n{details}\n" if details else ""), bench_error=True
    )


def run_one(job: Job, ctx: JobContext, threads: int | None = None) -> Outcome:
    """Run one job and report, never raise (the worker function of every executor)."""
    if threads:
        import torch

        from harness.engine import vector

        torch.set_num_threads(threads)
        vector.set_cores(threads)  # the evaluator's env workers use this job's share of the cores
    try:
        state, seconds = execute(job, ctx)
        return Outcome(job.key, state, seconds)
    except KeyboardInterrupt:
        raise
    except Exception as e:  # noqa: BLE001  (one job's failure must not lose the others)
        folder = ctx.results_dir if job.kind == "evaluate" else ctx.store_root
        stop = storage_error(e, f"to {folder}")
        return Outcome(
            job.key,
            "failed",
            error=f"{type(e).__name__}: {e}",
            traceback="".join(traceback.format_exception(e)),
            bench_error=isinstance(e, BenchError),
            storage=str(stop) if stop is not None else None,
        )


def job_cpus(job: Job, cap: int) -> int:
    """CPUs a job asks for: its env workers where they are subprocesses, else one; at most ``cap``."""
    from harness.core import registry
    from harness.engine.evaluate import EVAL_WIDTH

    scenario = registry.scenario_spec(job.spec["scenario"])
    if scenario.vec_env != "subproc":
        return 1
    if job.kind == "evaluate":
        episodes = job.spec.get("protocol", {}).get("episodes", EVAL_WIDTH)
        wanted = min(job.spec.get("evaluator", {}).get("width", EVAL_WIDTH), episodes)
    else:
        from harness.sb3.build import ppo_hyperparameters

        wanted = ppo_hyperparameters(scenario.family).get("n_envs", 1)
    return max(1, min(cap, wanted))


class Backend:
    """Where jobs run: ``submit`` starts one, ``wait`` returns the outcomes of some finished ones."""

    slots: int = 1

    def submit(self, job: Job) -> Any: ...

    def wait(self, handles: Iterable[Any]) -> list[tuple[Any, Outcome]]: ...

    def close(self, abort: bool = False) -> None:
        """Release the workers; ``abort``: the run is ending on an error (a full disk, Ctrl-C), so
        jobs still running are stopped rather than waited for — their artifacts are written
        atomically and their trainings go on from their snapshots when the command is re-run."""


def schedule(
    jobs: list[Job], backend: Backend, echo: Echo, report: Callable[[Job, Outcome], None], parallel: bool = True
) -> dict[str, str]:
    """Run ``jobs`` on ``backend`` in dependency order, up to ``backend.slots`` at a time."""
    index = {j.key: i for i, j in enumerate(jobs, 1)}
    status: dict[str, str] = {}
    start, ran = time.perf_counter(), []
    pending = list(jobs)
    running: dict[Any, Job] = {}
    finished = False
    try:
        while pending or running:
            for job in list(pending):
                blocked = [d for d in job.deps if status.get(d) in ("failed", "skipped")]
                if blocked:
                    pending.remove(job)
                    status[job.key] = "skipped"
                    echo(
                        f"[{index[job.key]}/{len(jobs)}] {job.label} ...\n        skipped: needs {blocked[0][:12]}, "
                        "which failed"
                    )
            ready = [
                j for j in pending if all(d not in index or status.get(d) in ("done", "cached", "zoo") for d in j.deps)
            ]
            for job in ready[: max(0, backend.slots - len(running))]:
                pending.remove(job)
                echo(f"[{index[job.key]}/{len(jobs)}] {job.label} ..." + (" (started)" if parallel else ""))
                running[backend.submit(job)] = job
            if not running:
                if pending and not ready:
                    raise RuntimeError("job graph has a cycle: " + ", ".join(j.label for j in pending))
                continue
            for handle, outcome in backend.wait(list(running)):
                job = running.pop(handle)
                if outcome.storage:  # a full disk or unwritable folder: every later job would fail too
                    raise StorageError(outcome.storage)
                status[job.key] = outcome.state
                report(job, outcome)
                if outcome.state == "done":
                    ran.append(outcome.seconds)
                if parallel:
                    echo(
                        progress_line(status, len(jobs), len(running), time.perf_counter() - start, ran, backend.slots)
                    )
        finished = True
    finally:
        backend.close(abort=not finished)
    return status


def progress_line(
    status: dict[str, str], total: int, running: int, elapsed: float, ran: list[float], slots: int
) -> str:
    """``jobs: 5 of 14 done (3 in earlier runs) · 2 running · 0 failed · 7 left · 3m10s elapsed, ~6m left``
    (one line per event, readable in a log file): "done" counts the planned jobs finished in this run
    or found done from earlier ones (cached, or in the zoo), so a resumed grid shows how far it is.
    The estimate: the mean time of the jobs run so far, per slot."""
    finished = sum(v in ("done", "cached", "zoo") for v in status.values())
    earlier = sum(v in ("cached", "zoo") for v in status.values())
    failed = sum(v in ("failed", "skipped") for v in status.values())
    left = total - finished - failed - running
    line = (
        f"        jobs: {finished} of {total} done ({earlier} in earlier runs) · {running} running · "
        f"{failed} failed · {left} left · {_duration(elapsed)} elapsed"
    )
    if ran and (left or running):
        line += f", ~{_duration(sum(ran) / len(ran) * (left + running) / max(1, slots))} left"
    return line


ORPHAN_POLL_S = 0.5


def exit_with_parent(parent: int) -> None:
    """A pool worker's initializer: end the worker when the ``bench`` process ``parent`` that
    started the pool is gone.  Without it a ``bench run`` killed with SIGKILL left its workers
    training on (holding their jobs' key locks, so the re-run waited for them) and then idling
    forever.  The re-run resumes their trainings from their snapshots (harness/sb3/checkpoint.py).
    The worker's own parent is the forkserver it forked from, which exits with ``bench``; either
    going away ends the worker."""
    import threading

    starter = os.getppid()

    def alive() -> bool:
        try:
            os.kill(parent, 0)
        except (ProcessLookupError, PermissionError):  # gone, or its pid now another user's process
            return False
        return os.getppid() == starter

    def watch() -> None:
        while alive():
            time.sleep(ORPHAN_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


POOL_PRELOAD = ("harness.pipeline.runners", "harness.sb3.build", "harness.engine.evaluate")
"""What the local pool's server imports for its workers (torch, SB3, gymnasium and the job runner)."""


def start_local_pool_server() -> None:
    """Start the local pool's server at once (:func:`harness.core.workers.start_server`): its
    imports of torch, SB3 and the harness then overlap this process's start-up instead of holding
    up the first job (on the EPYC pair the first submit waited 1.7 s for them after the parent's
    own 2.3 s of imports)."""
    from harness.core import workers as workers_protocol

    workers_protocol.start_server(*POOL_PRELOAD)


class LocalBackend(Backend):
    """A pool of ``workers`` processes on this machine, forked from a server process that has
    imported the harness once (:func:`harness.core.workers.child_context`; no state of this
    process is inherited, as on a cluster): a worker starts in milliseconds instead of paying a
    fresh interpreter's imports of the harness, torch and SB3 (seconds of CPU each, which the
    serial executor pays once; ``python benchmarks/worker_start.py``).  Each worker imports the
    simulators and third-party plugins its jobs need."""

    def __init__(self, ctx: JobContext, workers: int):
        from harness.core import workers as workers_protocol
        from harness.pipeline.pool import WorkerPool

        self.ctx, self.slots = ctx, workers
        self.threads = max(1, machine_cores() // workers)
        self.pool = WorkerPool(
            workers,
            workers_protocol.child_context(*POOL_PRELOAD),
            initializer=exit_with_parent,
            initargs=(os.getpid(),),
        )
        self.keys: dict[int, str] = {}

    def submit(self, job: Job):
        handle = self.pool.submit(run_one, job, self.ctx, self.threads)
        self.keys[handle] = job.key
        return handle

    def wait(self, handles):
        """Outcomes of finished jobs; a job whose worker process died (a SIGKILL from the
        out-of-memory killer, a segfault) failed, and only that job (:mod:`harness.pipeline.pool`)."""
        finished = []
        for handle, outcome, died in self.pool.wait(handles):
            key = self.keys.pop(handle)
            if died is not None:
                outcome = lost(key, f"WorkerDied: the job's worker process {died}")
            finished.append((handle, outcome))
        return finished

    def close(self, abort: bool = False) -> None:
        self.pool.close(abort=abort)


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


def default_workers() -> int:
    return machine_cores()


def make_backend(name: str, ctx: JobContext, workers: int | None, address: str | None) -> Backend:
    if name == "local":
        return LocalBackend(ctx, workers or default_workers())
    if name == "ray":
        return RayBackend(ctx, workers, address)
    raise UnsupportedError(f"executor {name!r} has no backend")
