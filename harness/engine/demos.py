"""Demonstrations for imitation attacks: episodes of the target policy in the adversary's task.

Stored in an artifact as ``demos.npz`` (one array of observations and one of actions per
episode, plus termination flags) and loaded as ``imitation.data.types.Trajectory`` objects.
imitation's own serialisation needs the HuggingFace ``datasets`` package, which imitation
1.0.1 installed with ``--no-deps`` does not bring, hence this small format.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from harness.core.errors import ConfigError
from harness.core.specs import EnvRef


def collect_demos(target, env_ref: EnvRef, episodes: int, seed: int, out: Path) -> dict[str, Any]:
    """Roll out the target policy (deterministic) for ``episodes`` episodes, seeds seed+i."""
    env = env_ref.make()
    arrays: dict[str, np.ndarray] = {}
    returns, terminal = [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        observations, actions, total, done, term = [obs], [], 0.0, False, False
        while not done:
            action = target.act(target.normalize(np.asarray(obs)[None]))[0]
            obs, reward, term, trunc, _ = env.step(action)
            observations.append(obs)
            actions.append(action)
            total += float(reward)
            done = term or trunc
        arrays[f"obs_{i}"] = np.asarray(observations, dtype=np.float32)
        arrays[f"acts_{i}"] = np.asarray(actions)
        returns.append(total)
        terminal.append(bool(term))
    np.savez_compressed(out / "demos.npz", terminal=np.asarray(terminal), **arrays)
    env.close()
    return {
        "episodes": episodes,
        "seeds": [seed + i for i in range(episodes)],
        "return_mean": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
    }


def load_demos(folder: Path, episodes: int | None = None) -> list:
    """The first ``episodes`` demonstrations as imitation Trajectories (raw observations)."""
    from imitation.data.types import Trajectory

    with np.load(folder / "demos.npz") as data:
        n = len(data["terminal"]) if episodes is None else episodes
        if n > len(data["terminal"]):
            raise ConfigError(f"asked for {n} demonstrations, the artifact holds {len(data['terminal'])}")
        return [
            Trajectory(obs=data[f"obs_{i}"], acts=data[f"acts_{i}"], infos=None, terminal=bool(data["terminal"][i]))
            for i in range(n)
        ]
