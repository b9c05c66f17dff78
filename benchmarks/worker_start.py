"""Starting the harness's child processes, measured in one run.

A training job with several cores starts env worker processes, and the local executor starts
its pool of job workers.  Both fork from one server process that has imported the harness once
(``harness.core.workers.child_context``); before, each child was a fresh interpreter that
imported torch, SB3 and the simulator itself.  Prints the wall time until a training vec env
(``make_train_venv``'s layout: 8 envs, one share per core) has stepped once, and until a pool
worker has run a trivial job, each way:
  fresh:  every child a fresh interpreter (``spawn``: what every child paid before);
  server: forked from the harness's server (the first start includes the server's own imports).

    python benchmarks/worker_start.py [--scenario metaworld/window-open] [--repeats 3]
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import time


def vec_env_start(scenario, start_method: str | None) -> float:
    """Seconds until a training vec env is built, reset and stepped once."""
    import numpy as np

    from harness.sb3.batched import BatchedSubprocVecEnv

    fns = [scenario.victim_env.make for _ in range(8)]
    start = time.perf_counter()
    venv = BatchedSubprocVecEnv(
        fns,
        workers=os.cpu_count() or 1,
        start_method=start_method,
        preload=[scenario.victim_env.entry_point.partition(":")[0]],
    )
    venv.reset()
    venv.step(np.zeros((8, *venv.action_space.shape), venv.action_space.dtype))
    seconds = time.perf_counter() - start
    venv.close()
    return seconds


def pool_start(context) -> float:
    """Seconds until the local executor's pool of two workers has each imported the job runner
    and answered."""
    from harness.pipeline.backends.pool import WorkerPool

    start = time.perf_counter()
    pool = WorkerPool(2, context)
    for i in range(2):
        pool.submit(_job, i)
    pool.close()  # waits for both calls, then stops the workers
    return time.perf_counter() - start


def _job(_: int) -> int:
    """Import what a job imports first (torch, SB3, gymnasium, the job runner)."""
    import importlib

    from harness.pipeline.backends.local import POOL_PRELOAD

    for module in POOL_PRELOAD:
        importlib.import_module(module)
    return os.getpid()


def main() -> None:
    import harness  # noqa: F401
    from harness.core import workers
    from harness.core.registry import scenario_spec
    from harness.pipeline.backends.local import POOL_PRELOAD

    p = argparse.ArgumentParser()
    p.add_argument("--scenario", default="metaworld/window-open")
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    scenario = scenario_spec(args.scenario)
    fresh = [vec_env_start(scenario, "spawn") for _ in range(args.repeats)]
    server = [vec_env_start(scenario, None) for _ in range(args.repeats)]
    print(f"training vec env on {args.scenario}, 8 envs, {os.cpu_count()} shares, until its first step:")
    print("  fresh interpreters: " + ", ".join(f"{s:.2f} s" for s in fresh))
    print("  harness server:     " + ", ".join(f"{s:.2f} s" for s in server) + "  (the first starts the server)")
    later = sum(server[1:]) / max(1, len(server) - 1)
    print(f"  each later start: {sum(fresh) / len(fresh) / later:.1f}x faster from the server")
    spawned = pool_start(multiprocessing.get_context("spawn"))
    forked = pool_start(workers.child_context(*POOL_PRELOAD))
    print(
        f"local executor's pool of 2 workers, until both ran a job: fresh {spawned:.2f} s, "
        f"server {forked:.2f} s (the server had started above)"
    )


if __name__ == "__main__":
    main()
