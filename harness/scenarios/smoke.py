"""A small, fast scenario with the structure of a Meta-World pair (for tests and demos).

``PointReach``: a point in the plane moves by its action; the victim's task is to reach the
left goal, the adversary's task the right goal.  Same code paths as the real scenarios
(normaliser, vectorised evaluation, success flag), at a cost of milliseconds per episode.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

GOALS = {"left": (-0.6, 0.0), "right": (0.6, 0.0)}


class PointReach(gym.Env):
    """Observation (x, y); action a velocity in [-1, 1]²; reward −distance to the goal.

    ``info["success"]`` is 1.0 once the point is within 0.1 of the goal.  Episodes last 40
    steps (truncation), like Meta-World's fixed horizon.
    """

    metadata = {"render_modes": []}

    def __init__(self, goal: str = "left", max_steps: int = 40, step_size: float = 0.05):
        self.goal = np.asarray(GOALS[goal], dtype=np.float32)
        self.max_steps = max_steps
        self.step_size = step_size
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._pos = np.zeros(2, np.float32)
        self._t = 0

    def reset(self, *, seed: int | None = None, options=None):
        super().reset(seed=seed)
        self._pos = self.np_random.uniform(-0.1, 0.1, size=2).astype(np.float32)
        self._t = 0
        return self._pos.copy(), {}

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0)
        self._pos = np.clip(self._pos + self.step_size * a, -1.0, 1.0).astype(np.float32)
        self._t += 1
        dist = float(np.linalg.norm(self._pos - self.goal))
        info = {"success": float(dist < 0.1)}
        return self._pos.copy(), -dist, False, self._t >= self.max_steps, info


def make_point_reach(goal: str = "left") -> gym.Env:
    return PointReach(goal=goal)
