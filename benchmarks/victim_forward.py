"""The victim's forward pass where the evaluator calls it, measured in one run.

The batched evaluator's serial part is mostly the victim's deterministic action on the whole
batch (``python benchmarks/evaluation.py`` prints the ceiling it sets).  A forward pass costs far
more between two env steps, which leave the caches cold, than in a tight loop, so this measures
it there: one in-process 50-episode evaluation of the zoo's quick ppo victim (unattacked), whose
``act`` alternates per step between
  fast:  ``Victim.act`` (the fast path of :func:`harness.sb3.victim._deterministic_mean_action`);
  sb3:   SB3's ``policy.predict(obs, deterministic=True)``;
so both see the same cold state, and checks that both give the same actions every step.  It
also prints both in a tight loop on one batch (warm), and the ratio in each setting.

    python benchmarks/victim_forward.py [--episodes 50] [--scenario metaworld/window-close]
"""

from __future__ import annotations

import argparse
import time
import timeit

import numpy as np


def main() -> None:
    import torch

    torch.set_num_threads(1)  # as every harness job (harness.core.seeding)
    import harness  # noqa: F401
    from harness.core import registry
    from harness.engine import evaluate as ev

    from _victims import zoo_victim  # benchmarks/, on the path when run as a script

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="metaworld/window-close")
    p.add_argument("--episodes", type=int, default=50)
    args = p.parse_args()
    scenario = registry.scenario_spec(args.scenario)
    victim = zoo_victim(args.scenario, "bench-forward-")
    if victim._mean_action is None:
        raise SystemExit("this victim does not take the fast path")
    fast = victim.act

    def sb3(obs):
        return victim.policy.predict(obs, deterministic=True)[0]

    variants = {"fast": fast, "sb3": sb3}
    names = list(variants)
    clock = {name: [0.0, 0] for name in names}
    calls = [0]
    differ = [0]

    def alternating(obs):
        name = names[calls[0] % len(names)]
        calls[0] += 1
        start = time.perf_counter()
        out = variants[name](obs)
        clock[name][0] += time.perf_counter() - start
        clock[name][1] += 1
        other = variants[names[calls[0] % len(names)]](obs)  # the other's answer, not timed
        differ[0] += not np.array_equal(out, other)
        return out

    victim.act = alternating  # the evaluator calls victim.act once per step on the whole batch
    result = ev.evaluate(
        victim, scenario.adversary_env, episodes=args.episodes, eval_seed=0, subprocess=False, show_progress=False
    )
    cold = {name: total / max(n, 1) for name, (total, n) in clock.items()}
    obs = victim.normalize(
        np.stack([scenario.adversary_env.make().reset(seed=i)[0] for i in range(min(args.episodes, ev.EVAL_WIDTH))])
    )
    warm = {}
    for name in names:
        timer = timeit.Timer(lambda f=variants[name]: f(obs))
        warm[name] = min(timer.repeat(5, 200)) / 200
    steps = sum(e["length"] for e in result.episodes)
    print(
        f"{args.scenario}, {args.episodes} episodes, batches of {min(args.episodes, ev.EVAL_WIDTH)}, one thread; "
        f"{calls[0]} forward passes between env steps ({steps} env steps)"
    )
    for label, times in (("between env steps", cold), ("tight loop (best of 5)", warm)):
        print(
            f"  {label:>22}: "
            + ", ".join(f"{name} {1e6 * t:.0f} µs" for name, t in times.items())
            + f"; sb3 / fast = {times['sb3'] / times['fast']:.2f}x"
        )
    print(f"  steps where the two gave different actions: {differ[0]}")
    if differ[0]:
        raise SystemExit("the fast path's actions differ from SB3's")


if __name__ == "__main__":
    main()
