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

import types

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


FRAME_CACHE_BYTES = 64 * 2**20
"""The most bytes of rendered frames one process keeps (:class:`RGBObs`)."""


class _Frames:
    """Rendered frames by what they depend on, up to :data:`FRAME_CACHE_BYTES` per process."""

    def __init__(self):
        self.frames: dict[tuple, np.ndarray] = {}
        self.nbytes = 0

    def get(self, key: tuple, render) -> np.ndarray:
        frame = self.frames.get(key)
        if frame is None:
            frame = render()
            if self.nbytes + frame.nbytes <= FRAME_CACHE_BYTES:
                self.frames[key] = frame
                self.nbytes += frame.nbytes
        return frame


FRAMES = _Frames()


class RGBObs(gym.ObservationWrapper):
    """Full-grid RGB render (the frame of MiniGrid's ``RGBImgObsWrapper``: the whole grid, the
    agent's view highlighted), channel-first float32 in [0, 1].

    Rendering that frame is most of a MiniGrid step (about 70%: a Python loop over the cells,
    and the agent's view computed again for the highlight), yet it is a function of the grid's
    contents, the agent's position, direction and load alone — an empty 8x8 grid has 144
    frames.  So each is rendered once per process and kept (:data:`FRAMES`), keyed by those (the
    grid by its size and encoding: every cell's type, colour and state) and by the render's own
    settings: the same pixels (tests/test_scenarios.py compares them with MiniGrid's wrapper)."""

    def __init__(self, env: gym.Env, tile_size: int = 8):
        super().__init__(env)
        base = env.unwrapped
        self.tile_size = tile_size
        self.observation_space = gym.spaces.Box(
            0.0, 1.0, (3, base.height * tile_size, base.width * tile_size), np.float32
        )
        # what a frame depends on that stays fixed for this env: the render's settings, the grid's shape
        self._settings = (
            type(base).__qualname__,
            tile_size,
            base.highlight,
            base.agent_view_size,
            base.see_through_walls,
            base.width,
            base.height,
        )

    def _render(self) -> np.ndarray:
        base = self.env.unwrapped
        rgb = base.get_frame(highlight=base.highlight, tile_size=self.tile_size)
        return np.ascontiguousarray(np.transpose(rgb, (2, 0, 1)))  # kept as uint8: a quarter of float32's bytes

    def observation(self, obs):
        base = self.env.unwrapped
        key = (
            self._settings,
            base.grid.encode().tobytes(),
            tuple(int(v) for v in base.agent_pos),
            int(base.agent_dir),
            None if base.carrying is None else tuple(base.carrying.encode()),
        )
        return FRAMES.get(key, self._render).astype(np.float32) / 255.0


class GoalFlag(gym.Wrapper):
    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["goal_reached"] = float(terminated and reward > 0)
        return obs, reward, terminated, truncated, info


def _skip_partial_view(env: gym.Env) -> None:
    """MiniGrid builds the agent's 7x7 egocentric view for every observation it returns (its
    ``gen_obs``: the grid sliced, rotated and encoded in Python — 60% of a step once the RGB
    frames are kept), and both state representations here throw it away: coordinates read the
    agent's position and direction, images render the whole grid.  This env's ``gen_obs`` returns
    a blank view instead (same space); nothing else in MiniGrid reads it, and the observations,
    rewards and ends of every step are unchanged (tests/test_scenarios.py)."""
    base = env.unwrapped
    base.gen_obs = types.MethodType(_blank_view, base)  # bound to the env: a deep copy binds to its copy


def _blank_view(self) -> dict:
    space = self.observation_space["image"]
    return {"image": np.zeros(space.shape, space.dtype), "direction": self.agent_dir, "mission": self.mission}


def make_minigrid(size: int = 8, obs: str = "coords") -> gym.Env:
    import minigrid  # noqa: F401  (registers the MiniGrid ids)

    env = gym.make(f"MiniGrid-Empty-{size}x{size}-v0", agent_start_pos=None)  # a random start per seed
    _skip_partial_view(env)
    env = GoalFlag(env)
    return CoordinateObs(env) if obs == "coords" else RGBObs(env)
