"""CPU time and peak memory of a whole `bench run`, every process it starts included, measured
in one run.

    python benchmarks/run_cost.py smoke      # every attack against ppo and tdrt, smoke budget (goal: < 60 CPU-s)
    python benchmarks/run_cost.py quick      # the default job at the quick budget from the zoo (goal: < 4 GiB)

CPU time is the machine's busy time over the run (``/proc/stat``), so env workers, sandbox
children and forkservers count, whoever reaps them (less the sampler's own CPU): run it on a
quiet machine.  Peak memory is
the largest sum over the run's process tree, sampled every 0.1 s, of each process's proportional
set size (PSS: a page shared by n processes counts 1/n — forked workers share the parent's pages,
so summed resident sets would count them n times); the summed RSS is printed beside it.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

GRIDS = {
    "smoke": [
        "--defense",
        "ppo,tdrt",
        "--reference",
        "none",
        "--attacks",
        "all",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--zoo",
        "none",
    ],
    "quick": ["--defense", "tdrt", "--attacks", "all"],
}


def busy_seconds() -> float:
    """CPU seconds the whole machine has spent busy since boot (all cores)."""
    with open("/proc/stat") as f:
        fields = [int(x) for x in f.readline().split()[1:]]
    idle = fields[3] + fields[4]  # idle + iowait
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def _memory(pid: int) -> tuple[int, int]:
    """(PSS, RSS) of one process in bytes."""
    pss = rss = 0
    with open(f"/proc/{pid}/smaps_rollup") as f:
        for line in f:
            if line.startswith("Pss:"):
                pss = int(line.split()[1]) * 1024
            elif line.startswith("Rss:"):
                rss = int(line.split()[1]) * 1024
    return pss, rss


def tree_memory_bytes(root: int) -> tuple[int, int]:
    """Summed (PSS, RSS) of ``root`` and all its descendants."""
    parents: dict[int, int] = {}
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat") as f:
                parents[int(name)] = int(f.read().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
    tree, frontier = {root}, [root]
    while frontier:
        pid = frontier.pop()
        children = [p for p, parent in parents.items() if parent == pid and p not in tree]
        tree.update(children)
        frontier += children
    total_pss = total_rss = 0
    for pid in tree:
        try:
            pss, rss = _memory(pid)
        except (OSError, ValueError):
            continue
        total_pss, total_rss = total_pss + pss, total_rss + rss
    return total_pss, total_rss


def measure(grid: str = "smoke") -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        args = [
            sys.executable,
            "-m",
            "harness.cli",
            "run",
            *GRIDS[grid],
            "--no-progress",
            "--cache",
            f"{tmp}/cache",
            "--results",
            f"{tmp}/results",
        ]
        busy, start, own = busy_seconds(), time.perf_counter(), time.process_time()
        proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        peak = peak_rss = 0
        while proc.poll() is None:
            pss, rss = tree_memory_bytes(proc.pid)
            peak, peak_rss = max(peak, pss), max(peak_rss, rss)
            time.sleep(0.1)
        # the machine's busy time, less this sampler's own
        wall, cpu = time.perf_counter() - start, busy_seconds() - busy - (time.process_time() - own)
        if proc.returncode != 0:
            raise SystemExit(f"bench run failed ({proc.returncode}):\n{proc.stderr.read()[-2000:]}")
    return {
        "grid": grid,
        "wall_s": wall,
        "cpu_s": cpu,
        "peak_pss_mib": peak / 2**20,
        "peak_summed_rss_mib": peak_rss / 2**20,
        "cores": os.cpu_count(),
    }


def report(m: dict) -> str:
    return (
        f"{m['grid']} grid: {m['wall_s']:.1f} s wall, {m['cpu_s']:.1f} CPU-s on {m['cores']} cores "
        f"(machine busy time), peak memory of the run's processes {m['peak_pss_mib']:.0f} MiB PSS "
        f"({m['peak_summed_rss_mib']:.0f} MiB summed RSS)"
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("grid", choices=sorted(GRIDS), nargs="?", default="smoke")
    print(report(measure(p.parse_args().grid)))


if __name__ == "__main__":
    main()
