"""Executors measured in one run: serial vs local vs Ray on a grid of independent jobs, the
cost of a cached re-run, and peak memory.  Prints ratios (run on a quiet machine).

    python benchmarks/executors.py [--defenses ppo,tdrt,sa-ppo] [--workers 2] [--scenarios smoke/point-reach]
                                   [--attacks random] [--budget smoke]

The default grid is seconds of work per job, where a pool's start-up shows; ``--scenarios
metaworld/window-close --episodes 10`` gives jobs of 5-15 s, closer to real ones; ``--scenarios
minigrid/empty-8x8-coords --budget quick --attacks random,targeted-pgd,mad --defenses ppo,tdrt``
is a real grid (victims and target trained, 50-episode cells), minutes per executor.

It also prints how many cores each executor kept busy on average (the machine's busy CPU-seconds
over the run, ``/proc/stat``, divided by its wall time) and, from the serial run's figure, the most
any executor could gain over it on these cores doing the same CPU work: ``cores / busy cores of
the serial run``.  A serial job is not single-threaded here — its evaluator and its trainings
step one share of their envs in a worker process per core — so the better each job uses the
cores alone, the less running two side by side can add.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time

from run_cost import busy_seconds


def bench(*args: str) -> tuple[float, float, float]:
    """Wall seconds, peak RSS (MiB) of one `bench` process tree, and the machine's busy CPU-seconds
    over it (every process it starts counts, whoever reaps it: run on a quiet machine)."""
    busy, start = busy_seconds(), time.perf_counter()
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    subprocess.run(
        [sys.executable, "-m", "harness.cli", *args],
        check=True,
        capture_output=True,
        env={**os.environ, "BENCH_PROGRESS": "0"},
    )
    peak = max(before, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
    return time.perf_counter() - start, peak / 1024, busy_seconds() - busy


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--defenses", default="ppo,tdrt,sa-ppo")
    p.add_argument("--workers", default="2")
    p.add_argument("--executors", default="serial,local,ray")
    p.add_argument("--scenarios", default="smoke/point-reach")
    p.add_argument("--episodes", default=None, help="episodes per cell (default: the protocol's 50)")
    p.add_argument("--attacks", default="random")
    p.add_argument("--budget", default="smoke")
    args = p.parse_args()
    grid = [
        "run",
        "--defense",
        args.defenses,
        "--reference",
        "none",
        "--attacks",
        args.attacks,
        "--scenarios",
        args.scenarios,
        "--budget",
        args.budget,
        "--no-progress",
        "--zoo",
        "none",
    ]
    if args.episodes:
        grid += ["--episodes", args.episodes]
    with tempfile.TemporaryDirectory() as tmp:
        times, cores = {}, os.cpu_count() or 1
        for executor in args.executors.split(","):
            extra = [] if executor == "serial" else ["--workers", args.workers]
            wall, peak, cpu = bench(
                *grid,
                "--executor",
                executor,
                *extra,
                "--cache",
                f"{tmp}/{executor}/c",
                "--results",
                f"{tmp}/{executor}/r",
            )
            times[executor] = wall
            print(
                f"{executor:>6}: {wall:6.1f} s for the grid, {cpu:6.1f} CPU-s ({cpu / wall:.2f} of {cores} cores "
                f"busy on average), peak RSS of one process it reaped {peak:.0f} MiB (pool workers fork from a "
                "server it does not reap: benchmarks/run_cost.py counts them)"
            )
            if executor == "serial":
                print(
                    f"        the most any executor can gain over serial with the same CPU work on {cores} cores: "
                    f"{cores * wall / cpu:.2f}x"
                )
        for executor, wall in times.items():
            if executor != "serial":
                print(f"{executor} speed-up over serial with {args.workers} workers: {times['serial'] / wall:.2f}x")
        wall, _, _ = bench(*grid, "--cache", f"{tmp}/serial/c", "--results", f"{tmp}/serial/r")
        print(f"cached re-run of the finished grid (serial): {wall:.1f} s")


if __name__ == "__main__":
    main()
