"""ATLA-PPO: the mechanism, not just that it runs — the adversary really alternates with the
victim, the victim's rollouts are perturbed inside the ball, the adversary's reward is the
negative victim reward."""

import json

import numpy as np
import pytest

from harness.core import registry
from harness.core.protocol import Protocol
from harness.pipeline.runners import JobContext, run_train_victim
from harness.pipeline.jobs import victim_job


def _train(tmp_path, defense="atla-ppo", **config):
    ctx = JobContext(store_root=str(tmp_path / "cache"), results_dir=str(tmp_path / "results"), show_progress=False)
    job = victim_job(defense, config, "smoke/point-reach", "smoke", 0, Protocol())
    run_train_victim(job, ctx)
    return ctx.store.path(job.key), ctx.store.manifest(job.key)


@pytest.mark.parametrize("defense, adv_updates", [("atla-ppo", 1), ("atla-ppo", 2), ("pa-atla-ppo", 1)])
def test_the_adversary_alternates_with_the_victim_and_perturbs_its_rollouts(tmp_path, defense, adv_updates):
    from stable_baselines3 import PPO

    from harness.sb3.victim import parameter_digest

    folder, manifest = _train(tmp_path, defense, adv_updates=adv_updates)
    history = json.loads((folder / "atla_history.json").read_text())
    rollout = history[0]["victim_steps"]
    assert len(history) == manifest["result"]["iterations"] >= 3
    assert [h["victim_steps"] for h in history] == [rollout * (i + 1) for i in range(len(history))]
    assert [h["adversary_steps"] for h in history] == [adv_updates * rollout * (i + 1) for i in range(len(history))]
    digests = [h["adversary_digest"] for h in history]
    assert len(set(digests)) == len(digests)  # the adversary's parameters change between victim updates
    eps = [h["epsilon"] for h in history]  # ramped from 0 over the first 75% of the iterations, then ε = 0.3
    assert eps == sorted(eps) and 0 < eps[0] < 0.3 and eps[-1] == 0.3
    assert all(
        0.6 * h["epsilon"] < h["victim_max_linf"] <= h["epsilon"] + 1e-6 for h in history
    )  # perturbed, in the ball
    adversary = PPO.load(folder / "adversary.zip", device="cpu")  # the adversary of the last iteration is kept
    assert parameter_digest(adversary) == digests[-1]
    result = manifest["result"]
    assert result["train_wall_time_s"] > 0 and result["adv_updates"] == adv_updates and result["epsilon"] == 0.3
    victim = registry.make_defense(defense).load_victim(folder, Protocol())
    assert victim.act(np.zeros((2, 2), np.float32)).shape == (2, 2)


def test_the_adversarys_reward_is_the_negative_victim_reward(tmp_path):
    from harness.configs import load_budget
    from harness.defenses.atla import adversary_env
    from harness.defenses.base import TrainContext

    scenario = registry.scenario_spec("smoke/point-reach")
    ctx = TrainContext(scenario, Protocol(), load_budget("smoke", scenario.family), 0, tmp_path)
    still = lambda obs: np.zeros((len(obs), 2), np.float32)  # noqa: E731
    env = adversary_env(ctx, 2, still, lambda raw: np.asarray(raw, np.float32), 0.3)
    plain = adversary_env(ctx, 2, still, lambda raw: np.asarray(raw, np.float32), 0.3).venv.venv  # the task alone
    env.reset(), plain.reset()
    _, reward, _, _ = env.step(np.zeros((2, 2), np.float32))
    _, raw, _, _ = plain.step(np.zeros((2, 2), np.float32))
    assert np.all(raw < 0) and np.allclose(reward, -raw)
    assert env.action_space.high.min() >= 4  # SB3 clips samples to the space: wide bounds, tanh squashes


@pytest.mark.parametrize(
    "defense, setting, needle",
    [
        ("atla-ppo", "adv_updates=0", "adv_updates = 0"),
        ("atla-ppo", "adv_lr=2", "adv_lr = 2"),
        ("atla-ppo", "epsilon=-1", "epsilon = -1"),
        ("pa-atla-ppo", "actor_steps=0", "actor_steps = 0"),
        ("pa-atla-ppo", "sa_lam=-1", "sa_lam = -1"),
    ],
)
def test_atla_settings_are_checked(bench, defense, setting, needle):
    rc, _, err = bench(
        "run",
        "--defense",
        defense,
        "--defense-set",
        setting,
        "--attacks",
        "random",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--no-progress",
    )
    assert rc == 2 and needle in err


def test_pa_atla_carries_the_sa_regulariser_and_its_actor_is_pa_ads(tmp_path):
    from harness.defenses.smoothing import SmoothedPPO

    folder, _ = _train(tmp_path, "pa-atla-ppo")
    model = SmoothedPPO.load(folder / "model.zip", device="cpu")
    assert model.smoothing.weighting == "uniform" and model.smoothing.lam > 0  # SA-PPO's regulariser
    assert registry.make_defense("pa-atla-ppo", sa_lam=0).smoothing().lam == 0


# The four baseline defenses together through the CLI: tests/test_worst_case.py.
