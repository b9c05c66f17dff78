"""The M̂ reduction (paper Theorem 1): an environment whose action is the falsified state.

Given the adversary's task env and the fixed victim π, M̂ has the same states s; its action
a ∈ [-1, 1]^d is mapped to ŝ = s + ε·a in the victim's normalised observation space (then
projected into the ball by the harness's :func:`harness.core.threat.project`); the victim acts on
ŝ and the real env steps with the victim's action.  Its dynamics therefore contain the
victim, and any RL or imitation algorithm can train an adversary on it with black-box access
only.  This is the one place where the reduction lives: SA-RL trains PPO on it with the
adversary task's reward, PA-AD's director and BIA's GAIL generator train on it too.

M̂ observations are the *normalised* true states (what the adversary perturbs).  The
victim's action (not for no-box adversaries) and the applied ŝ are reported in ``info``
(``"victim_action"``, ``"s_hat"``).
"""

from __future__ import annotations

from typing import Callable

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from harness.core.threat import BallStats, project

RewardFn = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""reward(s, victim_action, s_next, env_reward) -> reward, batched over envs (all raw)."""


class MHatVecEnv(VecEnvWrapper):
    """Wrap a VecEnv of the adversary's task (raw observations, victim actions) as M̂."""

    def __init__(
        self,
        venv: VecEnv,
        victim_act: Callable[[np.ndarray], np.ndarray],
        normalize: Callable[[np.ndarray], np.ndarray],
        epsilon: float,
        reward_fn: RewardFn | None = None,
        pixel_range: tuple[float, float] | None = None,
        report_victim_actions: bool = True,
    ):
        obs_space = venv.observation_space
        shape = obs_space.shape
        assert shape is not None
        bound = np.inf if pixel_range is None else pixel_range[1]
        observation_space = gym.spaces.Box(-bound if pixel_range is None else pixel_range[0], bound, shape, np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (int(np.prod(shape)),), np.float32)
        super().__init__(venv, observation_space=observation_space, action_space=action_space)
        self.victim_act, self.normalize, self.epsilon = victim_act, normalize, epsilon
        self.reward_fn = reward_fn
        self.pixel_range = pixel_range
        self.report_victim_actions = report_victim_actions  # False for no-box adversaries
        self.ball = BallStats()
        self._raw: np.ndarray | None = None
        self._s: np.ndarray | None = None
        self._pending: tuple[np.ndarray, np.ndarray] | None = None

    @classmethod
    def for_scenario(cls, venv: VecEnv, scenario, victim_act, normalize, epsilon: float, **kwargs) -> "MHatVecEnv":
        """M̂ over ``venv`` for a scenario: image scenarios keep ŝ in the [0, 1] pixel range."""
        return cls(
            venv, victim_act, normalize, epsilon, pixel_range=(0.0, 1.0) if scenario.image_obs else None, **kwargs
        )

    @property
    def states(self) -> np.ndarray:
        """The current true states s (victim-normalised), the centre of each env's ball."""
        if self._s is None:
            raise RuntimeError("M̂ has no current state before reset()")
        return self._s

    def reset(self) -> np.ndarray:
        self._raw = self.venv.reset()
        self._s = self.normalize(self._raw)
        return self._s

    def falsify(self, actions: np.ndarray) -> np.ndarray:
        """ŝ for the current states, from M̂ actions in [-1, 1]^d."""
        assert self._s is not None
        a = np.clip(np.asarray(actions, dtype=np.float32).reshape(self._s.shape), -1.0, 1.0)
        low, high = self.pixel_range or (None, None)
        return project(self._s, self._s + self.epsilon * a, self.epsilon, self.ball, low, high)

    def step_async(self, actions: np.ndarray) -> None:
        s_hat = self.falsify(actions)
        victim_action = self.victim_act(s_hat)
        self._pending = (s_hat, victim_action)
        self.venv.step_async(victim_action)

    def step_wait(self):
        assert self._pending is not None and self._raw is not None
        s_hat, victim_action = self._pending
        raw_next, reward, done, infos = self.venv.step_wait()
        if self.reward_fn is not None:
            # for envs that ended, SB3 puts the real last observation in info
            true_next = raw_next.copy()
            for i, info in enumerate(infos):
                if done[i] and "terminal_observation" in info:
                    true_next[i] = info["terminal_observation"]
            reward = self.reward_fn(self._raw, victim_action, true_next, reward)
        for i, info in enumerate(infos):
            if self.report_victim_actions:
                info["victim_action"] = victim_action[i]
            info["s_hat"] = s_hat[i]
            if done[i] and "terminal_observation" in info:
                info["terminal_observation"] = self.normalize(info["terminal_observation"][None])[0]
        self._raw = raw_next
        self._s = self.normalize(raw_next)
        return self._s, reward, done, infos
