"""Benchmark: wall time of each defense's training vs ``ppo`` at equal victim steps (``tdrt``,
``sa-ppo``, the adversarial-training baselines ``atla-ppo`` and ``pa-atla-ppo``, whose
adversary trains as many steps again beside the victim, and the worst-case-critic baselines
``wocar-ppo`` and ``rad-ppo``).

Prints the ratios measured in this one run, on this machine (issue goal: ≤ 1.5× with the
PGD regulariser, ≤ 1.3× with the bound-based ones; the paper reports, 3M steps on an H100: PPO 2.2 h, ATLA 7.8 h, PA-ATLA 8.0 h, RAD 4.9 h, WocaR 6.0 h,
SA 3.8 h, TDRT 4.5 h).

    python benchmarks/training_time.py --scenario metaworld/window-close --steps 40000
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import harness  # noqa: F401
from harness.configs import Budget
from harness.core.protocol import Protocol
from harness.core.registry import make_defense, scenario_spec
from harness.defenses.base import TrainContext

VARIANTS = [
    ("ppo", {}),
    ("tdrt", {"solver": "pgd"}),
    ("tdrt", {"solver": "ibp"}),
    ("tdrt", {"solver": "crown-ibp"}),
    ("sa-ppo", {"solver": "pgd"}),
    ("atla-ppo", {}),
    ("pa-atla-ppo", {}),
    ("wocar-ppo", {}),
    ("rad-ppo", {}),
]


def measure(
    scenario_id: str = "metaworld/window-close",
    steps: int = 40_000,
    solvers: tuple[str, ...] = ("pgd", "ibp", "crown-ibp"),
    defenses: tuple[str, ...] | None = None,
) -> dict:
    """Training wall time of each defense variant and its ratio to ``ppo`` at equal steps, in this one run."""
    scenario = scenario_spec(scenario_id)
    budget = Budget("benchmark", scenario.family, steps)
    times = {}
    for defense_id, config in VARIANTS:
        if "solver" in config and config["solver"] not in solvers:
            continue
        if defenses is not None and defense_id not in defenses and defense_id != "ppo":  # ppo: the baseline
            continue
        defense = make_defense(defense_id, **config)
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            defense.train(TrainContext(scenario, Protocol(), budget, 0, Path(tmp), show_progress=False))
            times[(defense_id, config.get("solver"))] = time.perf_counter() - start
    base = times[("ppo", None)]
    return {
        "scenario": scenario_id,
        "steps": steps,
        "seconds": {f"{d}:{s or '-'}": w for (d, s), w in times.items()},
        "ratio_to_ppo": {f"{d}:{s or '-'}": w / base for (d, s), w in times.items() if d != "ppo"},
    }


def report(m: dict) -> str:
    lines = [f"{name:<16} {s:7.1f} s" for name, s in m["seconds"].items()]
    lines.append(f"scenario {m['scenario']}, {m['steps']} steps, one run on this machine:")
    lines += [f"  {name} / ppo = {r:.2f}x" for name, r in m["ratio_to_ppo"].items()]
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--scenario", default="metaworld/window-close")
    p.add_argument("--steps", type=int, default=40_000)
    p.add_argument("--solvers", default="pgd,ibp,crown-ibp", help="tdrt solvers to time (sa-ppo: pgd)")
    p.add_argument("--defenses", default=None, help="comma-separated defenses to time beside ppo (default: all)")
    args = p.parse_args()
    print(
        report(
            measure(
                args.scenario,
                args.steps,
                tuple(args.solvers.split(",")),
                tuple(args.defenses.split(",")) if args.defenses else None,
            )
        )
    )


if __name__ == "__main__":
    main()
