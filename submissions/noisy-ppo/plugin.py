"""PPO trained on observations with uniform noise in the ε-ball (data augmentation, the simplest
robust-training baseline: Kos & Song 2017 trained on random noise): every training observation,
after the victim's normaliser, is s + U(−ε, ε)^d.  At evaluation the victim sees clean
observations (or the attack's).  The noise radius is a setting: `--defense-set noise=0.1`.

An example submission: copy this folder to start a defense of your own (see CONTRIBUTING.md).
It reuses `PPODefense`, so training, saving and `load_victim` (which rebuilds the SB3 model with
`env=None`) come from the harness.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnvWrapper

from harness.core.registry import defense
from harness.core.settings import check_number
from harness.defenses.ppo import PPODefense


class UniformObservationNoise(VecEnvWrapper):
    def __init__(self, venv, radius: float, seed: int):
        super().__init__(venv)
        self.radius, self.rng = radius, np.random.default_rng(seed)

    def _noisy(self, obs):
        return (obs + self.rng.uniform(-self.radius, self.radius, size=obs.shape)).astype(obs.dtype)

    def reset(self):
        return self._noisy(self.venv.reset())

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        return self._noisy(obs), rewards, dones, infos


@defense("noisy-ppo", description="PPO trained with uniform observation noise in the ε-ball")
class NoisyPPODefense(PPODefense):
    @classmethod
    def settings(cls) -> set[str]:
        return {"noise"}

    def __init__(self, spec, **config: Any):
        super().__init__(spec, **config)
        noise = self.config.get("noise", 0.3)
        check_number(spec.id, "noise", noise, 0, 10)
        self.config["noise"] = float(noise)  # resolved: enters the victim's key and record

    def build_model(self, venv, hp, ctx):
        return super().build_model(UniformObservationNoise(venv, self.config["noise"], ctx.seed), hp, ctx)
