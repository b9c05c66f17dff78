"""Untrained SB3 policies with the paper's architecture, for timing benchmarks only
(wall time does not depend on the weights)."""

from __future__ import annotations

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

from harness.sb3.normalization import ObsNormalizer
from harness.sb3.victim import Victim


def fresh_victim(scenario, seed: int = 0) -> Victim:
    env = scenario.victim_env.make()
    model = PPO("MlpPolicy", DummyVecEnv([lambda: env]), seed=seed, device="cpu",
                policy_kwargs={"net_arch": [256, 256], "activation_fn": torch.nn.Tanh})
    shape = env.observation_space.shape
    normalizer = ObsNormalizer(np.zeros(shape), np.ones(shape), 0.05, 10.0)
    return Victim.from_sb3(model, normalizer)
