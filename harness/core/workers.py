"""The message protocol of env worker processes (the evaluator's and training's vector envs).

A worker answers every ``(command, payload)`` message with ``("ok", value)``, or once with
``("error", traceback)`` when something raised, and stops on ``"close"``; the parent gathers one
answer per worker and raises a worker's error with the worker's traceback.

A pool may keep one share of its envs in the calling process (:class:`LocalShare`, same
protocol, no pipe): the caller steps that share while the workers step theirs, so on 2 cores one
worker process and the caller share the envs.

Both ends poll for up to :data:`SPIN_S` before they block on the pipe.  On this machine's
virtual CPUs a process that blocks between two steps is woken up late: one worker stepping 8
Meta-World envs answered in 2.43 ms where the same envs step in 1.73 ms in-process, while an
empty round trip costs 0.09 ms.  Polling keeps the waiting side awake through the short gap
between two steps (the policy's forward pass) and gives up before it costs a core.
"""

from __future__ import annotations

import multiprocessing
import time
import traceback
from typing import Any, Callable

import numpy as np

SPIN_S = 0.002
"""Seconds a worker or the caller polls its pipe before blocking on it."""


SERVER_PRELOAD = ("harness.sb3.batched", "harness.pipeline.sandbox")
"""The modules whose functions the harness's forkserver children run: training env workers and
attack sandboxes (named, not imported: the server imports them)."""


def child_context(*modules: str):
    """The start method of the harness's child processes that must not inherit this process's
    memory (a victim's weights, locks, open files): ``forkserver``, whose server imports
    :data:`SERVER_PRELOAD` and ``modules`` once when it starts, so that each child forks from it
    with torch, SB3 and the env's module already loaded (``python benchmarks/worker_start.py`` on
    a slow pair: a training vec env's later starts 7.5 -> 3.6 s, a local pool of two workers
    5.0 -> 0.16 s).  One server serves the whole process: ``modules`` asked for after
    it started are imported by each child instead.  ``spawn`` where there is no forkserver."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(list(dict.fromkeys((*SERVER_PRELOAD, *modules))))
    return context


def start_server(*modules: str) -> None:
    """Start the forkserver of :func:`child_context` now, without waiting for it: it imports its
    modules while this process goes on with its own start-up (on two cores the two overlap), so
    that the first child forked later does not wait for those imports.  A no-op where there is no
    forkserver or once one is running."""
    context = child_context(*modules)
    if context.get_start_method() == "forkserver":
        from multiprocessing import forkserver

        forkserver.ensure_running()


def shares(n_envs: int, workers: int) -> list[slice]:
    """``n_envs`` envs in ``workers`` contiguous shares (at least 1, at most one per env), sizes
    differing by at most one; a pool steps the first in the calling process when it keeps one
    there (:class:`LocalShare`)."""
    workers = max(1, min(workers, n_envs))
    bounds = np.linspace(0, n_envs, workers + 1).round().astype(int)
    return [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]


def interleaved(n_envs: int, workers: int) -> list[slice]:
    """``n_envs`` envs in ``workers`` interleaved shares (share ``k``: envs ``k``, ``k + workers``,
    ...; at least 1, at most one per env, sizes differing by at most one): the evaluator's layout,
    whose first rows — where its last episodes go — then fall in different shares."""
    workers = max(1, min(workers, n_envs))
    return [slice(k, n_envs, workers) for k in range(workers)]


def _await(conn, spin_s: float) -> None:
    """Return once ``conn`` has data or ``spin_s`` has passed (then the caller's recv blocks)."""
    if spin_s <= 0 or conn.poll(0):
        return
    deadline = time.perf_counter() + spin_s
    while time.perf_counter() < deadline:
        if conn.poll(0):
            return


def serve(
    conn,
    setup: Callable[[], tuple[Any, Any]],
    handle: Callable[[Any, str, Any], Any],
    teardown: Callable[[Any], None],
    spin_s: float = SPIN_S,
) -> None:
    """A worker's loop: ``setup()`` returns (state, first answer); then each message is answered
    with ``handle(state, command, payload)`` until ``"close"``; ``teardown(state)`` at the end."""
    state = None
    try:
        state, first = setup()
        conn.send(("ok", first))
        while True:
            _await(conn, spin_s)
            command, payload = conn.recv()
            if command == "close":
                break
            conn.send(("ok", handle(state, command, payload)))
    except (EOFError, KeyboardInterrupt):
        pass
    except BaseException:  # noqa: BLE001 — the parent raises it with the worker's traceback
        try:
            conn.send(("error", traceback.format_exc()))
        except OSError:
            pass
    finally:
        if state is not None:
            teardown(state)
        conn.close()


class LocalShare:
    """A worker's end of the protocol run in the calling process: ``send`` keeps the message,
    ``recv`` handles it there and then.  Put it first in a pool's connections so that the caller
    steps its share while the worker processes step theirs."""

    def __init__(
        self,
        setup: Callable[[], tuple[Any, Any]],
        handle: Callable[[Any, str, Any], Any],
        teardown: Callable[[Any], None],
    ):
        self._handle, self._teardown = handle, teardown
        self._state, first = setup()
        self._pending: list[tuple[str, Any]] = []
        self._answers: list[tuple[str, Any]] = [("ok", first)]
        self.closed = False

    @property
    def state(self) -> Any:
        """What ``setup`` built (e.g. the share's envs)."""
        return self._state

    def poll(self, timeout: float = 0) -> bool:
        return True

    def send(self, message: tuple[str, Any]) -> None:
        command, _ = message
        if command == "close":
            self.close()
        else:
            self._pending.append(message)

    def recv(self) -> tuple[str, Any]:
        if self._answers:
            return self._answers.pop(0)
        if self.closed or not self._pending:
            raise EOFError("no request pending for the in-process share")
        command, payload = self._pending.pop(0)
        try:
            return "ok", self._handle(self._state, command, payload)
        except Exception:  # noqa: BLE001 — reported like a worker's error
            return "error", traceback.format_exc()

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._teardown(self._state)


def gather(conns, on_error: Callable[[], None], spin_s: float = SPIN_S) -> list[Any]:
    """One answer from each of ``conns``; a worker's error calls ``on_error()`` (close the pool),
    then raises ``RuntimeError`` with its traceback."""
    out = []
    for conn in conns:
        _await(conn, spin_s)
        status, value = conn.recv()
        if status == "error":
            on_error()
            raise RuntimeError(f"an environment worker failed:\n{value}")
        out.append(value)
    return out


def stop(conns, procs, timeout: float = 10) -> None:
    """Ask every worker to close, wait up to ``timeout`` s each, kill the ones still running."""
    for conn in conns:
        try:
            conn.send(("close", None))
        except OSError:
            pass
    for proc in procs:
        proc.join(timeout=timeout)
        if proc.is_alive():
            proc.kill()
