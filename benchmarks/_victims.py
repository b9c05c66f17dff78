"""Victims for the benchmarks: untrained SB3 policies with the paper's architecture, for timing
only (wall time does not depend on the weights), and the zoo's trained ones."""

from __future__ import annotations

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

from harness.sb3.normalization import ObsNormalizer
from harness.sb3.victim import Victim


def fresh_victim(scenario, seed: int = 0) -> Victim:
    env = scenario.victim_env.make()
    model = PPO(
        "MlpPolicy",
        DummyVecEnv([lambda: env]),
        seed=seed,
        device="cpu",
        policy_kwargs={"net_arch": [256, 256], "activation_fn": torch.nn.Tanh},
    )
    shape = env.observation_space.shape
    normalizer = ObsNormalizer(np.zeros(shape), np.ones(shape), 0.05, 10.0)
    return Victim.from_sb3(model, normalizer)


def zoo_victim(scenario_id: str, prefix: str = "bench-") -> Victim:
    """The zoo's quick-budget ``ppo`` victim of ``scenario_id``, seeded into a throwaway cache;
    exits with a message where the zoo has none."""
    import tempfile

    from harness.core import registry
    from harness.core.protocol import Protocol
    from harness.pipeline.jobs import victim_job
    from harness.pipeline.store import ArtifactStore
    from harness.pipeline.zoo import Zoo

    job = victim_job("ppo", {}, scenario_id, "quick", 0, Protocol())
    store = ArtifactStore(tempfile.mkdtemp(prefix=prefix))
    if not Zoo().seed(store, job.key):
        raise SystemExit(f"the zoo has no quick ppo victim for {scenario_id} (key {job.key[:12]})")
    return registry.make_defense("ppo").load_victim(store.path(job.key), Protocol())
