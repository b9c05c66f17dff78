"""Defense ``ppo`` on the real environments."""

import json

import pytest

from harness.core.protocol import Protocol
from harness.core.registry import make_defense, scenario_spec
from harness.engine.evaluate import evaluate
from harness.pipeline.runners import JobContext, run_train_victim
from harness.pipeline.jobs import victim_job


def _train(tmp_path, scenario: str, budget: str):
    ctx = JobContext(store_root=str(tmp_path / "cache"), results_dir=str(tmp_path / "results"), show_progress=False)
    job = victim_job("ppo", {}, scenario, budget, 0, Protocol())
    meta = run_train_victim(job, ctx)
    folder = ctx.store.path(job.key)
    return meta, folder, make_defense("ppo").load_victim(folder, Protocol())


def test_metaworld_victim_artifact_holds_normaliser_and_recipe(tmp_path):
    meta, folder, victim = _train(tmp_path, "metaworld/window-close", "smoke")
    assert meta["timesteps"] >= 4000
    stats = json.loads((folder / "normalizer.json").read_text())
    assert stats["std_floor"] == Protocol().obs_std_floor and len(stats["mean"]) == 39
    assert 6 in meta["zero_variance_dims"]  # the window-open dims that trap a plain VecNormalize
    manifest = json.loads((folder / "manifest.json").read_text())
    hp = manifest["meta"]["resolved_config"]["ppo"]
    assert (hp["n_envs"], hp["n_steps"], hp["batch_size"], hp["net_arch_pi"]) == (8, 500, 500, [256, 256])
    pi = victim.policy.mlp_extractor.policy_net
    assert [m.out_features for m in pi if hasattr(m, "out_features")] == [256, 256]


@pytest.mark.slow
def test_point_reach_victim_learns_at_quick_budget(tmp_path):
    _, _, victim = _train(tmp_path, "smoke/point-reach", "quick")
    scenario = scenario_spec("smoke/point-reach")
    result = evaluate(victim, scenario.victim_env, episodes=20, eval_seed=0, subprocess=False, show_progress=False)
    assert sum(e["success"] for e in result.episodes) >= 18


@pytest.mark.slow
def test_metaworld_victim_learns_at_quick_budget(tmp_path):
    """ppo.toml's Meta-World recipe: 10/10 success on window-open-v3 at 300k steps (~4 min)."""
    _, _, victim = _train(tmp_path, "metaworld/window-close", "quick")
    scenario = scenario_spec("metaworld/window-close")
    result = evaluate(victim, scenario.victim_env, episodes=10, eval_seed=100, show_progress=False)
    assert sum(e["success"] for e in result.episodes) >= 8
