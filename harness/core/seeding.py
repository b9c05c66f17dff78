"""The one place where randomness is seeded (python, numpy, torch; envs get derived seeds)."""

from __future__ import annotations

import hashlib
import random

import numpy as np


def seed_everything(seed: int) -> np.random.Generator:
    """Seed python, numpy and torch, pin torch to one thread; return a numpy Generator.

    One torch thread is both the fastest setting for small MLPs on 2 cores
    and what makes CPU training bit-for-bit repeatable.
    """
    import torch  # here, not at import: `bench --help` and the planner need no torch

    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    torch.set_num_threads(1)
    return np.random.default_rng(seed)


def derive_seed(seed: int, *parts: object) -> int:
    """A stable 31-bit seed for a named sub-stream (e.g. ``derive_seed(0, "attack", "random")``)."""
    text = "/".join([str(seed), *map(str, parts)])
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "little") & 0x7FFFFFFF
