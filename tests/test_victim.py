"""The victim's action path: the deterministic Gaussian fast path gives SB3's numbers."""

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.env_util import make_vec_env

from harness.sb3.victim import Victim


def _inputs(policy, n=64):
    shape = policy.observation_space.shape
    return np.random.default_rng(0).normal(scale=3.0, size=(n, *shape)).astype(np.float32)


@pytest.mark.parametrize(
    "policy_kwargs",
    [
        dict(net_arch=dict(pi=[64, 64], vf=[32])),
        dict(net_arch=[16], share_features_extractor=False, log_std_init=-2.0),
        dict(net_arch=[32, 32], activation_fn=torch.nn.ReLU),
    ],
)
def test_the_fast_deterministic_action_is_sb3s(policy_kwargs):
    model = PPO("MlpPolicy", make_vec_env("Pendulum-v1", n_envs=1), policy_kwargs=policy_kwargs, seed=0)
    with torch.no_grad():
        model.policy.action_net.weight.mul_(1000)  # SB3 initialises the mean near 0: reach the clip
    victim = Victim.from_sb3(model, None)
    assert victim._mean_action is not None
    obs = _inputs(model.policy)
    expected = model.policy.predict(obs, deterministic=True)[0]
    assert np.array_equal(victim.act(obs), expected)
    assert (np.abs(expected) == 2.0).any()  # some clipped to the action space, as SB3 clips
    assert np.array_equal(victim.act(obs[0]), model.policy.predict(obs[0], deterministic=True)[0])  # one obs
    assert np.array_equal(victim.act(obs.astype(np.float64)), expected)


def test_the_fast_path_reads_replaced_modules_and_leaves_the_observations_alone():
    import gymnasium as gym

    model = PPO("MlpPolicy", make_vec_env("Pendulum-v1", n_envs=1), policy_kwargs=dict(net_arch=[32]), seed=0)
    victim = Victim.from_sb3(model, None)
    # an activation first, on the observations themselves: its in-place form must not be used there
    net = model.policy.mlp_extractor
    net.policy_net = torch.nn.Sequential(torch.nn.Tanh(), *net.policy_net)
    obs = _inputs(model.policy)
    before = obs.copy()
    assert np.array_equal(victim.act(obs), model.policy.predict(obs, deterministic=True)[0])
    assert np.array_equal(obs, before)
    # float64 bounds: SB3's np.clip gives float64 actions, and so does the fast path
    with torch.no_grad():
        model.policy.action_net.weight.mul_(1000)
    model.policy.action_space = gym.spaces.Box(-0.1, 0.1, (1,), np.float64)
    victim = Victim.from_sb3(model, None)
    assert victim._mean_action is not None
    expected = model.policy.predict(obs, deterministic=True)[0]
    actions = victim.act(obs)
    assert actions.dtype == expected.dtype == np.float64
    assert np.array_equal(actions, expected) and (np.abs(expected) == 0.1).any()


def test_the_smoke_victim_takes_the_fast_path_with_sb3s_actions(smoke_victim):
    obs = _inputs(smoke_victim.policy)
    assert smoke_victim._mean_action is not None
    assert np.array_equal(smoke_victim.act(obs), smoke_victim.policy.predict(obs, deterministic=True)[0])


@pytest.mark.parametrize(
    "build",
    [
        lambda: PPO("MlpPolicy", make_vec_env("CartPole-v1", n_envs=1), seed=0),  # discrete actions
        lambda: SAC("MlpPolicy", make_vec_env("Pendulum-v1", n_envs=1), seed=0),  # another policy class
    ],
)
def test_other_policies_keep_sb3s_predict(build):
    model = build()
    victim = Victim.from_sb3(model, None)
    assert victim._mean_action is None
    obs = _inputs(model.policy)
    assert np.array_equal(victim.act(obs), model.policy.predict(obs, deterministic=True)[0])


def test_a_stochastic_victim_keeps_sb3s_sampling():
    model = PPO("MlpPolicy", make_vec_env("Pendulum-v1", n_envs=1), seed=0)
    victim = Victim.from_sb3(model, None, deterministic=False)
    assert victim._mean_action is None
    obs = _inputs(model.policy)
    assert not np.array_equal(victim.act(obs), victim.act(obs))
