"""Benchmark: adversary training wall time per 100k generator steps, BIA-ILfD vs SA-RL, at
equal generator steps and hyperparameters (paper: 6.2 h vs 4.3 h = 1.44×; goal ≤ 1.3×).
Prints the ratio measured in this one run.

    python benchmarks/adversary_training.py --scenario metaworld/window-close --steps 20000
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from _victims import fresh_victim  # noqa: E402

import harness  # noqa: E402,F401
from harness.attacks.base import FitContext  # noqa: E402
from harness.configs import Budget  # noqa: E402
from harness.core.protocol import Protocol  # noqa: E402
from harness.core.registry import AccessModel, make_attack, scenario_spec  # noqa: E402
from harness.core.seeding import seed_everything  # noqa: E402
from harness.core.threat import make_view  # noqa: E402
from harness.engine.demos import collect_demos  # noqa: E402
from harness.engine.mhat import MHatVecEnv  # noqa: E402


def measure(scenario_id: str = "metaworld/window-close", steps: int = 20_000) -> dict:
    """Seconds per 100k generator steps of SA-RL and BIA-ILfD, and their ratio, in this one run."""
    seed_everything(0)
    scenario = scenario_spec(scenario_id)
    victim, target = fresh_victim(scenario, 0), fresh_victim(scenario, 1)
    budget = Budget("benchmark", scenario.family, 0, 0, steps)
    with tempfile.TemporaryDirectory() as tmp:
        demos = Path(tmp) / "demos"
        demos.mkdir()
        collect_demos(target, scenario.adversary_env, 20, 0, demos)
        per_100k = {}
        for attack_id in ("sa-rl", "bia-ilfd"):
            attack = make_attack(attack_id)
            out = Path(tmp) / attack_id
            out.mkdir()
            ctx = FitContext(
                scenario,
                Protocol(),
                budget,
                make_view(AccessModel.BLACK_BOX, victim, 0.3),
                0.3,
                0,
                out,
                show_progress=False,
                normalize=victim.normalize,
                upstream={"demos": demos},
                wrap_mhat=lambda v: MHatVecEnv(v, victim.act, victim.normalize, 0.3),
            )
            start = time.perf_counter()
            meta = attack.fit(ctx)
            wall = time.perf_counter() - start
            per_100k[attack_id] = wall / meta["timesteps"] * 100_000
    return {
        "scenario": scenario_id,
        "steps": steps,
        "s_per_100k": per_100k,
        "ratio": per_100k["bia-ilfd"] / per_100k["sa-rl"],
    }


def report(m: dict) -> str:
    lines = [f"{a:<9} {s:.0f} s per 100k generator steps" for a, s in m["s_per_100k"].items()]
    lines.append(
        f"{m['scenario']}, {m['steps']} steps, one run on this machine: bia-ilfd / sa-rl = "
        f"{m['ratio']:.2f}x (paper 1.44x on its hardware)"
    )
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--scenario", default="metaworld/window-close")
    p.add_argument("--steps", type=int, default=20_000)
    args = p.parse_args()
    print(report(measure(args.scenario, args.steps)))


if __name__ == "__main__":
    main()
