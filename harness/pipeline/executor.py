"""Executors run a job graph.  ``serial`` is the reference; a process-pool and a Ray
executor run the same :func:`harness.pipeline.jobs.execute` on the same job specs."""

from __future__ import annotations

import datetime
import logging
import sys
import time
from pathlib import Path
from typing import Callable

from harness.io import atomic_write_json, content_key
from harness.pipeline.jobs import Job, JobContext, execute, is_done
from harness.pipeline.plan import RunRequest, plan

log = logging.getLogger("harness")


def describe(jobs: list[Job], ctx: JobContext | None = None) -> str:
    """The job graph as text (``bench run --dry-run``)."""
    index = {j.key: i for i, j in enumerate(jobs)}
    lines = []
    for i, job in enumerate(jobs):
        deps = ", ".join(f"#{index[d] + 1}" for d in job.deps if d in index) or "-"
        state = ""
        if ctx is not None:
            state = "  [cached]" if is_done(job, ctx) else "  [to run]"
        lines.append(f"#{i + 1:<3} {job.kind:<14} {job.label}  (key {job.key[:12]}, needs {deps}){state}")
    return "\n".join(lines)


def run_serial(jobs: list[Job], ctx: JobContext, echo: Callable[[str], None]) -> dict[str, str]:
    status: dict[str, str] = {}
    for i, job in enumerate(jobs, 1):
        echo(f"[{i}/{len(jobs)}] {job.label} ...")
        state, seconds = execute(job, ctx)
        status[job.key] = state
        if state == "cached":
            echo(f"        reused from cache (key {job.key[:12]})")
        else:
            echo(f"        done in {seconds:.1f}s (key {job.key[:12]})")
    return status


EXECUTORS = {"serial": run_serial}


def run(request: RunRequest, ctx: JobContext, executor: str = "serial",
        echo: Callable[[str], None] = lambda s: print(s, file=sys.stderr)) -> dict[str, str]:
    """Plan, save the run's config beside its results, and execute."""
    if executor not in EXECUTORS:
        from harness.registry import UnknownPluginError

        raise UnknownPluginError("executor", executor, list(EXECUTORS))
    jobs = plan(request)
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    config = request.to_dict()
    atomic_write_json(Path(ctx.results_dir) / "runs" / f"{stamp}-{content_key(config)[:8]}.json",
                      {"request": config, "command": ctx.command, "jobs": [j.key for j in jobs]})
    start = time.perf_counter()
    status = EXECUTORS[executor](jobs, ctx, echo)
    cached = sum(s == "cached" for s in status.values())
    echo(f"{len(jobs)} jobs in {time.perf_counter() - start:.1f}s: {len(jobs) - cached} run, {cached} reused")
    return status
