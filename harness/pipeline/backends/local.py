"""``local``: a pool of worker processes on this machine (:mod:`harness.pipeline.backends.pool`)."""

from __future__ import annotations

import os
import time

from harness.core.cores import machine_cores
from harness.pipeline.backends.base import Backend, lost, run_one
from harness.pipeline.runners import JobContext
from harness.pipeline.jobs import Job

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
        from harness.pipeline.backends.pool import WorkerPool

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
        out-of-memory killer, a segfault) failed, and only that job (:mod:`harness.pipeline.backends.pool`)."""
        finished = []
        for handle, outcome, died in self.pool.wait(handles):
            key = self.keys.pop(handle)
            if died is not None:
                outcome = lost(key, f"WorkerDied: the job's worker process {died}")
            finished.append((handle, outcome))
        return finished

    def close(self, abort: bool = False) -> None:
        self.pool.close(abort=abort)
