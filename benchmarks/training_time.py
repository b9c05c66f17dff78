"""Benchmark: wall time of ``tdrt`` (and ``sa-ppo``) training vs ``ppo`` at equal steps.

Prints the ratios measured in this one run, on this machine (issue goal: ≤ 1.5× with the
PGD regulariser, ≤ 1.3× with the bound-based ones; the paper reports 4.5 h vs 2.2 h = 2.05× on an H100).

    python benchmarks/training_time.py --scenario metaworld/window-close --steps 40000
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import harness  # noqa: F401
from harness.configs import Budget
from harness.defenses.base import TrainContext
from harness.core.protocol import Protocol
from harness.core.registry import make_defense, scenario_spec

VARIANTS = [("ppo", {}), ("tdrt", {"solver": "pgd"}), ("tdrt", {"solver": "ibp"}), ("tdrt", {"solver": "crown-ibp"}),
            ("sa-ppo", {"solver": "pgd"})]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--scenario", default="metaworld/window-close")
    p.add_argument("--steps", type=int, default=40_000)
    p.add_argument("--solvers", default="pgd,ibp,crown-ibp", help="tdrt solvers to time (sa-ppo: pgd)")
    args = p.parse_args()
    solvers = args.solvers.split(",")
    scenario = scenario_spec(args.scenario)
    budget = Budget("benchmark", scenario.family, args.steps)
    times = {}
    for defense_id, config in VARIANTS:
        if defense_id != "ppo" and config["solver"] not in solvers:
            continue
        defense = make_defense(defense_id, **config)
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            meta = defense.train(TrainContext(scenario, Protocol(), budget, 0, Path(tmp), show_progress=False))
            times[(defense_id, config.get("solver"))] = wall = time.perf_counter() - start
        print(f"{defense_id:<7} {config.get('solver', '-'):<4} {meta['timesteps']} steps  {wall:7.1f} s", flush=True)
    base = times[("ppo", None)]
    print(f"scenario {args.scenario}, {args.steps} steps, one run on this machine:")
    for (defense_id, solver), wall in times.items():
        if defense_id != "ppo":
            print(f"  {defense_id} ({solver}) / ppo = {wall / base:.2f}x")


if __name__ == "__main__":
    main()
