"""What produced a result: harness commit, package versions, hardware."""

from __future__ import annotations

import os
import platform
import subprocess
from functools import lru_cache
from importlib import metadata
from pathlib import Path

PACKAGES = (
    "bench-harness",
    "torch",
    "stable-baselines3",
    "gymnasium",
    "numpy",
    "metaworld",
    "minigrid",
    "mujoco",
    "imitation",
)


@lru_cache(maxsize=None)
def harness_commit() -> str:
    """``git rev-parse HEAD`` of the harness checkout, ``+dirty`` when it has local edits."""
    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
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


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; ``platform.processor()`` elsewhere)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


@lru_cache(maxsize=None)
def hardware() -> dict[str, object]:
    """The machine, with what decides how its floats round: the CPU and the vector instructions
    torch's kernels use on it (``cpu_capability``: e.g. AVX2, AVX512).  A cell's records are
    bit-identical at the evaluator's fixed width on one machine under any executor or worker count;
    on another CPU the forward pass may take other kernels and round differently (seen: the same
    batches of 3 and 6 rows agreed on one CPU and not on an AVX2 AMD EPYC), so two records of one key
    that differ in their last digits name different CPUs here."""
    import torch

    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "cpu": cpu_model(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "cuda": torch.cuda.is_available(),
    }


def provenance() -> dict[str, object]:
    return {"harness_commit": harness_commit(), "packages": package_versions(), "hardware": hardware()}
