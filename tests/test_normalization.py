"""The Meta-World zero-variance pitfall (constant observation dimensions), on the real v3 envs."""

import numpy as np
import pytest
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from harness.core.protocol import Protocol
from harness.sb3.normalization import FlooredVecNormalize, ObsNormalizer
from harness.scenarios.metaworld import make_metaworld


def _observations(task: str, episodes: int, steps: int = 60) -> np.ndarray:
    env = make_metaworld(task)
    rng = np.random.default_rng(0)
    out = []
    for ep in range(episodes):
        obs, _ = env.reset(seed=ep)
        out.append(obs)
        for _ in range(steps):
            obs, *_ = env.step(rng.uniform(-1, 1, 4))
            out.append(obs)
    return np.asarray(out)


@pytest.fixture(scope="module")
def window_pair():
    return _observations("window-open", 3), _observations("window-close", 2)


def test_plain_vecnormalize_sends_constant_dims_to_the_clip_value(window_pair):
    victim_obs, adversary_obs = window_pair
    rms = RunningMeanStd(shape=victim_obs.shape[1:])
    rms.update(victim_obs)
    const = np.flatnonzero(np.sqrt(rms.var) < 1e-3)  # RunningMeanStd starts at var 1, count 1e-4
    moved = const[np.abs(adversary_obs[:, const] - rms.mean[const]).max(axis=0) > 1e-3]
    assert len(moved) > 0, "window-open has dims constant in its task that differ in window-close"
    plain = np.clip((adversary_obs - rms.mean) / np.sqrt(rms.var + 1e-8), -10, 10)
    assert np.all(np.abs(plain[:, moved]).max(axis=0) == 10.0)

    floored = ObsNormalizer(rms.mean, rms.var, Protocol().obs_std_floor, 10.0)(adversary_obs)
    bound = np.abs(adversary_obs[:, moved] - rms.mean[moved]).max(axis=0) / Protocol().obs_std_floor
    assert np.allclose(np.abs(floored[:, moved]).max(axis=0), np.minimum(bound, 10), atol=1e-4)
    assert np.all(np.abs(floored[:, moved]).max(axis=0) < 10.0)


def test_floored_vecnormalize_matches_frozen_normalizer():
    from harness.scenarios.smoke import make_point_reach

    venv = FlooredVecNormalize(DummyVecEnv([make_point_reach] * 2), std_floor=0.05, norm_reward=False)
    venv.seed(0)
    obs = venv.reset()
    for _ in range(20):
        obs, *_ = venv.step(np.ones((2, 2), np.float32))
    frozen = ObsNormalizer.from_vec_normalize(venv, 0.05)
    raw = venv.get_original_obs()
    assert np.allclose(frozen(raw), venv.normalize_obs(raw), atol=1e-6)
    restored = ObsNormalizer.from_dict(frozen.to_dict())
    assert np.allclose(restored(raw), frozen(raw))
    # the floor only applies below it: a dim with std > floor normalises like plain VecNormalize
    plain = VecNormalize(DummyVecEnv([make_point_reach]), norm_reward=False)
    plain.obs_rms = venv.obs_rms
    wide = np.sqrt(venv.obs_rms.var) > 0.05
    assert np.allclose(plain.normalize_obs(raw)[:, wide], frozen(raw)[:, wide], atol=1e-5)
