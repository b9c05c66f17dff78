"""WocaR-PPO and RAD-PPO: the mechanism, not just that it runs — the attainable-action set contains
what the victim does anywhere in the ball (the two bugs of the public WocaR code: the wrong
function bounded, ε hard-coded), the worst-case critic stays below the ordinary one on the same
transitions, the regret is never negative, and the critics enter PPO's advantage and weights."""

import json

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from harness.core import registry
from harness.core.protocol import Protocol
from harness.defenses.worst_case import (
    Critic,
    WorstCaseConfig,
    WorstCasePPO,
    attainable_actions,
    clean_action,
    worst_case_value,
)
from harness.pipeline.runners import JobContext, run_train_victim
from harness.pipeline.jobs import victim_job
from harness.scenarios.minigrid import make_minigrid
from harness.scenarios.smoke import make_point_reach
from harness.sb3.victim import action_params


def _model(env_fn=make_point_reach, n_envs=2, n_steps=128, **config):
    venv = make_vec_env(env_fn, n_envs=n_envs, seed=0)
    return WorstCasePPO(
        "MlpPolicy",
        venv,
        n_steps=n_steps,
        batch_size=64,
        n_epochs=2,
        seed=0,
        device="cpu",
        policy_kwargs={"net_arch": {"pi": [32, 32], "vf": [16]}},
        worst_case=WorstCaseConfig(**config),
    )


def _ball_samples(s: th.Tensor, epsilon: float, n: int, seed: int = 0) -> th.Tensor:
    """Random points and corners of the L∞ ball around each state (n per state)."""
    g = th.Generator().manual_seed(seed)
    u = 2 * th.rand((n, *s.shape), generator=g) - 1
    u[: n // 2] = th.sign(u[: n // 2])  # half of them at corners, where bounds are tightest to break
    return s.unsqueeze(0) + epsilon * u


@pytest.mark.parametrize("epsilon", [0.05, 0.3, 1.0])
def test_the_attainable_action_box_contains_the_victims_action_anywhere_in_the_ball(epsilon):
    """Catches both bugs of the public code: bounding another function than the actor (its IBP
    walks modules in registration order; with separate pi/vf networks that mixes in the value
    net) and a hard-coded ε = 0.01 (the victim's actions at ε = 0.3 leave a 0.01-box)."""
    policy = _model().policy
    th.nn.init.normal_(policy.action_net.weight, std=0.1)  # SB3 starts the actor's head at gain 0.01
    s = th.as_tensor(np.random.default_rng(0).normal(size=(32, 2)), dtype=th.float32)
    lo, hi = attainable_actions(policy, s, epsilon)
    low, high = (th.as_tensor(b, dtype=th.float32) for b in (policy.action_space.low, policy.action_space.high))
    with th.no_grad():
        acts = th.max(th.min(action_params(policy, _ball_samples(s, epsilon, 200).reshape(-1, 2)), high), low)
    acts = acts.reshape(200, 32, -1)
    assert (acts >= lo - 1e-6).all() and (acts <= hi + 1e-6).all()
    narrow_lo, narrow_hi = attainable_actions(policy, s, 0.01)
    assert ((hi - lo) >= (narrow_hi - narrow_lo)).all() and (hi - lo).sum() > (narrow_hi - narrow_lo).sum()
    if epsilon >= 0.3:  # the victim really leaves what a hard-coded 0.01 would allow (IBP is loose below)
        assert ((acts < narrow_lo - 1e-6) | (acts > narrow_hi + 1e-6)).any()


def test_discrete_attainable_actions_include_every_choice_the_ball_allows():
    policy = _model(env_fn=lambda: make_minigrid(8, "coords"), n_envs=1).policy
    s = th.as_tensor(np.random.default_rng(1).normal(size=(16, policy.observation_space.shape[0])), dtype=th.float32)
    mask, _ = attainable_actions(policy, s, 0.3)
    with th.no_grad():
        chosen = action_params(policy, _ball_samples(s, 0.3, 200).reshape(-1, s.shape[1])).argmax(-1).reshape(200, 16)
    assert mask.gather(1, chosen.T).all()  # every action taken somewhere in the ball is in the set
    assert mask.gather(1, clean_action(policy, s).unsqueeze(1)).all()


@pytest.mark.parametrize("discrete", [False, True])
def test_the_worst_case_value_is_never_above_the_victims_own_action_and_stays_in_the_set(discrete):
    env_fn = (lambda: make_minigrid(8, "coords")) if discrete else make_point_reach
    model = _model(env_fn=env_fn, n_envs=1)
    policy, critic = model.policy, model.critics["q_worst"]
    s = th.as_tensor(np.random.default_rng(2).normal(size=(64, policy.observation_space.shape[0])), dtype=th.float32)
    value, action = worst_case_value(critic, policy, s, 0.3, steps=10)
    with th.no_grad():
        at_own = critic(s, clean_action(policy, s))
    assert (value <= at_own + 1e-6).all() and (value < at_own - 1e-4).any()  # the search finds worse actions
    if discrete:
        mask, _ = attainable_actions(policy, s, 0.3)
        assert mask.gather(1, action.unsqueeze(1)).all()
    else:
        lo, hi = attainable_actions(policy, s, 0.3)
        assert (action >= lo - 1e-6).all() and (action <= hi + 1e-6).all()
    zero, _ = worst_case_value(critic, policy, s, 0.0, steps=10)  # ε = 0: the victim's own action only
    assert th.allclose(zero, at_own, atol=1e-6)


def test_the_worst_case_critic_is_below_the_ordinary_one_on_the_same_transitions():
    model = _model(n_steps=64, worst_weight=0.5, regret_weight=0.5, lam=0.3, critic_epochs=5)
    model.learn(64 * 2 * 6)
    data = model.last_transitions  # the last rollout, as the critics saw it
    with th.no_grad():
        q, q_worst = model.critics["q"](data["s"], data["a"]), model.critics["q_worst"](data["s"], data["a"])
    assert (q_worst <= q + 1e-3).float().mean() > 0.95 and (q - q_worst).mean() > 0
    history = model.history
    assert len(history) == 6 and history[-1]["epsilon"] == 0.3  # ramped to the configured ε, not a constant
    assert history[-1]["worst_below_q"] > 0.95 and history[-1]["worst_case_gap"] > history[0]["worst_case_gap"]
    assert all(np.isfinite(h["critic_loss"]) for h in history)  # bootstrapped targets move: no monotone loss


def test_the_regret_is_never_negative_and_learns_the_lost_value():
    model = _model(n_steps=64, regret_weight=0.5, critic_epochs=5)
    model.learn(64 * 2 * 6)
    ccer = model.critics["ccer"]
    s = th.as_tensor(np.random.default_rng(3).normal(scale=3, size=(512, 2)), dtype=th.float32)
    a = th.as_tensor(np.random.default_rng(4).uniform(-1, 1, size=(512, 2)), dtype=th.float32)
    with th.no_grad():
        assert (ccer(s, a) >= 0).all()
    targets = model.critic_targets(model.last_transitions, 0.3)
    assert (targets["ccer"] >= 0).all() and (targets["q_worst"] <= targets["q"] + 1e-3).float().mean() > 0.95
    assert model.history[-1]["ccer"] > 0


def test_the_critics_enter_the_advantage_and_the_regulariser_weights():
    model = _model(worst_weight=0.5, regret_weight=0.25, lam=0.3, eps_ramp=0.0)
    model.learn(128 * 2 * 2)
    batch = next(model.rollout_buffer.get(64))
    s, a = batch.observations.float(), batch.actions.float()
    norm = lambda x: (x - x.mean()) / (x.std() + 1e-8)  # noqa: E731
    with th.no_grad():
        a = a.clamp(-1, 1)  # the critics score actions as executed
        expected = (
            norm(batch.advantages)
            + 0.5 * norm(model.critics["q_worst"](s, a))
            - 0.25 * norm(model.critics["ccer"](s, a))
        )
    assert th.allclose(model.minibatch_advantages(batch), expected, atol=1e-5)
    w = model.importance_weights(s)
    assert (w >= 0).all() and abs(float(w.mean()) - 1) < 1e-4 and float(w.std()) > 0
    assert model.minibatch_regulariser(batch, 0.3, 0.99, 1.0) > 0


def _train(tmp_path, defense, **config):
    ctx = JobContext(store_root=str(tmp_path / "cache"), results_dir=str(tmp_path / "results"), show_progress=False)
    job = victim_job(defense, config, "smoke/point-reach", "smoke", 0, Protocol())
    run_train_victim(job, ctx)
    return ctx.store.path(job.key), ctx.store.manifest(job.key)


def test_the_victim_artifact_keeps_the_critics_history_and_every_setting(tmp_path):
    folder, manifest = _train(tmp_path, "rad-ppo")
    result = manifest["result"]
    assert result["worst_case"]["regret_weight"] == 0.5 and result["worst_case"]["epsilon"] == 0.3
    assert result["train_wall_time_s"] > 0 and result["final_worst_below_q"] is not None
    history = json.loads((folder / "worst_case_history.json").read_text())
    assert len(history) >= 2 and all("ccer" in h for h in history)
    critics = th.load(folder / "critics.pt")
    assert set(critics) == {"q", "q_worst", "ccer"}
    victim = registry.make_defense("rad-ppo").load_victim(folder, Protocol())
    assert victim.act(np.zeros((2, 2), np.float32)).shape == (2, 2)
    wocar = registry.make_defense("wocar-ppo").worst_case_config()
    assert wocar.worst_weight > 0 and wocar.lam > 0 and wocar.regret_weight == 0  # defaults from worst_case.toml


def test_critic_shapes():
    from gymnasium import spaces

    box = Critic(3, spaces.Box(-1, 1, (2,)), (8,))
    assert box(th.zeros(5, 3), th.zeros(5, 2)).shape == (5,)
    discrete = Critic(3, spaces.Discrete(4), (8,), positive=True)
    assert (
        discrete.all_actions(th.zeros(5, 3)).shape == (5, 4) and (discrete(th.zeros(5, 3), th.arange(5) % 4) > 0).all()
    )


@pytest.mark.parametrize(
    "defense, setting, needle",
    [
        ("wocar-ppo", "worst_weight=-1", "worst_weight must be"),
        ("rad-ppo", "critic_epochs=0", "critic_epochs must be"),
        ("wocar-ppo", "importance=3", "importance must be"),
        ("rad-ppo", "kappa=1", "unknown rad-ppo setting"),
    ],
)
def test_worst_case_settings_are_checked(bench, defense, setting, needle):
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
    assert rc == 2 and needle in err, err


def test_all_four_baseline_defenses_run_through_the_cli(bench, tmp_path):
    from harness.results import load_records

    rc, _, err = bench(
        "run",
        "--defense",
        "atla-ppo,pa-atla-ppo,wocar-ppo,rad-ppo",
        "--attacks",
        "random",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "2",
        "--no-progress",
        "--reference",
        "none",
    )
    assert rc == 0, err
    cells = load_records(tmp_path / "results")
    assert set(cells["defense"]) == {"atla-ppo", "pa-atla-ppo", "wocar-ppo", "rad-ppo"} and len(cells) == 8
