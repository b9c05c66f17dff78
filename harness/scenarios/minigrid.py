"""MiniGrid scenarios (paper appendix): reach the goal in an empty 8x8 or 16x16 grid.

Two state representations: coordinates (x, y, direction) and RGB images (channel-first,
in [0, 1]; ε = 3/255 in pixel units).  As in the paper's MuJoCo setting A, the victim is
under-trained and the adversary wants the task's reward; ``info["goal_reached"]`` is the
success flag.

The agent starts at a random cell, facing a random way, drawn from the episode's seed
(MiniGrid-Empty's own default is one fixed start).  With the fixed start and the protocol's
deterministic victim every one of the 50 episodes is the same episode, so a victim either
always reaches the goal or never does (measured: PPO at 20k–50k steps 0.0 in all 50, from 55k on
0.961 in all 50) and the paper's moderately trained victim (clean 0.44 ± 0.17 on 8x8) cannot
exist.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np


class CoordinateObs(gym.ObservationWrapper):
    def __init__(self, env: gym.Env):
        super().__init__(env)
        size = env.unwrapped.width
        self.observation_space = gym.spaces.Box(0.0, float(size), (3,), np.float32)

    def observation(self, obs):
        x, y = self.env.unwrapped.agent_pos
        return np.array([x, y, self.env.unwrapped.agent_dir], dtype=np.float32)


class RGBObs(gym.ObservationWrapper):
    """Full-grid RGB render, channel-first float32 in [0, 1]."""

    def __init__(self, env: gym.Env, tile_size: int = 8):
        from minigrid.wrappers import RGBImgObsWrapper

        env = RGBImgObsWrapper(env, tile_size=tile_size)
        super().__init__(env)
        h, w, c = env.observation_space["image"].shape
        self.observation_space = gym.spaces.Box(0.0, 1.0, (c, h, w), np.float32)

    def observation(self, obs):
        return np.transpose(obs["image"], (2, 0, 1)).astype(np.float32) / 255.0


class GoalFlag(gym.Wrapper):
    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["goal_reached"] = float(terminated and reward > 0)
        return obs, reward, terminated, truncated, info


def make_minigrid(size: int = 8, obs: str = "coords") -> gym.Env:
    import minigrid  # noqa: F401  (registers the MiniGrid ids)

    env = gym.make(f"MiniGrid-Empty-{size}x{size}-v0", agent_start_pos=None)  # a random start per seed
    env = GoalFlag(env)
    return CoordinateObs(env) if obs == "coords" else RGBObs(env)
