"""Benchmark: what one learned-adversary fit costs at a budget, from a short fit measured here.

A fit's wall time is its training (linear in its steps) plus its learning curve (a fixed number
of evaluation points per budget, each ``curve_episodes`` episodes), so a short timing fit run
through ``bench run --attack-set adversary_steps=N`` overstates the per-step rate by the whole
curve's cost.  This script times the two apart, in one run, on the scenario's own recipe:

  training:  the attack's ``fit`` for ``--steps`` steps with no curve (seconds per step);
  curve:     one curve point of the budget (``curve_episodes`` episodes of the fitted adversary,
             as :class:`harness.engine.curves.CurveRecorder` evaluates it);

and prints each, and the budget's fit projected from them: adversary steps × the per-step rate
+ (curve points + 1) × one point.  The victim is the ``ppo`` recipe's trained for one rollout
(the family's architecture; its weights do not change the time of a step, but an untrained
MiniGrid victim runs every curve episode to the time limit, so the curve's share is an upper
bound).

Both run on ``--cores`` cores (default 1), the share of the machine a job gets when the local
executor runs a job per core: torch's threads and the env worker processes a job may start (a fit
timed with every core stepping its envs would price a grid job that has one).

With ``--out``, the figures are stored as ``<out>/<scenario>.json`` (with the machine, the harness
commit and the load average they were measured at); ``--dry-run`` and ``COST.md`` price a family
that nothing stored measured from the projections under ``published/diagnostics/fit_cost/``
(:data:`harness.pipeline.estimate.FIT_COST_DIR`):

    python benchmarks/fit_cost.py --scenario minigrid/empty-16x16-rgb --out published/diagnostics/fit_cost
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime
import os
import sys
import tempfile
import time
from pathlib import Path

import torch

import harness  # noqa: F401
from harness.attacks.base import FitContext
from harness.configs import load_budget
from harness.core import registry
from harness.core.cores import set_cores
from harness.core.io import atomic_write_json
from harness.core.protocol import Protocol
from harness.core.provenance import provenance
from harness.core.registry import scenario_spec
from harness.core.seeding import seed_everything
from harness.core.threat import make_view
from harness.defenses.base import TrainContext
from harness.engine.curves import CURVE_SEED_OFFSET, CurveRecorder
from harness.engine.mhat import MHatVecEnv


def _victim(scenario, protocol: Protocol, budget, folder: Path):
    """The ``ppo`` recipe's victim after one rollout (the family's architecture and normaliser)."""
    defense = registry.make_defense("ppo")
    hp = defense.hyperparameters(scenario)
    ctx = TrainContext(scenario, protocol, budget, 0, folder, False, steps=hp["n_envs"] * hp["n_steps"])
    defense.train(ctx)
    return defense.load_victim(folder, protocol)


@contextlib.contextmanager
def _job_share(cores: int):
    """Run on ``cores`` cores as the executor sets a job's share (harness.pipeline.backends.base.run_one),
    then give the process its own back."""
    threads = torch.get_num_threads()
    set_cores(cores)
    try:
        yield
    finally:
        torch.set_num_threads(threads)
        set_cores(None)


def measure(scenario_id: str, attacks: list[str], steps: int, budget_name: str = "quick", cores: int = 1) -> dict:
    """Per attack: seconds per training step, seconds per curve point, and the projected fit, on
    ``cores`` cores (torch threads and env worker processes), the share of the machine a grid job
    gets: one at the local executor's default of a job per core."""
    scenario = scenario_spec(scenario_id)
    protocol = Protocol()
    epsilon = protocol.epsilon_for(scenario.image_obs)
    out: dict = {
        "scenario": scenario_id,
        "steps": steps,
        "budget": budget_name,
        "attacks": {},
        "load_average": os.getloadavg()[0],
        "cores_per_job": cores,
    }
    with _job_share(cores), tempfile.TemporaryDirectory(prefix="bench-fit-cost-") as tmp:
        seed_everything(0)
        torch.set_num_threads(cores)  # after seed_everything, which sets one thread
        victim_dir = Path(tmp) / "victim"
        victim_dir.mkdir()
        victim = _victim(scenario, protocol, load_budget(budget_name, scenario.family), victim_dir)
        for attack_id in attacks:
            attack = registry.make_attack(attack_id)
            attack.protocol = protocol
            budget = attack.adversary_budget(load_budget(budget_name, scenario.family))
            if attack.needs:
                raise SystemExit(f"{attack_id} needs {', '.join(attack.needs)}: time it with bench run instead")
            folder = Path(tmp) / attack_id
            folder.mkdir()
            short = dataclasses.replace(budget, adversary_steps=steps, curve_points=0)
            ctx = FitContext(
                scenario,
                protocol,
                short,
                make_view(attack.access, victim, epsilon),
                epsilon,
                0,
                folder,
                show_progress=False,
                normalize=victim.normalize,
                wrap_mhat=lambda v: MHatVecEnv.for_scenario(v, scenario, victim.act, victim.normalize, epsilon),
            )
            start = time.perf_counter()
            meta = attack.fit(ctx)
            per_step = (time.perf_counter() - start) / meta["timesteps"]
            attack.load(folder, {})
            attack.reset(budget.curve_episodes, None, epsilon)
            curve = CurveRecorder(
                victim,
                scenario.adversary_env,
                attack.access,
                epsilon,
                budget.curve_episodes,
                1,
                protocol.eval_seed + CURVE_SEED_OFFSET,
                scenario.success,
                scenario.image_obs,
                scenario.vec_env == "subproc",
            )
            start = time.perf_counter()
            curve.record(steps, attack.perturb, attack.batch_all_episodes)
            point = time.perf_counter() - start
            train_s = per_step * budget.adversary_steps
            curve_s = point * (budget.curve_points + 1)
            out["attacks"][attack_id] = {
                "s_per_step": per_step,
                "s_per_curve_point": point,
                "adversary_steps": budget.adversary_steps,
                "curve_points": budget.curve_points,
                "curve_episodes": budget.curve_episodes,
                "projected_s": train_s + curve_s,
                "curve_share": curve_s / (train_s + curve_s),
                "short_fit_s_per_step": per_step + curve_s / steps,
            }
    return out


def report(m: dict) -> str:
    lines = [
        f"{m['scenario']}, {m['steps']}-step fits and one curve point each on {m['cores_per_job']} core(s), "
        "one run on this machine:"
    ]
    for attack_id, a in m["attacks"].items():
        lines.append(
            f"  {attack_id:<9} {a['s_per_step'] * 1e3:.1f} ms per step, {a['s_per_curve_point']:.0f} s per curve point "
            f"({a['curve_episodes']} episodes) -> {m['budget']} fit ({a['adversary_steps']} steps, "
            f"{a['curve_points'] + 1} points): {a['projected_s'] / 3600:.2f} h, the curve {a['curve_share']:.0%} of it; "
            f"a {m['steps']}-step fit with that curve would price it at "
            f"{a['short_fit_s_per_step'] * a['adversary_steps'] / 3600:.2f} h"
        )
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="minigrid/empty-8x8-rgb")
    p.add_argument(
        "--attacks", default="sa-rl,pa-ad", help="comma-separated learned attacks that need no demonstrations"
    )
    p.add_argument("--steps", type=int, default=2048, help="training steps of each timed fit")
    p.add_argument("--budget", default="quick")
    p.add_argument(
        "--cores", type=int, default=1, help="cores per job, as the grid runs it (default 1: a job per core)"
    )
    p.add_argument("--out", type=Path, help="store the figures in OUT/<scenario>.json for --dry-run and COST.md")
    args = p.parse_args()
    result = measure(args.scenario, args.attacks.split(","), args.steps, args.budget, args.cores)
    print(report(result))
    if args.out is not None:
        result.update(
            measured_at=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            command="python benchmarks/fit_cost.py " + " ".join(sys.argv[1:]),
            **provenance(),
        )
        path = args.out / (args.scenario.replace("/", "-") + ".json")
        args.out.mkdir(parents=True, exist_ok=True)
        atomic_write_json(path, result)
        print(f"stored in {path}")


if __name__ == "__main__":
    main()
