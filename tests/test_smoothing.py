"""TDRT-PPO and SA-PPO (harness/defenses/smoothing.py) on real SB3."""

import dataclasses

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from harness.configs import Budget
from harness.core.protocol import Protocol
from harness.core.registry import make_defense, scenario_spec
from harness.defenses.base import TrainContext
from harness.defenses.smoothing import (
    SmoothedPPO,
    SmoothingConfig,
    ibp_kl_bound,
    pgd_max_kl,
    policy_kl,
    smoothing_regularizer,
    smoothing_weights,
)
from harness.sb3.victim import action_params
from harness.scenarios.minigrid import make_minigrid
from harness.scenarios.smoke import make_point_reach

POINT = scenario_spec("smoke/point-reach")


def _model(env_fn=make_point_reach, n_envs=2, n_steps=64, **smoothing):
    venv = make_vec_env(env_fn, n_envs=n_envs, seed=0)
    return SmoothedPPO(
        "MlpPolicy",
        venv,
        n_steps=n_steps,
        batch_size=64,
        n_epochs=1,
        seed=0,
        device="cpu",
        policy_kwargs={"net_arch": [32, 32]},
        smoothing=SmoothingConfig(**smoothing),
    )


def _states(n=64, dim=2, seed=0):
    return th.as_tensor(np.random.default_rng(seed).normal(size=(n, dim)), dtype=th.float32)


def test_regulariser_zero_at_zero_epsilon_positive_otherwise():
    policy = _model().policy
    obs, t = _states(), th.arange(64, dtype=th.float32)
    cfg = SmoothingConfig()
    assert smoothing_regularizer(policy, obs, t, cfg, 0.0, 0.99).item() == 0.0
    assert smoothing_regularizer(policy, obs, t, cfg, 0.3, 0.99).item() > 0.0
    assert smoothing_regularizer(policy, obs, t, dataclasses.replace(cfg, solver="ibp"), 0.3, 0.99).item() > 0.0


def test_weights_are_discount_to_the_power_t():
    t = th.tensor([0.0, 1.0, 5.0, 100.0])
    assert th.allclose(smoothing_weights(t, "discounted", 0.9), 0.9**t)
    assert th.equal(smoothing_weights(t, "uniform", 0.9), th.ones(4))


def test_tdrt_with_unit_weights_is_exactly_sa_ppo():
    policy = _model().policy
    obs, t = _states(), th.arange(64, dtype=th.float32) * 7
    th.manual_seed(1)
    tdrt = smoothing_regularizer(policy, obs, t, SmoothingConfig(weighting="discounted"), 0.3, discount=1.0)
    th.manual_seed(1)
    sappo = smoothing_regularizer(policy, obs, t, SmoothingConfig(weighting="uniform"), 0.3, 0.99)
    assert th.equal(tdrt, sappo) and tdrt.item() > 0


def test_gradients_flow_only_through_the_perturbed_branch():
    policy = _model().policy
    params = [p for p in policy.parameters() if p.requires_grad]
    obs, t = _states(), th.zeros(64)
    th.manual_seed(2)
    reg = smoothing_regularizer(policy, obs, t, SmoothingConfig(), 0.3, 0.99)
    g_reg = th.autograd.grad(reg, params, allow_unused=True)

    th.manual_seed(2)
    with th.no_grad():
        clean = action_params(policy, obs)
    s_hat = pgd_max_kl(policy, obs, clean, 0.3, 10)
    only_perturbed = policy_kl(policy, clean, action_params(policy, s_hat)).mean()
    both = policy_kl(policy, action_params(policy, obs), action_params(policy, s_hat)).mean()
    g_pert = th.autograd.grad(only_perturbed, params, allow_unused=True)
    g_both = th.autograd.grad(both, params, allow_unused=True)
    same = all((a is None and b is None) or th.allclose(a, b) for a, b in zip(g_reg, g_pert))
    differs = any(a is not None and b is not None and not th.allclose(a, b) for a, b in zip(g_reg, g_both))
    assert same and differs
    assert all(p.grad is None for p in params)  # the inner search left no parameter gradients


def test_pgd_search_stays_in_the_ball_and_leaves_its_inputs_unchanged():
    policy = _model().policy
    obs = _states(128)
    with th.no_grad():
        clean = action_params(policy, obs)
    obs_before, clean_before = obs.clone(), clean.clone()
    s_hat = pgd_max_kl(policy, obs, clean, 0.3, 10)
    assert th.equal(obs, obs_before) and th.equal(clean, clean_before)
    assert (s_hat - obs).abs().max().item() <= 0.3 + 1e-6 and not s_hat.requires_grad
    with th.no_grad():
        kl = policy_kl(policy, clean, action_params(policy, s_hat))
    assert (kl > 0).all()


def test_ibp_bound_is_an_upper_bound_on_pgd():
    policy = _model().policy
    obs = _states(128)
    with th.no_grad():
        clean = action_params(policy, obs)
    s_hat = pgd_max_kl(policy, obs, clean, 0.3, 50)
    with th.no_grad():
        pgd_kl = policy_kl(policy, clean, action_params(policy, s_hat))
        bound = ibp_kl_bound(policy, obs, clean, 0.3)
        corners = obs + 0.3 * th.sign(th.randn(32, *obs.shape))
        corner_kl = th.stack([policy_kl(policy, clean, action_params(policy, c)) for c in corners]).max(0).values
    assert th.all(bound >= pgd_kl - 1e-6) and th.all(bound >= corner_kl - 1e-6)
    assert th.all(pgd_kl >= 0.0) and (pgd_kl > 0).all()


def _check_timesteps(model):
    buf = model.rollout_buffer
    n_envs, n_steps = model.n_envs, model.n_steps
    t = buf.timesteps.reshape(n_envs, n_steps).T  # swap_and_flatten is env-major
    starts = buf.episode_starts
    for k in range(1, n_steps):
        expected = np.where(starts[k] > 0, 0, t[k - 1] + 1)
        assert np.array_equal(t[k], expected)
    return t


def test_buffer_timesteps_follow_episodes_across_rollouts():
    model = _model(n_steps=64)
    model.learn(64 * 2 * 3)  # three rollouts of 64 steps; PointReach episodes last 40 steps
    t = _check_timesteps(model)
    assert np.array_equal(t[:, 0], np.arange(128, 192) % 40)
    assert model.policy.observation_space.shape == (2,)  # t never enters the policy input


def test_buffer_timesteps_with_early_terminations():
    model = _model(env_fn=lambda: make_minigrid(8, "coords"), n_envs=3, n_steps=128)
    model.learn(128 * 3 * 2)
    t = _check_timesteps(model)
    assert t.max() < 256  # MiniGrid-Empty-8x8 truncates at 256 steps


def test_tdrt_training_lowers_sensitivity_against_ppo():
    """Same seed and steps: TDRT's policy has a smaller max-KL (strong PGD, held-out early states)."""
    budget = Budget("test", "smoke", 8192)

    def train(defense_id, tmp):
        defense = make_defense(defense_id)
        defense.train(TrainContext(POINT, Protocol(), budget, 0, tmp, show_progress=False))
        return defense.load_victim(tmp, Protocol())

    def sensitivity(victim):
        env, states = POINT.victim_env.make(), []
        for ep in range(10):
            obs, _ = env.reset(seed=50_000 + ep)  # held out: evaluation seeds start at 1000
            for _ in range(10):  # early timesteps
                states.append(obs)
                obs, *_ = env.step(victim.act(victim.normalize(obs[None]))[0])
        x = th.as_tensor(victim.normalize(np.asarray(states)))
        with th.no_grad():
            clean = action_params(victim.policy, x)
        th.manual_seed(0)
        s_hat = pgd_max_kl(victim.policy, x, clean, 0.3, steps=50)
        with th.no_grad():
            return policy_kl(victim.policy, clean, action_params(victim.policy, s_hat)).mean().item()

    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as a, tempfile.TemporaryDirectory() as b:
        ppo, tdrt = sensitivity(train("ppo", Path(a))), sensitivity(train("tdrt", Path(b)))
    assert tdrt < 0.7 * ppo, (tdrt, ppo)


def test_bad_settings_are_rejected():
    with pytest.raises(ValueError, match="solver"):
        make_defense("tdrt", solver="crown").smoothing_config()
    with pytest.raises(ValueError, match="unknown tdrt setting"):
        make_defense("tdrt", lamda=0.1)


def test_run_records_regulariser_and_lambda(bench, tmp_path):
    from harness.results import iter_records

    rc, _, err = bench(
        "run",
        "--defense",
        "tdrt,sa-ppo,ppo",
        "--attacks",
        "random",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "3",
        "--no-progress",
    )
    assert rc == 0, err
    seen = {}
    for r in iter_records(tmp_path / "results"):
        seen[r["defense"]] = r["victim"]["config"].get("smoothing")
    assert seen["ppo"] is None
    assert seen["tdrt"]["weighting"] == "discounted" and seen["tdrt"]["lam"] == 0.3
    assert seen["sa-ppo"]["weighting"] == "uniform" and seen["sa-ppo"]["solver"] == "pgd"


def test_lambda_sweep_is_one_command(bench, tmp_path):
    rc, out, err = bench(
        "sweep",
        "lambda",
        "--defense",
        "tdrt",
        "--values",
        "0.1,0.5",
        "--attacks",
        "random",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "2",
        "--no-progress",
        "--cache",
        str(tmp_path / "cache"),
        "--results",
        str(tmp_path / "results"),
    )
    assert rc == 0, err
    assert "tdrt[lam=0.1]" in out and "tdrt[lam=0.5]" in out


def test_crown_ibp_bounds_are_sound_and_tighter_than_ibp():
    from harness.defenses.smoothing import bound_kl, crown_ibp_action_bounds, ibp_action_bounds

    policy = _model().policy
    obs = _states(128)
    eps = 0.3
    with th.no_grad():
        clean = action_params(policy, obs)
        lo, hi = crown_ibp_action_bounds(policy, obs, eps)
        for _ in range(64):  # every sampled point of the ball maps inside the bounds
            x = obs + eps * (2 * th.rand_like(obs) - 1)
            mu = action_params(policy, x)
            assert th.all(mu >= lo - 1e-5) and th.all(mu <= hi + 1e-5)
        i_lo, i_hi = ibp_action_bounds(policy, obs, eps)
        assert (hi - lo).mean() < (i_hi - i_lo).mean()
    s_hat = pgd_max_kl(policy, obs, clean, eps, 50)
    with th.no_grad():
        pgd_kl = policy_kl(policy, clean, action_params(policy, s_hat))
        for beta in (0.0, 0.5, 1.0):
            assert th.all(bound_kl(policy, obs, clean, eps, "crown-ibp", beta) >= pgd_kl - 1e-7)


def test_smoothed_ppo_honours_sb3s_target_kl_clip_range_vf_and_logs():
    """SmoothedPPO.train is SB3's PPO.train plus λ·R: the options SB3 users set keep working."""
    from stable_baselines3.common.logger import configure

    def trained(**kwargs):
        venv = make_vec_env(make_point_reach, n_envs=2, seed=0)
        model = SmoothedPPO(
            "MlpPolicy",
            venv,
            n_steps=64,
            batch_size=32,
            n_epochs=5,
            seed=0,
            device="cpu",
            learning_rate=1e-2,
            policy_kwargs={"net_arch": [32, 32]},
            smoothing=SmoothingConfig(),
            **kwargs,
        )
        model.set_logger(configure(None, []))
        model.learn(256)
        return model

    free, early = trained(), trained(target_kl=1e-9)
    assert free._n_updates == 5 * 2 and early._n_updates < free._n_updates  # early stop per rollout
    clipped = trained(clip_range_vf=0.01)
    logged = clipped.logger.name_to_value
    assert logged["train/clip_range_vf"] == 0.01
    assert {"train/approx_kl", "train/entropy_loss", "train/explained_variance", "train/smoothing_regularizer"} <= set(
        logged
    )
