"""Attack ``random``: uniform noise in the ε-ball (no-box, no knowledge).

The simplest complete attack plugin — copy this file to start a new one.
"""

from __future__ import annotations

import numpy as np

from harness.attacks.base import Attack


class RandomAttack(Attack):
    def perturb(self, s: np.ndarray, victim, raw: np.ndarray) -> np.ndarray:
        # one draw per row from that episode's own stream: the noise of an episode is the same
        # whichever row, batch or machine runs it
        noise = np.stack([rng.uniform(-self.epsilon, self.epsilon, size=s.shape[1:]) for rng in self.episode_rngs])
        return s + noise.astype(np.float32)
