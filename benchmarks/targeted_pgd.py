"""Benchmark: 50-episode targeted-PGD evaluation, batched over all episodes vs one episode
at a time, and the absolute time per episode (paper: 37 s per episode on an H100; goal here:
under 1 s per episode on a 2-core CPU).  Prints the ratio measured in this one run.

    python benchmarks/targeted_pgd.py --scenario metaworld/window-close --episodes 50 --sequential 5
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from _victims import fresh_victim  # noqa: E402

import harness  # noqa: E402,F401
from harness.core.registry import make_attack, scenario_spec  # noqa: E402
from harness.core.seeding import seed_everything  # noqa: E402
from harness.engine.evaluate import evaluate  # noqa: E402


def measure(scenario_id: str = "metaworld/window-close", episodes: int = 50, sequential: int = 5) -> dict:
    """Seconds per episode batched and one at a time, and their ratio, measured in this one run."""
    scenario = scenario_spec(scenario_id)
    seed_everything(0)  # as the pipeline does: one torch thread
    victim, target = fresh_victim(scenario, 0), fresh_victim(scenario, 1)

    def attack():
        a = make_attack("targeted-pgd")
        a.target = target  # what load() reads from the target artifact
        return a

    start = time.perf_counter()
    evaluate(
        victim,
        scenario.adversary_env,
        episodes=episodes,
        eval_seed=0,
        attack=attack(),
        epsilon=0.3,
        success_key=scenario.success,
        show_progress=False,
    )
    batched = (time.perf_counter() - start) / episodes
    start = time.perf_counter()
    for i in range(sequential):
        a = attack()
        a.batch_all_episodes = False
        evaluate(
            victim,
            scenario.adversary_env,
            episodes=1,
            eval_seed=i,
            attack=a,
            epsilon=0.3,
            workers=1,
            success_key=scenario.success,
            show_progress=False,
        )
    one_at_a_time = (time.perf_counter() - start) / sequential
    return {
        "scenario": scenario_id,
        "episodes": episodes,
        "sequential": sequential,
        "batched_s_per_episode": batched,
        "sequential_s_per_episode": one_at_a_time,
        "speedup": one_at_a_time / batched,
    }


def report(m: dict) -> str:
    return (
        f"{m['scenario']}: targeted PGD (30 iterations), [256, 256] victim, this machine\n"
        f"  batched over {m['episodes']} episodes: {m['batched_s_per_episode']:.2f} s per episode\n"
        f"  one episode at a time ({m['sequential']} timed): {m['sequential_s_per_episode']:.2f} s per episode\n"
        f"  speed-up of batching: {m['speedup']:.1f}x; paper: 37 s per episode on an H100"
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--scenario", default="metaworld/window-close")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--sequential", type=int, default=5, help="episodes timed one at a time")
    args = p.parse_args()
    print(report(measure(args.scenario, args.episodes, args.sequential)))


if __name__ == "__main__":
    main()
