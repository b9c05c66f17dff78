"""Observation normalisation, part of the threat model: ε is measured in its output space.

The victim's normaliser is fitted while it trains (SB3's running mean/std) and frozen for
evaluation.  Protocol v1 floors the standard deviation (see ``Protocol.obs_std_floor``) in
training and evaluation alike, so the frozen normaliser is the function the victim was
trained on.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

VAR_EPSILON = 1e-8


def _scale(var: np.ndarray, std_floor: float) -> np.ndarray:
    return np.maximum(np.sqrt(var + VAR_EPSILON), std_floor)


@dataclasses.dataclass(frozen=True)
class ObsNormalizer:
    """A frozen ``clip((x - mean) / max(std, floor), -clip, clip)``."""

    mean: np.ndarray
    var: np.ndarray
    std_floor: float
    clip: float

    def __call__(self, raw: np.ndarray) -> np.ndarray:
        scale = _scale(self.var, self.std_floor)
        return np.clip((raw - self.mean) / scale, -self.clip, self.clip).astype(np.float32)

    def zero_variance_dims(self, threshold: float = 1e-3) -> list[int]:
        """Dimensions that never moved while the victim trained (the Meta-World pitfall)."""
        return [int(i) for i in np.flatnonzero(np.sqrt(self.var) < threshold)]

    def to_dict(self) -> dict[str, Any]:
        return {"mean": self.mean.tolist(), "var": self.var.tolist(), "std_floor": self.std_floor, "clip": self.clip}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "ObsNormalizer":
        return cls(
            np.asarray(d["mean"], dtype=np.float64),
            np.asarray(d["var"], dtype=np.float64),
            float(d["std_floor"]),
            float(d["clip"]),
        )

    @classmethod
    def from_vec_normalize(cls, vn: VecNormalize, std_floor: float) -> "ObsNormalizer":
        rms: RunningMeanStd = vn.obs_rms  # type: ignore[assignment]
        return cls(rms.mean.copy(), rms.var.copy(), std_floor, float(vn.clip_obs))


class FlooredVecNormalize(VecNormalize):
    """SB3's VecNormalize with the protocol's floor on the observation std."""

    def __init__(self, venv: VecEnv, std_floor: float, **kwargs: Any):
        self.std_floor = std_floor
        super().__init__(venv, **kwargs)

    def _normalize_obs(self, obs: np.ndarray, obs_rms: RunningMeanStd) -> np.ndarray:
        return np.clip((obs - obs_rms.mean) / _scale(obs_rms.var, self.std_floor), -self.clip_obs, self.clip_obs)

    def _unnormalize_obs(self, obs: np.ndarray, obs_rms: RunningMeanStd) -> np.ndarray:
        return obs * _scale(obs_rms.var, self.std_floor) + obs_rms.mean
