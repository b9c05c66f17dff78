"""MiniGrid's states as MiniGrid computes them and as the scenarios do, measured in one run.

A profile of ``minigrid/empty-8x8-rgb`` (pyinstrument, random steps) put 70% of an env step in
MiniGrid's full-grid render (``get_full_render``: a Python loop over the cells, plus the agent's
view computed again for the highlight) and most of the rest in the egocentric 7x7 view that
every MiniGrid observation carries and both state representations discard.  The scenarios
(:mod:`harness.scenarios.minigrid`) skip that view and render each RGB frame once per process.
For the same steps and seed this prints, in CPU seconds of this process (so a loaded machine
skews the ratio less than wall time would):
  env:      random actions stepped through MiniGrid's own env and ``RGBImgObsWrapper`` (before)
            and through the scenario's env (after, from an empty frame cache); the same for
            coordinate states;
  training: SB3 PPO with the ``minigrid-image`` recipe of ``ppo.toml`` (CnnPolicy, 8 envs in
            the training process) on each;
each the best of ``--repeat`` alternating runs, their ratios, and whether the observations and
the trained policies are identical (they must be).

    python benchmarks/minigrid_states.py [--size 8] [--env-steps 3000] [--train-steps 4096]
"""

from __future__ import annotations

import argparse
import hashlib
import time

import gymnasium as gym
import numpy as np


class _MiniGridRGB(gym.ObservationWrapper):
    """The harness's RGB states as they were: MiniGrid's wrapper renders every step."""

    def __init__(self, size: int):
        from minigrid.wrappers import RGBImgObsWrapper

        from harness.scenarios.minigrid import GoalFlag

        env = RGBImgObsWrapper(GoalFlag(gym.make(f"MiniGrid-Empty-{size}x{size}-v0", agent_start_pos=None)))
        super().__init__(env)
        h, w, c = env.observation_space["image"].shape
        self.observation_space = gym.spaces.Box(0.0, 1.0, (c, h, w), np.float32)

    def observation(self, obs):
        return np.transpose(obs["image"], (2, 0, 1)).astype(np.float32) / 255.0


def _minigrid_coords(size: int) -> gym.Env:
    """The coordinate states as they were: on MiniGrid's env, which builds its egocentric view."""
    from harness.scenarios.minigrid import CoordinateObs, GoalFlag

    return CoordinateObs(GoalFlag(gym.make(f"MiniGrid-Empty-{size}x{size}-v0", agent_start_pos=None)))


def _scenario(size: int, states: str = "rgb") -> gym.Env:
    from harness.scenarios.minigrid import make_minigrid

    return make_minigrid(size, states)


def _step(make, steps: int) -> tuple[float, list[str]]:
    """CPU steps/s of ``steps`` random steps (resets included), and a digest of every observation."""
    env = make()
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    digests, seed, cpu = [], 1, 0.0
    for _ in range(steps):
        action = int(rng.integers(3))
        start = time.process_time()
        obs, _, term, trunc, _ = env.step(action)
        if term or trunc:
            env.reset(seed=seed)
            seed += 1
        cpu += time.process_time() - start
        digests.append(hashlib.sha1(np.ascontiguousarray(obs).tobytes()).hexdigest())
    return steps / cpu, digests


def _train(make, steps: int) -> tuple[float, str]:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from harness.sb3.build import ppo_hyperparameters, ppo_kwargs
    from harness.sb3.victim import parameter_digest

    torch.set_num_threads(1)  # as every harness job
    hp = ppo_hyperparameters("minigrid-image")
    venv = DummyVecEnv([make] * hp["n_envs"])
    venv.seed(0)
    model = PPO(**ppo_kwargs(hp, venv, 0))
    start = time.process_time()
    model.learn(steps)
    rate = steps / (time.process_time() - start)
    venv.close()
    return rate, parameter_digest(model)


def main() -> None:
    import harness  # noqa: F401
    from harness.scenarios import minigrid as mg

    p = argparse.ArgumentParser()
    p.add_argument("--size", type=int, default=8)
    p.add_argument("--env-steps", type=int, default=3000)
    p.add_argument("--train-steps", type=int, default=4096)
    p.add_argument("--repeat", type=int, default=2, help="alternating runs of each variant; the best counts")
    args = p.parse_args()
    variants = {"MiniGrid's": lambda: _MiniGridRGB(args.size), "the scenario's": lambda: _scenario(args.size)}
    env: dict[str, tuple[float, list[str]]] = {}
    train: dict[str, tuple[float, str]] = {}
    for _ in range(args.repeat):  # alternating, best of each: the machine's drift hits both alike
        for name, make in variants.items():
            mg.FRAMES = mg._Frames()  # each measurement starts from an empty cache
            rate, digests = _step(make, args.env_steps)
            env[name] = max(env.get(name, (0.0, digests)), (rate, digests))
            mg.FRAMES = mg._Frames()
            train[name] = max(train.get(name, (0.0, "")), _train(make, args.train_steps))
    coords = {
        name: max(_step(make, args.env_steps) for _ in range(args.repeat))
        for name, make in [
            ("before", lambda: _minigrid_coords(args.size)),
            ("after", lambda: _scenario(args.size, "coords")),
        ]
    }
    before, after = variants
    print(f"minigrid/empty-{args.size}x{args.size}-rgb, CPU time of this process")
    print(
        f"env stepping ({args.env_steps} random steps): {env[before][0]:7.0f} -> {env[after][0]:7.0f} steps/s "
        f"= {env[after][0] / env[before][0]:.2f}x; same observations: "
        f"{env[before][1] == env[after][1]}"
    )
    print(
        f"PPO training ({args.train_steps} steps, CnnPolicy): {train[before][0]:7.0f} -> {train[after][0]:7.0f} "
        f"steps/s = {train[after][0] / train[before][0]:.2f}x; same policy: {train[before][1] == train[after][1]}"
    )
    print(
        f"coordinate states, env stepping: {coords['before'][0]:7.0f} -> {coords['after'][0]:7.0f} steps/s = "
        f"{coords['after'][0] / coords['before'][0]:.2f}x; same observations: {coords['before'][1] == coords['after'][1]}"
    )
    print(f"frames kept: {len(mg.FRAMES.frames)} ({mg.FRAMES.nbytes / 2**20:.1f} MB)")
    if not (
        env[before][1] == env[after][1]
        and train[before][1] == train[after][1]
        and coords["before"][1] == coords["after"][1]
    ):
        raise SystemExit(1)


if __name__ == "__main__":
    main()
