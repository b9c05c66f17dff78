"""SIGTERM handled as Ctrl-C is.

``kill PID``, a batch scheduler's stop and a machine's shutdown send SIGTERM; a run started in
the background by a shell script (``bench run … > grid.log 2>&1 &``) also ignores SIGINT, which
the shell masks for its background jobs, so SIGTERM is the only way to stop it that lets it tidy
up.  :func:`stop_on_sigterm` makes SIGTERM raise :class:`Terminated`, a ``KeyboardInterrupt``, so
every path that ends a run or a worker cleanly on Ctrl-C (finished jobs cached, an unfinished
training's last snapshot kept, workers and their env processes released) ends it on SIGTERM too.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from typing import Iterator


class Terminated(KeyboardInterrupt):
    """Raised in the main thread on SIGTERM once :func:`stop_on_sigterm` has run."""

    exit_code = 128 + signal.SIGTERM


def _raise_terminated(signum, frame) -> None:
    raise Terminated()


@contextlib.contextmanager
def stop_on_sigterm() -> Iterator[None]:
    """Within the block, SIGTERM raises :class:`Terminated`; the previous handler comes back after
    it.  Off the main thread, where Python runs no signal handler, it changes nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
