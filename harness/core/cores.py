"""How many cores this process may use for env worker processes.

An executor running several jobs side by side gives each its share (:func:`set_cores`); the
evaluator (:mod:`harness.engine.vector`) and the training envs (:mod:`harness.sb3.batched`) size
their worker pools from it.
"""

from __future__ import annotations

import os

_CORES: int | None = None


def set_cores(cores: int | None) -> None:
    """The cores this process may use for env workers; None: all of the machine's."""
    global _CORES
    _CORES = cores


def machine_cores() -> int:
    """The cores this process may run on: its CPU affinity where the OS keeps one (``taskset``, a
    container's or a batch scheduler's cpuset), else the machine's count: a run pinned to one core
    steps its envs in its own process rather than in a worker that could only share its core."""
    count = os.cpu_count() or 1
    try:
        return max(1, min(count, len(os.sched_getaffinity(0))))
    except (AttributeError, OSError):  # no affinity on this OS
        return count


def default_workers(n_envs: int) -> int:
    """Env worker processes for ``n_envs`` envs: one per core of this process's share."""
    return max(1, min(n_envs, _CORES or machine_cores()))
