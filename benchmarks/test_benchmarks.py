"""The benchmarks, run by pytest-benchmark (``make bench``; skipped by the default test run).

Each test times the real code once (``benchmark.pedantic``, one round: these are seconds to
minutes of training or evaluation, not microbenchmarks), computes its ratio inside that one
run (both sides measured on the same machine at the same time), prints it, and stores the
figures in the benchmark's ``extra_info``, so ``--benchmark-json`` keeps them beside the
results.  Sizes come from environment variables so a quick look and a careful measurement
use the same code: ``BENCH_STEPS`` (training steps, default 20000; a fit-cost fit takes at most
4096), ``BENCH_EPISODES`` (evaluation episodes, default 50), ``BENCH_SCENARIO`` (default
metaworld/window-close), ``BENCH_FIT_SCENARIO`` (fit cost's, default minigrid/empty-8x8-coords).
"""

from __future__ import annotations

import os

import adversary_training
import fit_cost
import targeted_pgd
import training_throughput
import training_time

SCENARIO = os.environ.get("BENCH_SCENARIO", "metaworld/window-close")
STEPS = int(os.environ.get("BENCH_STEPS", "20000"))
EPISODES = int(os.environ.get("BENCH_EPISODES", "50"))


def _run(benchmark, module, **kwargs) -> dict:
    result = benchmark.pedantic(module.measure, kwargs=kwargs, rounds=1, iterations=1)
    benchmark.extra_info.update(result)
    print("\n" + module.report(result))
    return result


def test_training_time_ratio_to_ppo(benchmark):
    """Each defense's victim training time as a ratio to ``ppo`` at equal steps."""
    result = _run(benchmark, training_time, scenario_id=SCENARIO, steps=STEPS)
    assert set(result["ratio_to_ppo"]) == {
        "tdrt:pgd",
        "tdrt:ibp",
        "tdrt:crown-ibp",
        "sa-ppo:pgd",
        "atla-ppo:-",
        "pa-atla-ppo:-",
        "wocar-ppo:-",
        "rad-ppo:-",
    }
    assert all(r > 0 for r in result["ratio_to_ppo"].values())


def test_adversary_training_bia_vs_sa_rl(benchmark):
    """BIA-ILfD's adversary training time per generator step as a ratio to SA-RL's."""
    result = _run(benchmark, adversary_training, scenario_id=SCENARIO, steps=STEPS)
    assert result["ratio"] > 0


def test_fit_cost_training_and_curve(benchmark):
    """A learned adversary's fit timed apart from its learning curve, projected to the quick budget."""
    scenario = os.environ.get("BENCH_FIT_SCENARIO", "minigrid/empty-8x8-coords")
    result = _run(benchmark, fit_cost, scenario_id=scenario, attacks=["sa-rl", "pa-ad"], steps=min(STEPS, 4096))
    for figures in result["attacks"].values():
        assert figures["s_per_step"] > 0 and figures["s_per_curve_point"] > 0
        assert figures["projected_s"] < figures["short_fit_s_per_step"] * figures["adversary_steps"]
    assert result["cores_per_job"] == 1  # a grid job's share at the local executor's default


def test_targeted_pgd_batching(benchmark):
    """Targeted PGD evaluation batched over all episodes vs one episode at a time."""
    result = _run(benchmark, targeted_pgd, scenario_id=SCENARIO, episodes=EPISODES, sequential=2)
    assert result["speedup"] > 0


def test_training_throughput_batched_vs_subproc(benchmark):
    """PPO's steps/s on several envs per worker (and in-process) as a ratio to one process per env."""
    result = _run(benchmark, training_throughput, scenario_id=SCENARIO, steps=STEPS)
    assert result["identical_policies"] and set(result["ratio_to_subproc"]) == {"batched", "procs", "dummy", "dummy x2"}
    assert 0 < result["update_share"]["dummy"] < 1
    # nothing one job runs can beat the ceiling by more than this machine's noise
    assert result["steps_per_s"]["batched"] < 1.25 * result["one_job_ceiling"]["steps_per_s"]
