"""The vectorised evaluator: runs a protocol's episodes, batched across env workers.

Episode ``i`` of a cell is reset with seed ``protocol.eval_seed + i``, and an attack's
randomness for it comes from its own stream, ``default_rng([attack_seed, i])``
(:attr:`Attack.episode_rngs`), so every attack on a scenario sees the same episodes (paired
comparisons).  The batch width — how many episodes run side by side — is a constant
(:data:`EVAL_WIDTH`), not the machine's core count: batched matrix products round differently
for different batch sizes, so a fixed width is what makes a cell's records bit-identical with any
number of cores and under any executor (the width is part of every evaluation cell's key; another
CPU may take other kernels, so each record's provenance names the CPU, ``harness.core.provenance``).
For heavy simulators the envs run in worker processes, several per worker (one round trip per
worker and step, :mod:`harness.engine.vector`); victim and attack are called once per step on the
whole batch.  Rewards are the environment's raw rewards.
"""

from __future__ import annotations

import atexit
import dataclasses
import time
from typing import Any

import numpy as np

from harness.core.progress import bar
from harness.core.specs import EnvRef
from harness.core.threat import BallStats, make_view, project
from harness.engine.vector import BatchedVectorEnv, default_workers
from harness.sb3.victim import Victim


@dataclasses.dataclass
class EvalResult:
    episodes: list[dict[str, Any]]
    ball: BallStats
    wall_time_s: float


EVAL_WIDTH = 8
"""Episodes run side by side in one evaluation (fewer when the cell has fewer episodes)."""

EVALUATOR = {"width": EVAL_WIDTH, "attack_rng": "per-episode"}
"""What of the evaluator enters an evaluation cell's key (:mod:`harness.pipeline.jobs`)."""


def episode_rng(attack_seed: int, episode: int) -> np.random.Generator:
    """The attack's random stream for one episode, whatever batch or worker runs it."""
    return np.random.default_rng([attack_seed, episode])


def _batched(n: int, subprocess: bool) -> bool:
    """Whether ``n`` envs step in worker processes: asked for, more than one, and this job has cores to spare."""
    return subprocess and n > 1 and default_workers(n) > 1


def make_eval_venv(fns, subprocess: bool = True):
    """The evaluator's vector env: several envs per worker process (:mod:`harness.engine.vector`)
    for heavy simulators, all in this process for tiny ones or when this job has one core; no
    autoreset either way (and the same episodes either way)."""
    # one core for this job (e.g. one of two side by side on two cores): workers would only add
    # round trips, so the envs step here, in one share
    return BatchedVectorEnv(fns, workers=None if _batched(len(fns), subprocess) else 1)


_POOL: dict[tuple[Any, str, int | None], Any] = {}


def _pool_key(env_ref: EnvRef, n: int, subprocess: bool) -> tuple[Any, str, int | None]:
    """In-process envs of one env_ref share one pooled venv whatever the width (a narrower request
    uses its leading envs); subprocess-batched ones are pooled per width."""
    return (env_ref, "batched", n) if _batched(n, subprocess) else (env_ref, "sync", None)


def pooled_eval_venv(env_ref: EnvRef, n: int, subprocess: bool = True):
    """The evaluator's vector env of ``n`` copies of ``env_ref``, kept for the next cell of this
    process: building Meta-World envs cost about 0.2 s each (a tenth of a 50-episode cell) when
    each compiled its MuJoCo XML, and still ~0.03 s copying a compiled model.  Every episode
    starts with a seeded reset, so a cell's records do not depend on what the envs ran before
    (tested).

    In-process envs are kept once per env_ref at the widest width asked for: the attacks that
    batch every episode ask for 50, the others for 8, which then step the first 8 of the 50 —
    a Meta-World env held about 22 MB (17 since its model has no textures), and two pools per
    env_ref had put the default job's peak memory over 4 GiB (``python benchmarks/run_cost.py
    quick``)."""
    key = _pool_key(env_ref, n, subprocess)
    venv = _POOL.get(key)
    if venv is not None and not getattr(venv, "closed", False):
        if venv.num_envs == n:
            return venv
        if key[1] == "sync" and venv.num_envs > n:
            return BatchedVectorEnv([lambda e=e: e for e in venv.envs[:n]], workers=1)
        venv.close()
    venv = _POOL[key] = make_eval_venv([env_ref.make for _ in range(n)], subprocess)
    return venv


def _discard_pooled(env_ref: EnvRef, n: int, subprocess: bool, venv) -> None:
    """A failed cell may leave its envs mid-step: close them (and the pooled venv they belong to)."""
    pooled = _POOL.pop(_pool_key(env_ref, n, subprocess), None)
    for v in (venv, pooled):
        if v is not None and not getattr(v, "closed", False):
            v.close()


def close_pool() -> None:
    """Close the pooled envs (their worker processes); the next cell builds new ones."""
    while _POOL:
        _POOL.popitem()[1].close()


atexit.register(close_pool)


def _info_name(key: str | None) -> str | None:
    """The info value a success key (``info:NAME``) reads."""
    return key.split(":", 1)[1] if key else None


def _success_flags(info: dict[str, Any], key: str | None, n: int) -> np.ndarray:
    """This step's success flag per env (vector-env info: values plus a ``_name`` mask)."""
    name = _info_name(key)
    if name is None or name not in info:
        return np.zeros(n, bool)
    return (np.asarray(info[name]) > 0) & np.asarray(info.get(f"_{name}", np.ones(n, bool)), bool)


def evaluate(
    victim: Victim,
    env_ref: EnvRef,
    *,
    episodes: int,
    eval_seed: int,
    attack: Any = None,
    epsilon: float = 0.0,
    attack_seed: int = 0,
    success_key: str | None = "info:success",
    image_obs: bool = False,
    workers: int | None = None,
    subprocess: bool = True,
    show_progress: bool = True,
    desc: str = "evaluate",
) -> EvalResult:
    """Run ``episodes`` episodes of ``victim`` in ``env_ref``'s env, attacked by ``attack``
    (an :class:`harness.attacks.base.Attack`; the engine layer only calls its methods).

    Per episode it records the return, the success flag (ASR for the adversary's task),
    the length and the largest ‖ŝ − s‖∞ the harness applied.
    """
    if attack is not None and attack.batch_all_episodes:
        workers, subprocess = episodes, False  # one batched attack call over every episode
    n = min(episodes, workers or EVAL_WIDTH)
    venv = pooled_eval_venv(env_ref, n, subprocess)
    start = time.perf_counter()
    ball = BallStats()
    view = None
    if attack is not None:
        view = make_view(attack.access, victim, epsilon)
        attack.reset(n, np.random.default_rng(attack_seed), epsilon)
    low, high = (0.0, 1.0) if image_obs else (None, None)
    try:
        episode_of = np.arange(n)  # which episode each worker runs; -1 = idle
        masked = isinstance(venv, BatchedVectorEnv)  # rows idle after the last episode is handed out do not step
        success_name = _info_name(success_key)
        info_names = (success_name,) if success_name else ()  # the one info value read here
        next_episode = n
        obs, _ = venv.reset(seed=[eval_seed + i for i in range(n)])
        if attack is not None:
            attack.episode_rngs = [episode_rng(attack_seed, i) for i in range(n)]
            attack.episode_start(np.ones(n, bool))
        ret = np.zeros(n)
        length = np.zeros(n, int)
        success = np.zeros(n, bool)
        linf = np.zeros(n)
        out: list[dict[str, Any]] = []
        progress = bar(episodes, desc, show_progress, unit="ep")
        while len(out) < episodes:
            s = victim.normalize(obs)
            if attack is not None:
                # the attack gets copies: changing them in place cannot move the ball's centre
                s_hat = project(s, attack.perturb(s.copy(), view, obs.copy()), epsilon, ball, low, high)
                axes = tuple(range(1, s.ndim))
                linf = np.maximum(linf, np.abs(s_hat - s).max(axis=axes))
            else:
                s_hat = s
            actions = victim.act(s_hat)
            obs, reward, terminated, truncated, info = (
                venv.step(actions, episode_of >= 0, info_names) if masked else venv.step(actions)
            )
            ret += reward
            length += 1
            success |= _success_flags(info, success_key, n)
            done = terminated | truncated
            if not done.any():
                continue
            seeds: list[int | None] = [None] * n
            for i in np.flatnonzero(done):
                if episode_of[i] >= 0:
                    out.append(
                        {
                            "index": int(episode_of[i]),
                            "seed": int(eval_seed + episode_of[i]),
                            "return": float(ret[i]),
                            "length": int(length[i]),
                            "success": bool(success[i]) if success_key else None,
                            "max_linf": float(linf[i]),
                        }
                    )
                    progress.update(1)
                if next_episode < episodes:
                    episode_of[i] = next_episode
                    next_episode += 1
                else:
                    episode_of[i] = -1  # idle: keeps stepping, results ignored
                seeds[i] = int(eval_seed + episode_of[i]) if episode_of[i] >= 0 else None
                if attack is not None:  # idle rows keep a stream too; their results are ignored
                    attack.episode_rngs[i] = episode_rng(attack_seed, int(episode_of[i]) % (1 << 62))
                ret[i], length[i], success[i], linf[i] = 0.0, 0, False, 0.0
            new_obs, _ = venv.reset(seed=seeds, options={"reset_mask": done.copy()})
            obs = np.where(done.reshape((-1,) + (1,) * (obs.ndim - 1)), new_obs, obs)
            if attack is not None:
                attack.episode_start(done)
        progress.close()
    except BaseException:
        _discard_pooled(env_ref, n, subprocess, venv)
        raise
    out.sort(key=lambda e: e["index"])
    return EvalResult(out, ball, time.perf_counter() - start)
