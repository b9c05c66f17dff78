"""Training throughput of the victim recipe, measured in one run.

SB3 PPO with the Meta-World recipe of ``ppo.toml`` (8 envs, 500-step rollouts, 10 epochs) trains
for the same steps and seed on three VecEnvs:
  subproc:  SB3's SubprocVecEnv, one process per env (what training used before), measured before
            and after batched: the baseline is their mean, as this machine's speed drifts;
  batched:  harness.sb3.batched.BatchedSubprocVecEnv, one share of the envs per core, the first in
            the training process, the others in worker processes (what ``make_train_venv`` uses
            when a job has several cores);
  procs:    the same with every share in a worker process;
  dummy:    SB3's DummyVecEnv, every env in the training process (what it uses with fewer cores);
  dummy x2: two such trainings side by side in two processes (what the local executor does with
            two jobs ready on two cores), their summed steps/s;
and prints steps/s, the ratios to ``subproc``, and whether the trained policies are identical
(they must be: same envs, same seeds, same updates — equal learning curves).  It also prints the
most one job can reach on these cores (Amdahl's law): PPO's update runs on one thread so that a
victim is the same on any number of cores, so its share of the one-process run (``dummy``) stays
serial however the envs are spread — everything else is counted as perfectly parallel, so the
true ceiling is lower (the rollout's forward pass is serial too).

    python benchmarks/training_throughput.py [--steps 40000] [--scenario metaworld/window-close]
"""

from __future__ import annotations

import argparse
import os
import time


def _train(scenario_id: str, variant: str, steps: int, out=None) -> tuple[float, str, float]:
    """steps/s, the trained policy's digest and the fraction of the time spent in PPO's update
    of one training on the ``variant`` VecEnv."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    import harness  # noqa: F401
    from harness.core.registry import scenario_spec
    from harness.sb3.batched import BatchedSubprocVecEnv
    from harness.sb3.build import ppo_hyperparameters, ppo_kwargs
    from harness.sb3.victim import parameter_digest

    torch.set_num_threads(1)  # as every harness job
    scenario = scenario_spec(scenario_id)
    hp = ppo_hyperparameters(scenario.family)
    cls, kwargs = {
        "subproc": (SubprocVecEnv, {}),
        "batched": (BatchedSubprocVecEnv, {"workers": os.cpu_count() or 1}),
        "procs": (BatchedSubprocVecEnv, {"workers": os.cpu_count() or 1, "in_process": False}),
        "dummy": (DummyVecEnv, {}),
    }[variant]
    venv = make_vec_env(scenario.victim_env.make, n_envs=hp["n_envs"], seed=0, vec_env_cls=cls, vec_env_kwargs=kwargs)
    model = PPO(**ppo_kwargs(hp, venv, 0))
    update_s, update = 0.0, model.train

    def timed_update() -> None:
        nonlocal update_s
        t = time.perf_counter()
        update()
        update_s += time.perf_counter() - t

    model.train = timed_update
    start = time.perf_counter()
    model.learn(steps)
    elapsed = time.perf_counter() - start
    result = (model.num_timesteps / elapsed, parameter_digest(model), update_s / elapsed)
    venv.close()
    if out is not None:
        out.put(result)
    return result


def measure(scenario_id: str = "metaworld/window-close", steps: int = 40_000) -> dict:
    import multiprocessing

    rates, digests, update_share = {}, {}, {}
    # subproc before and after batched, and their mean as the baseline: this machine's speed
    # drifts by tens of percent within minutes (benchmarks/evaluation.py measured it)
    subproc = []
    for variant in ("subproc", "batched", "subproc", "procs", "dummy"):
        rates[variant], digests[variant], update_share[variant] = _train(scenario_id, variant, steps)
        if variant == "subproc":
            subproc.append(rates[variant])
            digests[f"subproc #{len(subproc)}"] = digests[variant]  # both runs' policies are compared
    rates["subproc"] = sum(subproc) / len(subproc)
    ctx = multiprocessing.get_context("spawn")
    out = ctx.Queue()
    procs = [ctx.Process(target=_train, args=(scenario_id, "dummy", steps, out)) for _ in range(2)]
    for proc in procs:
        proc.start()
    pair = [out.get() for _ in procs]
    for proc in procs:
        proc.join()
    rates["dummy x2"] = sum(rate for rate, _, _ in pair)
    digests.update({f"dummy x2 #{i}": digest for i, (_, digest, _) in enumerate(pair)})
    cores = os.cpu_count() or 1
    serial = update_share["dummy"]
    ceiling = rates["dummy"] / (serial + (1 - serial) / cores)
    return {
        "scenario": scenario_id,
        "steps": steps,
        "cores": cores,
        "steps_per_s": rates,
        "subproc_runs": subproc,
        "ratio_to_subproc": {k: v / rates["subproc"] for k, v in rates.items() if k != "subproc"},
        "identical_policies": len(set(digests.values())) == 1,
        "update_share": update_share,
        "one_job_ceiling": {"steps_per_s": ceiling, "ratio_to_subproc": ceiling / rates["subproc"]},
    }


def report(m: dict) -> str:
    lines = [f"{name:>8}: {rate:7.0f} steps/s" for name, rate in m["steps_per_s"].items()]
    lines.append(
        f"scenario {m['scenario']}, {m['steps']} PPO steps, {m['cores']} cores, one run (subproc: the mean of "
        f"{', '.join(f'{r:.0f}' for r in m['subproc_runs'])} steps/s, before and after batched):"
    )
    lines += [f"  {name} / subproc = {r:.2f}x" for name, r in m["ratio_to_subproc"].items()]
    lines.append(f"  identical trained policies: {m['identical_policies']}")
    c = m["one_job_ceiling"]
    lines.append(
        f"  one job's ceiling on {m['cores']} cores with the update on one thread "
        f"({m['update_share']['dummy']:.0%} of dummy's time): {c['steps_per_s']:.0f} steps/s = "
        f"{c['ratio_to_subproc']:.2f}x subproc"
    )
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--scenario", default="metaworld/window-close")
    p.add_argument("--steps", type=int, default=40_000)
    args = p.parse_args()
    print(report(measure(args.scenario, args.steps)))


if __name__ == "__main__":
    main()
