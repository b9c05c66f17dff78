"""Temporally correlated exploration for SB3 PPO policies (colored noise, pink-noise-rl).

SB3's PPO explores with i.i.d. Gaussian noise each step.  On M̂ that noise averages out in the
victim's behaviour: measured on the quick window-close cell, SA-RL's initial noise leaves the
victim at its unattacked return (430.6 vs 430.7), while one random corner held for a whole
episode already reaches 561 ± 522.  Colored noise with power spectrum
∝ 1/f^β (β = 0 white, 1 pink, 2 red) keeps each step's marginal N(0, 1) — so PPO's Gaussian
log-probabilities and ratios stay as they are — while successive steps are correlated, which
gives the adversary's early rollouts perturbations coherent enough to move the victim
(Eberhard et al., "Pink noise is all you need", ICLR 2023).

pink-noise-rl's own ``PinkNoiseDist`` is written for SAC's squashed Gaussian and draws one
noise vector for the whole batch of envs; :class:`ColoredDiagGaussian` draws an independent
signal per env and action dimension, from the library's :class:`pink.ColoredNoiseProcess`.
"""

from __future__ import annotations

import numpy as np
import torch as th
from pink import ColoredNoiseProcess
from stable_baselines3.common.distributions import DiagGaussianDistribution


class ColoredDiagGaussian(DiagGaussianDistribution):
    """SB3's diagonal Gaussian whose rollout samples use colored noise of exponent ``beta``.

    Only :meth:`sample` changes (mean + std · noise, with the noise from one colored signal of
    ``seq_len`` steps per env and dimension); log-probabilities and entropy are the Gaussian's.
    A batch whose size is not ``n_envs`` (e.g. a stray ``predict``) gets SB3's white noise.
    """

    def __init__(self, action_dim: int, beta: float, n_envs: int, seq_len: int, rng: np.random.Generator):
        super().__init__(action_dim)
        self.beta, self.n_envs = float(beta), n_envs
        self.process = ColoredNoiseProcess(beta=self.beta, size=(n_envs, action_dim, seq_len), rng=rng)

    def sample(self) -> th.Tensor:
        mean, std = self.distribution.mean, self.distribution.stddev
        if mean.shape[0] != self.n_envs:
            return super().sample()
        noise = th.as_tensor(self.process.sample(), dtype=mean.dtype)
        return mean + std * noise


def use_colored_noise(model, beta: float, n_envs: int, seq_len: int, seed: int) -> None:
    """Make ``model`` (an SB3 PPO with a Gaussian policy) explore with colored noise; β = 0 keeps
    SB3's own sampling.  Saved models load with SB3's plain Gaussian (inference is deterministic)."""
    if beta == 0:
        return
    dist = model.policy.action_dist
    if type(dist) is not DiagGaussianDistribution:
        raise TypeError(f"colored exploration noise needs a diagonal Gaussian policy, not {type(dist).__name__}")
    model.policy.action_dist = ColoredDiagGaussian(dist.action_dim, beta, n_envs, seq_len, np.random.default_rng(seed))
