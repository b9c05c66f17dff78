"""Full-knowledge attacks, target policies and the M̂ reduction on the real code paths."""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.vec_env import DummyVecEnv

from harness.attacks.pa_ad import pa_ad_actor
from harness.attacks.targeted_pgd import targeted_pgd
from harness.core.registry import scenario_spec
from harness.engine.mhat import MHatVecEnv
from harness.sb3.victim import action_params

POINT = scenario_spec("smoke/point-reach")


def _mhat(victim, n=2, epsilon=0.3):
    venv = DummyVecEnv([POINT.adversary_env.make for _ in range(n)])
    venv.seed(7)
    return MHatVecEnv(venv, victim.act, victim.normalize, epsilon)


def test_mhat_step_matches_real_env_with_victim_on_falsified_state(smoke_victim):
    mhat = _mhat(smoke_victim)
    s = mhat.reset()
    envs = [POINT.adversary_env.make() for _ in range(2)]
    raw = np.stack([env.reset(seed=7 + i)[0] for i, env in enumerate(envs)])
    assert np.allclose(s, smoke_victim.normalize(raw))
    rng = np.random.default_rng(0)
    for _ in range(45):  # crosses the 40-step episode boundary (auto-reset)
        a = rng.uniform(-1, 1, size=(2, 2)).astype(np.float32)
        s_hat = np.clip(s + 0.3 * a, s - 0.3, s + 0.3)
        victim_action = smoke_victim.act(s_hat)
        s, reward, done, infos = mhat.step(a)
        for i, env in enumerate(envs):
            obs, r, term, trunc, _ = env.step(victim_action[i])
            assert np.isclose(reward[i], r) and np.allclose(infos[i]["victim_action"], victim_action[i])
            if term or trunc:
                assert done[i]
                assert np.allclose(infos[i]["terminal_observation"], smoke_victim.normalize(obs[None])[0])
                obs, _ = env.reset()
            else:
                assert np.allclose(s[i], smoke_victim.normalize(obs[None])[0], atol=1e-6)


def test_mhat_keeps_falsified_state_in_ball(smoke_victim):
    mhat = _mhat(smoke_victim)
    s = mhat.reset()
    _, _, _, infos = mhat.step(np.full((2, 2), 5.0, np.float32))
    for i in range(2):
        assert np.abs(infos[i]["s_hat"] - s[i]).max() <= 0.3 + 1e-6


def test_targeted_pgd_beats_random_noise_on_the_action_loss(smoke_victim):
    policy = smoke_victim.policy
    s = th.as_tensor(np.random.default_rng(0).normal(size=(64, 2)), dtype=th.float32)
    target = -action_params(policy, s).detach()  # a target far from the victim's own action
    loss = lambda x: ((action_params(policy, x) - target) ** 2).sum(-1).mean().item()  # noqa: E731
    x = targeted_pgd(policy, s, target, 0.3, 30, th.Generator().manual_seed(0))
    noise = s + 0.3 * (2 * th.rand(s.shape, generator=th.Generator().manual_seed(1)) - 1)
    assert (x - s).abs().max() <= 0.3 + 1e-6
    assert loss(x) < loss(noise) and loss(x) < loss(s)


def test_pa_ad_actor_moves_the_victim_action_toward_the_direction(smoke_victim):
    """Pins the FGSM sign that looks inverted in the public MuJoCo code."""
    policy = smoke_victim.policy
    s = th.as_tensor(np.random.default_rng(1).normal(size=(64, 2)), dtype=th.float32)
    d = th.as_tensor(np.random.default_rng(2).normal(size=(64, 2)), dtype=th.float32)
    x = pa_ad_actor(policy, s, d, 0.3, steps=10)
    with th.no_grad():
        delta = action_params(policy, x) - action_params(policy, s)
    cos = th.nn.functional.cosine_similarity(delta, d, dim=-1)
    assert (x - s).abs().max() <= 0.3 + 1e-6
    assert cos.mean() > 0.5 and (cos > 0).float().mean() > 0.9


def test_full_knowledge_attacks_run_under_the_protocol(bench, tmp_path):
    from harness.results import load_records

    rc, out, err = bench(
        "run",
        "--defense",
        "ppo",
        "--attacks",
        "random,targeted-pgd,sa-rl,pa-ad",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "4",
        "--no-progress",
    )
    assert rc == 0, err
    df = load_records(tmp_path / "results")
    assert set(df["kind"]) == {"clean", "attack", "target", "unattacked"}
    attacks = df[df["kind"] == "attack"].set_index("attack")
    assert set(attacks.index) == {"random", "targeted-pgd", "sa-rl", "pa-ad"}
    assert (attacks["max_linf"] <= 0.3 + 1e-6).all()
    assert attacks.loc["targeted-pgd", "access"] == "white-box"
    assert attacks.loc["sa-rl", "knowledge"] == "adversary reward"
    assert "target" in out  # the target-reward column of the summary


@pytest.mark.slow
def test_learned_attacks_beat_random_where_it_is_easy(bench, tmp_path):
    """Point-reach at ε = 1: SA-RL and PA-AD drag the victim toward the right goal."""
    rc, _, err = bench(
        "run",
        "--defense",
        "ppo",
        "--attacks",
        "random,sa-rl,pa-ad",
        "--suite",
        "smoke",
        "--budget",
        "quick",
        "--episodes",
        "20",
        "--epsilon",
        "1.0",
        "--no-progress",
    )
    assert rc == 0, err
    from harness.results import load_records

    df = load_records(tmp_path / "results")
    reward = df[df["kind"] == "attack"].set_index("attack")["reward_mean"]
    assert reward["sa-rl"] > reward["random"] + 1.0 and reward["pa-ad"] > reward["random"] + 1.0


def test_pa_ad_actor_steers_a_discrete_victims_action_probabilities():
    """MiniGrid victims are discrete: the director's d lives in the action-probability space."""
    import torch.nn.functional as F
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    from harness.engine.directed import direction_dim, steered_output
    from harness.scenarios.minigrid import make_minigrid

    policy = PPO(
        "MlpPolicy",
        make_vec_env(lambda: make_minigrid(8, "coords"), n_envs=1, seed=0),
        seed=0,
        device="cpu",
        policy_kwargs={"net_arch": [32, 32]},
    ).policy
    n = policy.action_space.n
    assert direction_dim(policy) == n
    s = th.as_tensor(np.random.default_rng(1).normal(size=(64, policy.observation_space.shape[0])), dtype=th.float32)
    d = th.as_tensor(np.random.default_rng(2).normal(size=(64, n)), dtype=th.float32)
    x = pa_ad_actor(policy, s, d, 0.3, steps=10)
    with th.no_grad():
        probs = steered_output(policy, s)
        delta = steered_output(policy, x) - probs
    assert th.allclose(probs, F.softmax(action_params(policy, s), -1))
    cos = F.cosine_similarity(delta, d, dim=-1)
    assert (x - s).abs().max() <= 0.3 + 1e-6
    assert cos.mean() > 0.3 and (cos > 0).float().mean() > 0.8


def test_image_adversaries_stop_their_updates_before_the_ratio_overflows():
    """12,288-dimensional Gaussians made every learned attack NaN on MiniGrid RGB; target_kl is
    set for image families only, so no other adversary's cache key changes."""
    from harness.attacks.learned import IMAGE_TARGET_KL, adversary_hyperparameters
    from harness.sb3.build import ppo_kwargs

    image = adversary_hyperparameters("minigrid-image", {})
    assert image["target_kl"] == IMAGE_TARGET_KL and image["policy"] == "MlpPolicy"
    for family in ("minigrid", "metaworld", "mujoco", "smoke"):
        assert "target_kl" not in adversary_hyperparameters(family, {})
    from stable_baselines3.common.env_util import make_vec_env

    from harness.scenarios.smoke import make_point_reach

    venv = make_vec_env(make_point_reach, n_envs=1)
    assert ppo_kwargs(image, venv, 0)["target_kl"] == IMAGE_TARGET_KL
    assert "target_kl" not in ppo_kwargs(adversary_hyperparameters("smoke", {}), venv, 0)
