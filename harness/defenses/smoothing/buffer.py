"""A rollout buffer that knows each transition's timestep within its episode (TDRT's t)."""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch as th
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.type_aliases import RolloutBufferSamples


class TimedRolloutBufferSamples(NamedTuple):
    observations: th.Tensor
    actions: th.Tensor
    old_values: th.Tensor
    old_log_prob: th.Tensor
    advantages: th.Tensor
    returns: th.Tensor
    timesteps: th.Tensor


class TimestepRolloutBuffer(RolloutBuffer):
    """SB3's rollout buffer plus each transition's timestep within its episode.

    The timestep is derived from SB3's own episode-start flags (which follow the VecEnv's
    auto-resets, terminations and truncations alike), counted per env across rollouts.  It
    is returned with the samples and never enters the policy input.
    """

    def __init__(self, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self._episode_t = np.zeros(self.n_envs, dtype=np.int64)

    def reset(self) -> None:
        super().reset()
        self.timesteps = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)

    def add(self, obs, action, reward, episode_start, value, log_prob) -> None:
        self._episode_t = np.where(np.asarray(episode_start, bool), 0, self._episode_t + 1)
        self.timesteps[self.pos] = self._episode_t
        super().add(obs, action, reward, episode_start, value, log_prob)

    def get(self, batch_size: int | None = None):
        if not self.generator_ready:
            self.timesteps = self.swap_and_flatten(self.timesteps)
        yield from super().get(batch_size)

    def _get_samples(self, batch_inds: np.ndarray, env=None) -> TimedRolloutBufferSamples:  # type: ignore[override]
        base: RolloutBufferSamples = super()._get_samples(batch_inds, env)
        return TimedRolloutBufferSamples(*base, timesteps=self.to_torch(self.timesteps[batch_inds].flatten()))
