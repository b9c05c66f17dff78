"""Several environments per worker process: one pipe round trip per worker per step.

gymnasium's ``AsyncVectorEnv`` gives every env its own process, so a step of 8 envs costs 8
round trips; for a simulator as fast as Meta-World's that costs more than the physics
(measured on window-close-v3, 2 cores: one process stepping 8 envs 4,050 steps/s, 8 worker
processes 2,420).  :class:`BatchedVectorEnv` splits the envs into ``workers`` shares (default:
one per core, at most one per env): the first steps in the evaluator's process, each of the
others in a worker process that steps its share in a loop and sends the stacked results back
(:mod:`harness.core.workers`).  It keeps the part of gymnasium's vector API the evaluator uses —
``reset(seed=..., options={"reset_mask": ...})`` and ``step`` without autoreset, infos as
``{name: values, "_name": mask}`` — and its results do not depend on the number of workers:
each env is stepped exactly as it would be alone.
"""

from __future__ import annotations

import multiprocessing
from typing import Any, Callable

import gymnasium as gym
import numpy as np

from harness.core import workers as workers_protocol
from harness.core.cores import default_workers, set_cores  # noqa: F401  (re-exported: executors set a job's share)


def _setup(fns: list[Callable[[], gym.Env]]):
    envs = [fn() for fn in fns]
    return envs, (envs[0].observation_space, envs[0].action_space)


def _kept(result, names):
    """A step's result with only the info values named in ``names`` (all where None)."""
    if names is None:
        return result
    obs, reward, terminated, truncated, info = result
    return obs, reward, terminated, truncated, {k: info[k] for k in names if k in info}


def _handle(envs, command, payload):
    if command == "step":
        actions, active, names = payload
        return [_kept(env.step(a), names) if m else None for env, a, m in zip(envs, actions, active)]
    if command == "reset":
        seeds, mask = payload
        return [env.reset(seed=s) if m else None for env, s, m in zip(envs, seeds, mask)]
    raise ValueError(f"unknown command {command!r}")


def _close(envs) -> None:
    for env in envs:
        env.close()


def _worker(conn, fns: list[Callable[[], gym.Env]]) -> None:
    workers_protocol.serve(conn, lambda: _setup(fns), _handle, _close)


class BatchedVectorEnv:
    """``len(fns)`` envs in ``workers`` shares, the first stepped in this process (``in_process``)
    while forked worker processes step the others; the API subset of ``gymnasium.vector`` that
    :func:`harness.engine.evaluate.evaluate` uses.

    The shares interleave (share ``k`` holds envs ``k``, ``k + workers``, ...; sizes differ by at
    most one): the evaluator hands its last episodes to the first rows that finish, which for a
    fixed-length task are rows 0, 1, ..., so these fall in different processes instead of all in
    the first share while the others idle (a 50-episode cell of width 8 on 2 cores: its last 2
    episodes one per process, not both in this one).  Which process steps a row changes no
    result: rows, batches and episodes are the same."""

    def __init__(self, fns: list[Callable[[], gym.Env]], workers: int | None = None, in_process: bool = True):
        self.num_envs = len(fns)
        self._slices = workers_protocol.interleaved(self.num_envs, workers or default_workers(self.num_envs))
        context = multiprocessing.get_context("fork")
        self._conns, self._procs = [], []
        for part in self._slices[1 if in_process else 0 :]:
            parent, child = context.Pipe()
            proc = context.Process(target=_worker, args=(child, fns[part]), daemon=True)
            proc.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(proc)
        if in_process:  # built after the forks, so that no worker inherits a copy of these envs
            local = self._slices[0]
            self._conns.insert(0, workers_protocol.LocalShare(lambda: _setup(fns[local]), _handle, _close))
        spaces = self._gather()
        self.single_observation_space, self.single_action_space = spaces[0]
        self._obs = np.zeros((self.num_envs, *self.single_observation_space.shape), self.single_observation_space.dtype)
        self.closed = False

    @property
    def envs(self) -> list[gym.Env]:
        """The envs, when every one steps in this process (one in-process share, no workers)."""
        if self._procs or not isinstance(self._conns[0], workers_protocol.LocalShare):
            raise AttributeError("the envs of a BatchedVectorEnv with worker processes live in those processes")
        return self._conns[0].state

    def _gather(self) -> list[Any]:
        return workers_protocol.gather(self._conns, self.close)

    def reset(self, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        seeds = seed if isinstance(seed, list) else [None if seed is None else seed + i for i in range(self.num_envs)]
        mask = (
            np.ones(self.num_envs, bool)
            if not options or "reset_mask" not in options
            else np.asarray(options["reset_mask"], bool)
        )
        for conn, part in zip(self._conns, self._slices):
            conn.send(("reset", (seeds[part], mask[part])))
        infos: list[dict] = [{} for _ in range(self.num_envs)]
        for part, results in zip(self._slices, self._gather()):
            for i, result in zip(range(self.num_envs)[part], results):
                if result is not None:
                    self._obs[i], infos[i] = result
        return self._obs.copy(), _vector_info(infos)

    def step(self, actions: np.ndarray, active: np.ndarray | None = None, info_names: tuple[str, ...] | None = None):
        """Step every env, or only those where ``active`` is true: the others are not stepped
        (their observation stays, reward 0, not done, no info) and a share with none active is
        not messaged — the evaluator's idle rows, once every episode has been handed out.

        ``info_names``: the info values to return (None: all) — the evaluator reads one, the
        success flag, of a Meta-World env's seven; building the vector info of eight envs' seven
        values cost it ~67 µs a step (one, 16 µs) in its serial part."""
        actions = np.asarray(actions)
        active = np.ones(self.num_envs, bool) if active is None else np.asarray(active, bool)
        busy = [(conn, part) for conn, part in zip(self._conns, self._slices) if active[part].any()]
        for conn, part in busy:
            conn.send(("step", (actions[part], active[part], info_names)))
        rewards = np.zeros(self.num_envs)
        terminated = np.zeros(self.num_envs, bool)
        truncated = np.zeros(self.num_envs, bool)
        infos: list[dict] = [{} for _ in range(self.num_envs)]
        for (_, part), results in zip(busy, workers_protocol.gather([c for c, _ in busy], self.close)):
            for i, result in zip(range(self.num_envs)[part], results):
                if result is not None:
                    self._obs[i], rewards[i], terminated[i], truncated[i], infos[i] = result
        return self._obs.copy(), rewards, terminated, truncated, _vector_info(infos)

    def close(self) -> None:
        if getattr(self, "closed", True) and not self._procs:
            return
        workers_protocol.stop(self._conns, self._procs)
        self._conns, self._procs, self.closed = [], [], True


_SCALARS = (bool, int, float, np.number, np.bool_)
"""The info values a vector info carries (gymnasium's): Python and NumPy numbers and bools."""


def _vector_info(infos: list[dict]) -> dict[str, np.ndarray]:
    """Per-env infos as gymnasium's vector envs give them: scalar values and a ``_name`` mask
    (one ``isinstance`` per value: with ``np.isscalar`` beside it this took twice as long, 91 µs
    a step of 8 Meta-World infos, in the evaluator's serial part)."""
    out: dict[str, np.ndarray] = {}
    names = {k: isinstance(v, (bool, np.bool_)) for info in infos for k, v in info.items() if isinstance(v, _SCALARS)}
    for name in sorted(names):
        absent = False if names[name] else 0  # a flag stays a bool array where some env has no info
        out[name] = np.array([info.get(name, absent) for info in infos])
        out[f"_{name}"] = np.array([name in info for info in infos])
    return out
