"""Attack ``random``: uniform noise in the ε-ball (no-box, no knowledge).

The simplest complete attack plugin — copy this file to start a new one.
"""

from __future__ import annotations

import numpy as np

from harness.attacks.base import Attack


class RandomAttack(Attack):
    def perturb(self, s: np.ndarray, victim, raw: np.ndarray) -> np.ndarray:
        return s + self.rng.uniform(-self.epsilon, self.epsilon, size=s.shape).astype(np.float32)
