"""Colored exploration noise for PPO adversaries (harness/sb3/exploration.py)."""

import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

from harness.core.errors import ConfigError
from harness.sb3.exploration import ColoredDiagGaussian, use_colored_noise


def _rollout_noise(beta: float, steps: int = 400, n_envs: int = 4) -> np.ndarray:
    """The exploration noise (action − mean) / std that PPO's rollout sampling draws."""
    venv = make_vec_env("Pendulum-v1", n_envs=n_envs, seed=0)
    model = PPO("MlpPolicy", venv, n_steps=steps, seed=0, device="cpu")
    use_colored_noise(model, beta, n_envs, steps, seed=0)
    obs = th.as_tensor(venv.reset(), dtype=th.float32)
    noise = []
    with th.no_grad():
        for _ in range(steps):
            actions, _, _ = model.policy(obs)  # the call SB3's collect_rollouts makes
            dist = model.policy.get_distribution(obs).distribution
            noise.append(((actions - dist.mean) / dist.stddev).numpy())
    return np.stack(noise)  # (steps, n_envs, dim)


def _lag1(x: np.ndarray) -> float:
    return float(np.mean([np.corrcoef(x[:-1, e, 0], x[1:, e, 0])[0, 1] for e in range(x.shape[1])]))


def test_pink_noise_is_correlated_in_time_and_standard_per_step():
    white, pink = _rollout_noise(0.0), _rollout_noise(1.0)
    assert abs(_lag1(white)) < 0.15
    assert _lag1(pink) > 0.5  # successive steps move together
    # each step's marginal stays N(0, 1), so PPO's Gaussian log-probabilities remain right
    assert abs(pink.mean()) < 0.3 and 0.6 < pink.std() < 1.4
    # envs draw independent signals (pink-noise-rl's PinkNoiseDist would share one across envs)
    assert abs(np.corrcoef(pink[:, 0, 0], pink[:, 1, 0])[0, 1]) < 0.5


def test_white_noise_keeps_sb3s_distribution_and_other_batches_fall_back():
    venv = make_vec_env("Pendulum-v1", n_envs=2, seed=0)
    model = PPO("MlpPolicy", venv, n_steps=64, seed=0, device="cpu")
    plain = type(model.policy.action_dist)
    use_colored_noise(model, 0.0, 2, 64, seed=0)
    assert type(model.policy.action_dist) is plain
    use_colored_noise(model, 2.0, 2, 64, seed=0)
    assert isinstance(model.policy.action_dist, ColoredDiagGaussian)
    actions, _, _ = model.policy(th.zeros(5, 3))  # not n_envs rows: white noise, same shape
    assert actions.shape == (5, 1)


@pytest.mark.parametrize("bad", [-1, 9, "pink", True])
def test_noise_beta_is_checked(bad):
    from harness.core.registry import make_attack

    with pytest.raises(ConfigError, match="noise_beta"):
        make_attack("sa-rl", noise_beta=bad)
