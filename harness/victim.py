"""The victim: a fixed policy and the frozen normaliser it observes through.

Attacks perturb in the normaliser's output space (where ε is measured), so the victim here
takes *normalised* observations; :meth:`Victim.normalize` maps raw env observations there.
"""

from __future__ import annotations

from typing import Callable

import gymnasium as gym
import numpy as np
import torch

from harness.normalization import ObsNormalizer


class Victim:
    def __init__(self, observation_space: gym.Space, action_space: gym.Space,
                 normalizer: ObsNormalizer | Callable[[np.ndarray], np.ndarray] | None,
                 policy: torch.nn.Module | None = None,
                 act_fn: Callable[[np.ndarray], np.ndarray] | None = None,
                 deterministic: bool = True):
        if policy is None and act_fn is None:
            raise ValueError("a victim needs an SB3 policy or an act function")
        self.raw_observation_space = observation_space
        self.action_space = action_space
        self.normalizer = normalizer
        self.policy = policy
        self.deterministic = deterministic
        self._act_fn = act_fn
        if isinstance(normalizer, ObsNormalizer):
            shape = observation_space.shape
            self.observation_space = gym.spaces.Box(-normalizer.clip, normalizer.clip, shape, np.float32)
        else:
            self.observation_space = observation_space

    def normalize(self, raw: np.ndarray) -> np.ndarray:
        if self.normalizer is None:
            return np.asarray(raw, dtype=np.float32)
        return self.normalizer(raw)

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Batched actions on normalised observations."""
        if self._act_fn is not None:
            return np.asarray(self._act_fn(obs))
        actions, _ = self.policy.predict(obs, deterministic=self.deterministic)  # type: ignore[union-attr]
        return actions

    @classmethod
    def from_sb3(cls, model, normalizer: ObsNormalizer | None, deterministic: bool = True) -> "Victim":
        """From an SB3 algorithm (``PPO``, ...) or a bare SB3 policy."""
        policy = getattr(model, "policy", model)
        policy.set_training_mode(False)
        return cls(policy.observation_space, policy.action_space, normalizer, policy=policy,
                   deterministic=deterministic)


def action_params(policy, obs: torch.Tensor) -> torch.Tensor:
    """Differentiable mean of an SB3 actor-critic's Gaussian (Box actions), or its logits
    (Discrete actions), at normalised observations ``obs``."""
    features = policy.extract_features(obs, policy.pi_features_extractor)
    latent = policy.mlp_extractor.forward_actor(features)
    return policy.action_net(latent)
