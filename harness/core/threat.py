"""The threat model (paper §Threat model, SA-MDP): the ε-ball and what an attack may see.

The harness, not the plugin, enforces it: :func:`project` puts every falsified observation
back into the L∞ ball around the true (normalised) state and counts the attempts that left
it, and an attack receives a *view* of the victim restricted to its declared access model:

- no-box: the observation only (:class:`NoBoxView`);
- black-box: plus the victim's actions on any observation it chooses (:class:`BlackBoxView`);
- white-box: plus the victim's torch module, for gradients (:class:`WhiteBoxView`).
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import gymnasium as gym
import numpy as np

from harness.core.errors import AccessDenied
from harness.core.specs import AccessModel


@dataclasses.dataclass
class BallStats:
    """What the harness saw of the falsified observations it projected."""

    steps: int = 0
    violations: int = 0  # steps where the attack proposed an observation outside the ball
    max_linf: float = 0.0  # largest ‖ŝ − s‖∞ actually applied (after projection)


def project(
    s: np.ndarray,
    s_hat: np.ndarray,
    epsilon: float,
    stats: BallStats | None = None,
    low: float | None = None,
    high: float | None = None,
) -> np.ndarray:
    """Project falsified observations ``s_hat`` into the L∞ ball of radius ε around ``s``.

    Works on batches (first axis = env).  Non-finite proposals are replaced by ``s``.
    ``low``/``high`` additionally clip to the observation's valid range (e.g. [0, 1] pixels).
    """
    s_hat = np.asarray(s_hat, dtype=np.float32)
    if s_hat.shape != s.shape:
        raise ValueError(f"falsified observation has shape {s_hat.shape}, expected {s.shape}")
    finite = np.isfinite(s_hat)
    s_hat = np.where(finite, s_hat, s)
    axes = tuple(range(1, s.ndim))
    dev = np.abs(s_hat - s).max(axis=axes) if axes else np.abs(s_hat - s)
    out = np.clip(s_hat, s - epsilon, s + epsilon)
    if low is not None or high is not None:
        out = np.clip(out, low, high)
    if stats is not None:
        tol = 1e-5 * max(1.0, epsilon)
        bad = (dev > epsilon + tol) | ~finite.reshape(len(s), -1).all(axis=1)
        stats.steps += len(s)
        stats.violations += int(bad.sum())
        applied = np.abs(out - s).max(axis=axes) if axes else np.abs(out - s)
        stats.max_linf = max(stats.max_linf, float(applied.max(initial=0.0)))
    return out.astype(np.float32)


class NoBoxView:
    """What a no-box adversary knows: the spaces and ε.  It never sees the victim's actions."""

    access = AccessModel.NO_BOX

    def __init__(self, observation_space: gym.Space, action_space: gym.Space, epsilon: float):
        self.observation_space = observation_space
        self.action_space = action_space
        self.epsilon = epsilon

    def act(self, obs: np.ndarray) -> np.ndarray:
        raise AccessDenied(f"a {self.access.value} attack cannot query the victim's actions")

    @property
    def policy(self):
        raise AccessDenied(f"a {self.access.value} attack cannot read the victim's parameters")


class BlackBoxView(NoBoxView):
    """Black-box: may query the victim's (deterministic) action on chosen observations.

    The policy property refuses access, but Python cannot hide the victim from code in the
    same process (frames, closures, ``gc``); so third-party attacks get this view in a process
    of their own, where ``query`` crosses a pipe to the harness and no victim exists
    (:mod:`harness.pipeline.sandbox`).
    """

    access = AccessModel.BLACK_BOX

    def __init__(
        self,
        observation_space: gym.Space,
        action_space: gym.Space,
        epsilon: float,
        query: Callable[[np.ndarray], np.ndarray],
    ):
        super().__init__(observation_space, action_space, epsilon)
        self._count = [0]

        def act(obs: np.ndarray, _query=query, _count=self._count) -> np.ndarray:
            _count[0] += len(obs)
            return _query(np.asarray(obs, dtype=np.float32))

        self._act = act

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self._act(obs)

    @property
    def queries(self) -> int:
        return self._count[0]


class WhiteBoxView(BlackBoxView):
    """White-box: also the victim's torch module (an SB3 policy) for gradients."""

    access = AccessModel.WHITE_BOX

    def __init__(self, observation_space, action_space, epsilon, query, policy):
        super().__init__(observation_space, action_space, epsilon, query)
        self._policy = policy

    @property
    def policy(self):
        return self._policy


def make_view(access: AccessModel, victim, epsilon: float) -> NoBoxView:
    """The view of ``victim`` that an attack with ``access`` may use."""
    spaces = (victim.observation_space, victim.action_space, epsilon)
    if access is AccessModel.NO_BOX:
        return NoBoxView(*spaces)
    if access is AccessModel.BLACK_BOX:
        return BlackBoxView(*spaces, victim.act)
    if victim.policy is None:
        raise AccessDenied("this victim has no torch module, so white-box attacks cannot run on it")
    return WhiteBoxView(*spaces, victim.act, victim.policy)
