"""What every backend shares: the job function a worker runs (:func:`run_one`), the
:class:`Backend` interface, and the one scheduler (:func:`schedule`) that drives them all: a job
starts as soon as the jobs it needs are finished — a victim's attacks do not wait for the other
victims — a failed job's dependents are skipped, and independent jobs still run.  Two workers or
two ``bench`` processes that need the same artifact never both build it:
:func:`harness.pipeline.runners.execute` holds a lock per cache key, and the second reuses what
the first built.
"""

from __future__ import annotations

import dataclasses
import statistics
import time
import traceback
from typing import Any, Callable, Iterable

from harness.core.errors import BenchError, StorageError, storage_error
from harness.core.progress import duration as _duration
from harness.pipeline.runners import JobContext, execute
from harness.pipeline.jobs import Job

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
    jobs: list[Job],
    backend: Backend,
    echo: Echo,
    report: Callable[[Job, Outcome], None],
    parallel: bool = True,
    expected: dict[str, float | None] | None = None,
) -> dict[str, str]:
    """Run ``jobs`` on ``backend`` in dependency order, up to ``backend.slots`` at a time.

    :param expected: the expected wall seconds of each job left to compute (None where nothing
        comparable was measured; a job absent is expected to be found done), from
        :func:`harness.pipeline.estimate.expected_seconds`: the progress line's time left is then
        :class:`TimeLeft`'s, else the mean time of the jobs run so far.
    """
    index = {j.key: i for i, j in enumerate(jobs, 1)}
    status: dict[str, str] = {}
    start, ran = time.perf_counter(), []
    clock = TimeLeft(expected) if expected is not None else None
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
                if clock is not None:
                    clock.started(job.key)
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
                if clock is not None:
                    clock.finished(job.key, outcome.seconds if outcome.state == "done" else None)
                if parallel:
                    left = clock.seconds(backend.slots) if clock is not None else None
                    echo(
                        progress_line(
                            status, len(jobs), len(running), time.perf_counter() - start, ran, backend.slots, left
                        )
                    )
        finished = True
    finally:
        backend.close(abort=not finished)
    return status


class TimeLeft:
    """A run's wall time left, counted down from each job's expected seconds (the dry run's
    figures) and calibrated by the jobs this run has computed: the expected seconds of the jobs not
    yet finished, times the ratio of measured to expected seconds so far, less the time each
    running job has had, spread over the slots.  The ratio counts the estimate itself as
    :attr:`PRIOR_S` seconds of jobs that took what was expected, so that one short job (a 30-s
    evaluation twice as slow as expected) does not double hours of trainings left."""

    PRIOR_S = 600.0

    def __init__(self, expected: dict[str, float | None]):
        self.expected = dict(expected)
        self.since: dict[str, float] = {}
        self.measured = self.predicted = 0.0
        self.unmeasured: list[float] = []  # seconds of the jobs run that had no expectation

    def started(self, key: str) -> None:
        self.since[key] = time.perf_counter()

    def finished(self, key: str, seconds: float | None) -> None:
        """``seconds``: the job's wall time if it was computed (None: cached, failed, skipped)."""
        self.since.pop(key, None)
        guess = self.expected.pop(key, None)
        if seconds is not None:
            if guess:
                self.measured, self.predicted = self.measured + seconds, self.predicted + guess
            else:
                self.unmeasured.append(seconds)

    def seconds(self, slots: int) -> float | None:
        """The time left, or None when nothing left has an expectation."""
        if not self.expected:
            return None
        ratio = (self.measured + self.PRIOR_S) / (self.predicted + self.PRIOR_S)
        fallback = statistics.mean(self.unmeasured) if self.unmeasured else None
        now, total, known = time.perf_counter(), 0.0, False
        for key, guess in self.expected.items():
            if guess is None:
                if fallback is None:
                    continue
                guess, scale = fallback, 1.0
            else:
                scale = ratio
            known = True
            total += max(0.0, guess * scale - (now - self.since[key] if key in self.since else 0.0))
        return total / max(1, slots) if known else None


def progress_line(
    status: dict[str, str],
    total: int,
    running: int,
    elapsed: float,
    ran: list[float],
    slots: int,
    left_s: float | None = None,
) -> str:
    """``jobs: 5 of 14 done (3 in earlier runs) · 2 running · 0 failed · 7 left · 3m10s elapsed, ~6m left``
    (one line per event, readable in a log file): "done" counts the planned jobs finished in this run
    or found done from earlier ones (cached, or in the zoo), so a resumed grid shows how far it is.
    The time left: ``left_s`` (:class:`TimeLeft`) if given, else the mean time of the jobs run so
    far, per slot."""
    finished = sum(v in ("done", "cached", "zoo") for v in status.values())
    earlier = sum(v in ("cached", "zoo") for v in status.values())
    failed = sum(v in ("failed", "skipped") for v in status.values())
    left = total - finished - failed - running
    line = (
        f"        jobs: {finished} of {total} done ({earlier} in earlier runs) · {running} running · "
        f"{failed} failed · {left} left · {_duration(elapsed)} elapsed"
    )
    if left_s is not None and (left or running):
        line += f", ~{_duration(left_s)} left"
    elif ran and (left or running):
        line += f", ~{_duration(sum(ran) / len(ran) * (left + running) / max(1, slots))} left"
    return line
