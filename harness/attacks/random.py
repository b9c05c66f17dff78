"""``random``: uniform noise in the ε-ball. A complete plugin: copy it, change the id and perturb."""

from __future__ import annotations

import numpy as np

from harness.attacks.base import Attack
from harness.core.registry import attack

DESCRIPTION = "uniform noise in the ε-ball (the paper's random baseline)"


@attack("random", access="no-box", knowledge="none", version="2", description=DESCRIPTION)  # 2: per-episode noise
class RandomAttack(Attack):
    def perturb(self, s: np.ndarray, victim, raw: np.ndarray) -> np.ndarray:
        # one draw per row from that episode's own stream: the same noise whichever row or batch runs it
        noise = np.stack([rng.uniform(-self.epsilon, self.epsilon, size=s.shape[1:]) for rng in self.episode_rngs])
        return s + noise.astype(np.float32)
