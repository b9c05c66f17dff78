"""Does BIA learn when its demonstrations are reachable?  The causal test of bia.toml's explanation.

bia_separability.py shows that, inside the ε = 0.3 ball, SA-RL and PA-AD steer the quick `ppo`
victim to close the window along another hand path than the target policy's, so a discriminator
rates them no closer to the demonstrations than doing nothing.  If that is why BIA reads as
random, then BIA must learn — with the same recipe, budget, victim and protocol — once its
demonstrations show a behaviour the victim *can* be steered into.  This script runs exactly that:

1. the victim and the ``--source`` adversary (default SA-RL) from the zoo or ``--cache``;
2. 20 "demonstrations" on the demonstration seeds: the victim itself, steered by that adversary
   (observations and the victim's own actions, in the demonstrations' format);
3. BIA's quick-budget fit on those demonstrations instead of the target policy's (its own cache
   key: the planned job with the demonstrations swapped), with its learning curve;
4. the protocol's 50-episode evaluation of that adversary, written as a normal record.

    python benchmarks/bia_reachable_demos.py [--attack bia-ilfd] [--source sa-rl] [--defense ppo]
        [--cache DIR] [--results DIR] [--budget quick] [--attack-set KEY=VALUE ...]

Measured (window-close, quick ppo victim, ε = 0.3; bia.toml has the curve): at 300k steps 499.6 ±
68.9, ASR 0; with ``--attack-set adversary_steps=1000000`` 2670.6 ± 677.0, ASR 0.76 — where the
target's demonstrations give 431.6 ± 11.5 at 1M.

This is a diagnostic, not a benchmark cell: the demonstrations come from an attack with more
access than BIA has, so the record's attack reward says what the BIA machinery can do with
reachable demonstrations, not what BIA achieves from the target's.
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np


class SteeredVictim:
    """The victim under a fitted adversary, as :func:`collect_demos` drives a target policy:
    ``act(normalize(raw))``."""

    def __init__(self, victim, attack, epsilon: float):
        self.victim, self.attack, self.epsilon, self._raw = victim, attack, epsilon, None

    def normalize(self, raw: np.ndarray) -> np.ndarray:
        self._raw = np.asarray(raw, np.float32)
        return self.victim.normalize(self._raw)

    def act(self, s: np.ndarray) -> np.ndarray:
        from harness.core.threat import project

        return self.victim.act(project(s, self.attack.perturb(s, self.victim, self._raw), self.epsilon))


def swap_demos(jobs, attack: str, defense: str, demos_key: str, note: str):
    """The planned fit and evaluate jobs of ``attack`` against ``defense`` with their
    demonstrations replaced by the artifact ``demos_key`` (so with keys of their own)."""
    from harness.pipeline.jobs import Job

    fit = next(j for j in jobs if j.kind == "fit_adversary" and j.spec["attack"] == attack)
    cell = next(
        j for j in jobs if j.kind == "evaluate" and j.spec.get("attack") == attack and j.spec["defense"] == defense
    )
    old = fit.spec["upstream"]["demos"]

    def swapped(job, **extra):
        spec = {**job.spec, "upstream": {**job.spec["upstream"], "demos": demos_key}, **extra}
        deps = tuple(demos_key if d == old else d for d in job.deps)
        return Job(job.kind, spec, deps, f"{job.label}, {note}")

    new_fit = swapped(fit)
    new_cell = swapped(cell, adversary_key=new_fit.key)
    new_cell = dataclasses.replace(new_cell, deps=tuple(new_fit.key if d == fit.key else d for d in new_cell.deps))
    return new_fit, new_cell


def main() -> None:
    import torch as th

    th.set_num_threads(1)
    import harness  # noqa: F401
    from harness.cli.config import parse_setting
    from harness.core import registry
    from harness.core.io import content_key
    from harness.core.protocol import Protocol
    from harness.engine.demos import collect_demos
    from harness.pipeline.run import run_jobs
    from harness.pipeline.plan import RunRequest, plan
    from harness.pipeline.runners import JobContext
    from harness.pipeline.store import ArtifactStore

    p = argparse.ArgumentParser()
    p.add_argument("--scenario", default="metaworld/window-close")
    p.add_argument("--attack", default="bia-ilfd", choices=["bia-ilfd", "bia-ilfo"])
    p.add_argument("--source", default="sa-rl", help="the adversary whose steered victim gives the demonstrations")
    p.add_argument("--defense", default="ppo")
    p.add_argument("--budget", default="quick")
    p.add_argument("--cache", default=".bench-cache")
    p.add_argument("--results", default="results-diagnostics")
    p.add_argument(
        "--attack-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a setting of the BIA attack, as in `bench run` (e.g. adversary_steps=600000)",
    )
    args = p.parse_args()
    settings = dict(parse_setting(s) for s in args.attack_set)

    protocol = Protocol()
    request = RunRequest(
        ((args.defense, {}),),
        ((args.source, {}), (args.attack, settings)),
        (args.scenario,),
        args.budget,
        (0,),
        protocol,
    )
    jobs = plan(request)
    ctx = JobContext(
        args.cache,
        args.results,
        command="python benchmarks/bia_reachable_demos.py "
        f"--attack {args.attack} --source {args.source} --defense {args.defense} --budget {args.budget}"
        + "".join(f" --attack-set {s}" for s in args.attack_set),
    )
    store = ArtifactStore(args.cache)
    needed = [
        j for j in jobs if j.kind == "train_victim" or (j.kind == "fit_adversary" and j.spec["attack"] == args.source)
    ]
    if run_jobs(needed, ctx, "serial").failed:
        raise SystemExit("could not build the victim and the source adversary")

    victim_job = next(j for j in jobs if j.kind == "train_victim")
    source_job = next(j for j in needed if j.kind == "fit_adversary")
    demos_job = next(j for j in jobs if j.kind == "collect_demos")
    scenario = registry.scenario_spec(args.scenario)
    spec = {
        "job": "steered_demos",
        "victim": victim_job.key,
        "adversary": source_job.key,
        "episodes": demos_job.spec["episodes"],
        "seed": demos_job.spec["seed"],
        "epsilon": protocol.epsilon,
    }
    demos_key = content_key(spec)

    def build(out):
        victim = registry.make_defense(args.defense).load_victim(store.path(victim_job.key), protocol)
        attack = registry.make_attack(args.source)
        attack.load(store.path(source_job.key), {})
        attack.reset(1, np.random.default_rng(0), protocol.epsilon)
        return collect_demos(
            SteeredVictim(victim, attack, protocol.epsilon), scenario.adversary_env, spec["episodes"], spec["seed"], out
        )

    if not store.has(demos_key):
        store.build(demos_key, build, meta=spec)
    made = store.manifest(demos_key)["result"]
    print(
        f"demonstrations of the {args.source}-steered {args.defense} victim: {made['episodes']} episodes, "
        f"return {made['return_mean']:.1f} ± {made['return_std']:.1f} (key {demos_key[:12]})"
    )
    fit, cell = swap_demos(jobs, args.attack, args.defense, demos_key, f"on {args.source}-steered demonstrations")
    result = run_jobs([fit, cell], ctx, "serial")
    if result.failed:
        raise SystemExit(1)
    curve = store.manifest(fit.key)["result"]
    print(
        f"fit: {curve.get('timesteps')} steps; discriminator accuracy per round (first, last 3): "
        f"{curve['disc_accuracy'][:1]} … {curve['disc_accuracy'][-3:]}"
    )


if __name__ == "__main__":
    main()
