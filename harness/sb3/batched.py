"""An SB3 ``VecEnv`` with several environments per worker process, for training.

SB3's ``SubprocVecEnv`` gives every env its own process, so one step of 8 envs costs 8 pipe round
trips, and on a 2-core machine 8 processes take turns on 2 cores; for a simulator as fast as
Meta-World's the round trips cost more than the physics (``harness/engine/vector.py`` measured the
same for evaluation).  :class:`BatchedSubprocVecEnv` splits the envs into ``workers`` contiguous
shares (sizes differing by at most one), the first stepped in the training process and each other
in a worker process (:mod:`harness.core.workers`), every share held in SB3's own ``DummyVecEnv``
— so auto-reset, ``terminal_observation`` and ``TimeLimit.truncated`` are SB3's — and each worker
answering one message per step with the stacked results.  Every env is stepped exactly as it
would be alone, so a training run gives the same result with any number of workers, and the same
as ``DummyVecEnv`` and ``SubprocVecEnv`` (``tests/test_batched_vec_env.py``): cache keys do not
depend on it.
"""

from __future__ import annotations

import multiprocessing
from typing import Any, Callable, Sequence

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv
from stable_baselines3.common.vec_env.base_vec_env import CloudpickleWrapper

from harness.core import workers as workers_protocol


def _handle(venv: DummyVecEnv, command: str, data: Any) -> Any:
    if command == "step":
        venv.step_async(data)
        return venv.step_wait()
    if command == "reset":
        seeds, options = data
        venv._seeds, venv._options = list(seeds), list(options)  # DummyVecEnv.reset reads and clears them
        return venv.reset()
    if command == "get_attr":
        name, indices = data
        return venv.get_attr(name, indices)
    if command == "set_attr":
        name, value, indices = data
        return venv.set_attr(name, value, indices)
    if command == "env_method":
        name, args, kwargs, indices = data
        return venv.env_method(name, *args, indices=indices, **kwargs)
    if command == "is_wrapped":
        cls, indices = data
        return venv.env_is_wrapped(cls, indices)
    raise ValueError(f"unknown command {command!r}")


def _setup(fns: list[Callable[[], gym.Env]]):
    venv = DummyVecEnv(fns)
    return venv, (venv.observation_space, venv.action_space)


def _worker(remote, parent_remote, fns: CloudpickleWrapper) -> None:
    parent_remote.close()
    workers_protocol.serve(remote, lambda: _setup(fns.var), _handle, lambda venv: venv.close())


class BatchedSubprocVecEnv(VecEnv):
    """``len(env_fns)`` envs in ``workers`` shares, one round trip per worker process per step.

    ``preload`` names modules the env functions need (their factories' packages), imported once
    by the forkserver the workers start from (:func:`harness.core.workers.child_context`).
    With ``in_process`` (default) the first share steps in this process while the worker
    processes step the others (:class:`harness.core.workers.LocalShare`): ``workers`` shares
    then start ``workers - 1`` processes, and 1 share is all envs here, as ``DummyVecEnv``."""

    def __init__(
        self,
        env_fns: list[Callable[[], gym.Env]],
        workers: int,
        start_method: str | None = None,
        in_process: bool = True,
        preload: Sequence[str] = (),
    ):
        n_envs = len(env_fns)
        self._slices = workers_protocol.shares(n_envs, workers)
        # by default a forkserver that has imported the harness and ``preload`` (the envs' modules)
        # once: no fork of this (threaded, victim-holding) process, and no fresh imports per worker
        ctx = (
            workers_protocol.child_context(*preload)
            if start_method is None
            else multiprocessing.get_context(start_method)
        )
        self.remotes, self.processes = [], []
        for part in self._slices[1 if in_process else 0 :]:
            remote, child = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(child, remote, CloudpickleWrapper(env_fns[part])), daemon=True)
            proc.start()
            child.close()
            self.remotes.append(remote)
            self.processes.append(proc)
        if in_process:
            local = env_fns[self._slices[0]]
            self.remotes.insert(
                0, workers_protocol.LocalShare(lambda: _setup(local), _handle, lambda venv: venv.close())
            )
        self.waiting, self.closed = False, False
        observation_space, action_space = self._gather(self.remotes[:1])[0]
        self._gather(self.remotes[1:])
        super().__init__(n_envs, observation_space, action_space)

    @property
    def workers(self) -> int:
        """Shares of envs (the one in this process included)."""
        return len(self.remotes)

    def _gather(self, remotes) -> list[Any]:
        return workers_protocol.gather(remotes, self.close)

    def _shares(self, indices) -> list[tuple[int, list[int], list[int]]]:
        """(worker, positions in the request, env indices local to that worker) for ``indices``."""
        wanted = list(self._get_indices(indices))
        shares = []
        for w, part in enumerate(self._slices):
            pos = [k for k, i in enumerate(wanted) if part.start <= i < part.stop]
            if pos:
                shares.append((w, pos, [wanted[k] - part.start for k in pos]))
        return shares

    def _call(self, command: str, make_payload, indices) -> list[Any]:
        shares = self._shares(indices)
        for w, _, local in shares:
            self.remotes[w].send((command, make_payload(local)))
        results: list[Any] = [None] * len(list(self._get_indices(indices)))
        for (w, pos, _), values in zip(shares, self._gather([self.remotes[w] for w, _, _ in shares])):
            for k, value in zip(pos, values if values is not None else [None] * len(pos)):
                results[k] = value
        return results

    def step_async(self, actions: np.ndarray) -> None:
        for remote, part in zip(self.remotes, self._slices):
            remote.send(("step", actions[part]))
        self.waiting = True

    def step_wait(self):
        results = self._gather(self.remotes)
        self.waiting = False
        obs = np.concatenate([r[0] for r in results])
        rewards = np.concatenate([r[1] for r in results])
        dones = np.concatenate([r[2] for r in results])
        infos = [info for r in results for info in r[3]]
        return obs, rewards, dones, infos

    def reset(self):
        for remote, part in zip(self.remotes, self._slices):
            remote.send(("reset", (self._seeds[part], self._options[part])))
        obs = np.concatenate(self._gather(self.remotes))
        self._reset_seeds()
        self._reset_options()
        return obs

    def close(self) -> None:
        if self.closed:
            return
        if self.waiting:
            for remote in self.remotes:
                try:
                    remote.recv()
                except (EOFError, OSError):
                    pass
        workers_protocol.stop(self.remotes, self.processes)
        self.closed = True

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return self._call("get_attr", lambda local: (attr_name, local), indices)

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        self._call("set_attr", lambda local: (attr_name, value, local), indices)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        return self._call("env_method", lambda local: (method_name, method_args, method_kwargs, local), indices)

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices=None) -> list[bool]:
        return self._call("is_wrapped", lambda local: (wrapper_class, local), indices)

    def get_images(self) -> Sequence[np.ndarray | None]:
        return self.env_method("render")
