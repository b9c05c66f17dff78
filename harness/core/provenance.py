"""What produced a result: harness commit, package versions, hardware."""

from __future__ import annotations

import os
import platform
import subprocess
from functools import lru_cache
from importlib import metadata
from pathlib import Path

PACKAGES = ("bench-harness", "torch", "stable-baselines3", "gymnasium", "numpy", "metaworld",
            "minigrid", "mujoco", "imitation")


@lru_cache(maxsize=None)
def harness_commit() -> str:
    """``git rev-parse HEAD`` of the harness checkout, ``+dirty`` when it has local edits."""
    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                                text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return commit + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


@lru_cache(maxsize=None)
def package_versions() -> dict[str, str]:
    out = {}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


@lru_cache(maxsize=None)
def hardware() -> dict[str, object]:
    import torch

    return {"platform": platform.platform(), "machine": platform.machine(),
            "python": platform.python_version(), "cpu_count": os.cpu_count(),
            "cuda": torch.cuda.is_available()}


def provenance() -> dict[str, object]:
    return {"harness_commit": harness_commit(), "packages": package_versions(), "hardware": hardware()}
