"""The message protocol of env worker processes (the evaluator's and training's vector envs).

A worker answers every ``(command, payload)`` message with ``("ok", value)``, or once with
``("error", traceback)`` when something raised, and stops on ``"close"``; the parent gathers one
answer per worker and raises a worker's error with the worker's traceback.
"""

from __future__ import annotations

import traceback
from typing import Any, Callable


def serve(conn, setup: Callable[[], tuple[Any, Any]], handle: Callable[[Any, str, Any], Any],
          teardown: Callable[[Any], None]) -> None:
    """A worker's loop: ``setup()`` returns (state, first answer); then each message is answered
    with ``handle(state, command, payload)`` until ``"close"``; ``teardown(state)`` at the end."""
    state = None
    try:
        state, first = setup()
        conn.send(("ok", first))
        while True:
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


def gather(conns, on_error: Callable[[], None]) -> list[Any]:
    """One answer from each of ``conns``; a worker's error calls ``on_error()`` (close the pool),
    then raises ``RuntimeError`` with its traceback."""
    out = []
    for conn in conns:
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
