"""Running a job graph: :func:`run` plans and executes on ``serial``, ``local`` or ``ray``
(:mod:`harness.pipeline.backends`), writing one line per job and a summary.

:func:`run` plans a request once, saves the run's config beside its results and hands the
jobs to an executor; :func:`run_jobs` runs an already built job list (the Python API).
"""

from __future__ import annotations

import dataclasses
import datetime
import os
import sys
import time
from pathlib import Path
from typing import Callable

from harness.core.cores import machine_cores
from harness.core.errors import StorageError, UnknownPluginError, UnsupportedError, storage_error
from harness.core.io import atomic_write_json, atomic_write_text, content_key
from harness.core.provenance import hardware
from harness.pipeline.backends import EXECUTORS, make_backend
from harness.pipeline.backends.base import Echo, schedule
from harness.pipeline.plan import RunRequest, plan
from harness.pipeline.estimate import Measurements, expected_seconds
from harness.pipeline.runners import JobContext, _zoo, job_state, to_compute
from harness.pipeline.jobs import Job


def _stderr(text: str) -> None:
    print(text, file=sys.stderr)


@dataclasses.dataclass(frozen=True)
class RunResult:
    jobs: list[Job]
    status: dict[str, str]  # job key -> "done" | "cached" | "zoo" | "failed" | "skipped"

    @property
    def failed(self) -> list[Job]:
        return [j for j in self.jobs if self.status.get(j.key) == "failed"]

    @property
    def cells(self) -> list[str]:
        """Keys of the evaluated cells (their records' keys)."""
        return [j.key for j in self.jobs if j.kind == "evaluate"]


def describe(jobs: list[Job], ctx: JobContext | None = None) -> str:
    """The job graph as text (``bench run --dry-run``)."""
    index = {j.key: i for i, j in enumerate(jobs)}
    zoo = _zoo(ctx) if ctx is not None else None
    shipped = zoo.shipped() if zoo is not None else {}
    shown = {"cached": "  [cached]", "zoo": "  [from the zoo]", "to run": "  [to run]"}
    lines = []
    for i, job in enumerate(jobs):
        deps = ", ".join(f"#{index[d] + 1}" for d in job.deps if d in index) or "-"
        state = shown[job_state(job, ctx, shipped)] if ctx is not None else ""
        lines.append(f"#{i + 1:<3} {job.kind:<14} {job.label}  (key {job.key[:12]}, needs {deps}){state}")
    return "\n".join(lines)


def _report(job: Job, outcome, ctx: JobContext, echo: Echo, parallel: bool) -> None:
    """One line per finished job; a failure keeps its traceback in the results folder."""
    what = f": {job.label}" if parallel else ""
    if outcome.state == "failed":
        path = Path(ctx.results_dir) / "failures" / f"{job.key[:12]}.txt"
        atomic_write_text(path, f"{job.label}\n\n{outcome.traceback}")
        if not outcome.bench_error:
            echo(outcome.traceback.rstrip())
        echo(f"        FAILED{what}: {outcome.error} (traceback in {path})")
    elif outcome.state == "cached":
        echo(f"        reused from cache{what} (key {job.key[:12]})")
    elif outcome.state == "zoo":
        echo(f"        from the zoo{what} (key {job.key[:12]}, checksums verified)")
    else:
        echo(f"        done in {outcome.seconds:.1f}s{what} (key {job.key[:12]}){_resumed(job, ctx)}")


def _resumed(job: Job, ctx: JobContext) -> str:
    """ ", resumed from a snapshot at step N" for a training that went on from where a killed run
    left it (harness/sb3/checkpoint.py)."""
    if job.kind == "evaluate":
        return ""
    try:
        steps = ctx.store.manifest(job.key).get("result", {}).get("resumed_at_steps") or []
    except (OSError, ValueError):
        return ""
    return f", resumed from a snapshot at step {steps[-1]:,}" if steps else ""


def resolve_auto(jobs: list[Job], ctx: JobContext) -> str:
    """What ``--executor auto`` (the default) runs on: ``local`` — one job per core, side by side —
    when this machine has several cores and at least two jobs are left to compute; ``serial`` for
    a run whose work is seconds (nothing left to compute, smoke budgets: starting a pool of worker
    processes, each importing torch and the simulators, costs more than it saves), for victims
    passed as Python objects, and for plugins registered by hand in this process (a worker could
    not make them)."""
    from harness.core import registry

    if machine_cores() < 2 or ctx.victims:
        return "serial"
    for job in jobs:
        defense, attack = job.spec.get("defense"), job.spec.get("attack")
        trained_by_a_defense = job.kind == "train_victim" or (
            job.kind in ("fit_adversary", "evaluate")
            and job.spec.get("kind") != "target"
            and job.spec.get("victim", {}).get("source") == "harness"
        )
        if trained_by_a_defense and defense and not registry.portable("defense", defense):
            return "serial"
        if attack and not registry.portable("attack", attack):
            return "serial"

    def budget(job: Job) -> str | None:
        b = job.spec.get("budget")
        return b.get("name") if isinstance(b, dict) else b

    pending = to_compute([j for j in jobs if budget(j) != "smoke"], ctx)
    return "local" if len(pending) >= 2 else "serial"


def likely_local(executor: str, workers: int | None, budget: str) -> bool:
    """Whether a run will likely run on the local pool, before it is planned: ``local``, or
    ``auto`` with several workers, or on several cores at a budget other than smoke (what
    :func:`resolve_auto` then picks unless everything is cached).  ``bench run`` then starts the
    pool's server at once (:func:`harness.pipeline.backends.local.start_local_pool_server`), so that
    its imports overlap the caller's start-up; a run that goes serial leaves it idle."""
    return executor == "local" or (
        executor == "auto" and machine_cores() >= 2 and (workers not in (None, 1) or budget != "smoke")
    )


def check_executor(name: str) -> None:
    if name not in EXECUTORS:
        raise UnknownPluginError("executor", name, list(EXECUTORS))


def run_graph(
    jobs: list[Job],
    ctx: JobContext,
    executor: str,
    echo: Echo,
    workers: int | None = None,
    address: str | None = None,
    started: Callable[[], None] | None = None,
    measured: Measurements | None = None,
) -> dict[str, str]:
    """Run the job graph on one executor; returns each job's status.  ``started`` is called once
    the executor is up (a refused address or pool writes nothing before that).  ``measured``: the
    stored wall times the progress line's time left is estimated from (default: those of the
    run's cache, zoo and results)."""
    backend = make_backend(executor, ctx, workers, address)
    if started is not None:
        started()
    parallel = executor != "serial"
    expected = None
    if parallel:
        echo(f"{executor} executor: {backend.slots} job(s) at a time")
        expected = expected_seconds(to_compute(jobs, ctx), measured or stored_measurements(ctx))
    return schedule(
        jobs, backend, echo, lambda job, outcome: _report(job, outcome, ctx, echo, parallel), parallel, expected
    )


def stored_measurements(ctx: JobContext, *results: str | Path) -> Measurements:
    """The wall times stored in the run's cache, its zoo, its results and any other ``results``
    folders (the published records), compared with this machine's CPU."""
    zoo = _zoo(ctx)
    here = str(hardware()["cpu_capability"])
    return Measurements.gather(
        ctx.store_root, zoo.root if zoo is not None else None, ctx.results_dir, *results, here=here
    )


def save_run(ctx: JobContext, config: dict, jobs: list[Job], executor: str) -> Path:
    """Write the run's config (with its concrete seeds) and job keys beside its results."""
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    # the process id keeps two identical runs started in the same second apart
    path = Path(ctx.results_dir) / "runs" / f"{stamp}-{content_key(config)[:8]}-{os.getpid()}.json"
    atomic_write_json(
        path, {"request": config, "command": ctx.command, "executor": executor, "jobs": [j.key for j in jobs]}
    )
    return path


def run_jobs(
    jobs: list[Job],
    ctx: JobContext,
    executor: str = "serial",
    echo: Echo = _stderr,
    summary: bool = True,
    workers: int | None = None,
    address: str | None = None,
    started: Callable[[], None] | None = None,
    measured: Measurements | None = None,
) -> RunResult:
    check_executor(executor)
    if ctx.victims and executor not in ("serial", "auto"):
        raise UnsupportedError("victims passed as Python objects run only on the serial executor")
    start = time.perf_counter()

    def on_start() -> None:  # nothing is written before the executor is up
        for tmp in ctx.store.clean_stale_temporaries():
            echo(f"note: removed {tmp}, left by a build whose process died")
        if started is not None:
            started()

    if executor == "auto":
        executor = "local" if workers not in (None, 1) else resolve_auto(jobs, ctx)
    status = run_graph(jobs, ctx, executor, echo, workers, address, on_start, measured)
    count = {s: sum(v == s for v in status.values()) for s in ("cached", "zoo", "failed", "skipped")}
    ran = len(jobs) - sum(count.values())
    if summary:
        echo(
            f"{len(jobs)} jobs in {time.perf_counter() - start:.1f}s: {ran} run, {count['cached']} reused"
            + (f", {count['zoo']} from the zoo" if count["zoo"] else "")
            + (f", {count['failed']} failed, {count['skipped']} skipped" if count["failed"] else "")
        )
    return RunResult(jobs, status)


def check_writable(*folders: str | Path) -> None:
    """Fail before any job runs when a folder the run writes to cannot be written.  Creates nothing:
    a missing folder is judged by the nearest folder above it that exists (a probe file there is
    removed at once), so a refused run leaves no folder behind."""
    import tempfile

    for folder in folders:
        existing = Path(folder).absolute()
        while not existing.exists() and existing != existing.parent:
            existing = existing.parent
        try:
            if not existing.is_dir():
                raise NotADirectoryError(f"{existing} is not a folder")
            with tempfile.TemporaryFile(dir=existing):
                pass
        except OSError as e:
            raise StorageError(
                f"cannot write to {folder}: {e.strerror or e} (choose another folder with "
                "--results / --cache, or fix its permissions)"
            ) from None


def run(
    request: RunRequest,
    ctx: JobContext,
    executor: str = "serial",
    echo: Echo = _stderr,
    workers: int | None = None,
    address: str | None = None,
    measured: Measurements | None = None,
    jobs: list[Job] | None = None,
) -> RunResult:
    """Plan, save the run's config beside its results, and execute (``measured`` as for
    :func:`run_graph`; ``jobs``: the request's plan, already made and perhaps pruned)."""
    check_executor(executor)
    jobs = plan(request) if jobs is None else jobs
    check_writable(ctx.results_dir, ctx.store_root)

    def started() -> None:
        try:
            save_run(ctx, request.to_dict(), jobs, executor)
        except OSError as e:
            raise (storage_error(e) or e) from None

    return run_jobs(jobs, ctx, executor, echo, workers=workers, address=address, started=started, measured=measured)
