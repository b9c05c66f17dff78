"""The local executor's worker processes: each runs one job at a time, and one that dies takes
only its own job with it.

``concurrent.futures.ProcessPoolExecutor`` treats the death of any worker (the out-of-memory
killer's SIGKILL, a segfault in a simulator or in a third-party plugin) as a broken pool: every
running job fails with ``BrokenProcessPool``, the other workers are terminated mid-job, and the
pool takes no more work, so one such job ended the whole ``bench run`` with a traceback — and the
same command, re-run, met the same job and died again.  Here each worker has its own pipe and the
parent waits on the pipes and on the processes' sentinels together: a worker that dies is the job
it was given, which is reported as failed (its exit code or signal), and a fresh worker takes its
place while the others go on.  Workers are long-lived, as a pool's are: a worker keeps what it has
imported and built (simulators, the evaluator's env workers) for its next job.
"""

from __future__ import annotations

import os
import signal
import time
from multiprocessing.connection import wait
from typing import Any, Callable

from harness.core.signals import stop_on_sigterm

ABORT_GRACE_S = 5.0
"""Seconds an aborting pool lets its running calls end by themselves before it terminates them."""

SIGNAL_HINTS = {signal.SIGKILL: "as the kernel's out-of-memory killer does", signal.SIGSEGV: "a crash in native code"}
"""What a worker's fatal signal most likely means, for the failure's message."""


def death(exitcode: int | None) -> str:
    """``killed by SIGKILL (as the kernel's out-of-memory killer does)``, ``exited with code 3``."""
    if exitcode is None:
        return "ended"
    if exitcode < 0:
        try:
            sig = signal.Signals(-exitcode)
        except ValueError:
            return f"killed by signal {-exitcode}"
        hint = SIGNAL_HINTS.get(sig)
        return f"killed by {sig.name}" + (f" ({hint})" if hint else "")
    return f"exited with code {exitcode}"


def _serve(conn, initializer: Callable[..., None] | None, initargs: tuple) -> None:
    """A worker: run each ``(function, args)`` received and send back what it returns.  SIGINT —
    Ctrl-C, which reaches the workers with ``bench`` — or SIGTERM — an aborting pool's
    :meth:`WorkerPool.close`, which a worker of a ``bench`` started in the background, where SIGINT
    is ignored, still hears — ends it quietly, as an exception does, so that what the job holds
    is released (its env workers; its named semaphores, which a killed process leaves to the
    resource tracker, which warns about them when ``bench`` exits): ``bench`` says what to do."""
    try:
        with stop_on_sigterm():
            if initializer is not None:
                initializer(*initargs)
            while True:
                message = conn.recv()
                if message is None:
                    return
                function, args = message
                conn.send(function(*args))
    except (EOFError, KeyboardInterrupt):
        return


class _Worker:
    def __init__(self, context, initializer, initargs):
        self.conn, child = context.Pipe()
        # not a daemon: a job starts processes of its own (env workers, attack sandboxes)
        self.process = context.Process(target=_serve, args=(child, initializer, initargs))
        self.process.start()
        child.close()
        self.task: Any = None  # the handle of the job it runs; None when idle


class WorkerPool:
    """``workers`` processes from ``context``, each set up by ``initializer(*initargs)``.

    :meth:`submit` gives a function call to an idle worker (there must be one: a scheduler keeps at
    most ``workers`` calls running) and returns its handle; :meth:`wait` blocks until some of the
    given handles finish and returns ``(handle, result, None)`` for a call that returned and
    ``(handle, None, how_it_died)`` for one whose worker died, which is then replaced by a fresh
    worker (``replace``)."""

    def __init__(self, workers: int, context, initializer: Callable[..., None] | None = None, initargs: tuple = ()):
        self._context, self._initializer, self._initargs = context, initializer, initargs
        self._workers = [_Worker(context, initializer, initargs) for _ in range(workers)]
        self._next = 0

    def submit(self, function: Callable[..., Any], *args: Any) -> int:
        worker = next((w for w in self._workers if w.task is None), None)
        if worker is None:
            raise RuntimeError("every worker of the pool is busy")
        self._next += 1
        worker.conn.send((function, args))
        worker.task = self._next
        return self._next

    def wait(self, handles, replace: bool = True, timeout: float | None = None) -> list[tuple[int, Any, str | None]]:
        wanted = set(handles)
        busy = [w for w in self._workers if w.task in wanted]
        if not busy:
            return []
        wait([w.conn for w in busy] + [w.process.sentinel for w in busy], timeout)
        finished = []
        for w in busy:
            if w.conn.poll():
                try:
                    finished.append((w.task, w.conn.recv(), None))
                    w.task = None
                    continue
                except (EOFError, OSError):
                    pass  # it died after it started to answer: as below
            elif w.process.is_alive():
                continue
            w.process.join()
            finished.append((w.task, None, death(w.process.exitcode)))
            w.conn.close()
            self._workers.remove(w)
            if replace:
                self._workers.append(_Worker(self._context, self._initializer, self._initargs))
        return finished

    def close(self, abort: bool = False, timeout: float = 10) -> None:
        """Wait for the calls still running, then stop every worker, killing one that does not stop
        within ``timeout`` seconds.  ``abort``: give running calls :data:`ABORT_GRACE_S` to end
        (after Ctrl-C, which reaches the workers too, they are tidying up), then stop them
        (SIGTERM, which :func:`_serve` takes as Ctrl-C), then kill those still running after
        ``timeout`` seconds."""
        if abort:
            self._await_running(ABORT_GRACE_S)
            self._signal_running(signal.SIGTERM)
            self._await_running(timeout)
            self._signal_running(signal.SIGKILL)
        self._await_running(None)
        for w in self._workers:
            try:
                w.conn.send(None)
            except OSError:
                pass
        for w in self._workers:
            w.process.join(timeout=timeout)
            if w.process.is_alive():
                w.process.kill()
                w.process.join()
            w.conn.close()
        self._workers = []

    def _running(self) -> list[int]:
        return [w.task for w in self._workers if w.task is not None]

    def _await_running(self, seconds: float | None) -> None:
        """Return once no call runs, or after ``seconds`` (None: no limit); results are dropped."""
        deadline = None if seconds is None else time.monotonic() + seconds
        while self._running():
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                return
            self.wait(self._running(), replace=False, timeout=left)

    def _signal_running(self, sig: signal.Signals) -> None:
        for w in self._workers:
            if w.task is not None and w.process.pid is not None:
                try:
                    os.kill(w.process.pid, sig)
                except ProcessLookupError:  # it has just ended
                    pass
