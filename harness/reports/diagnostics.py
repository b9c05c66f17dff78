"""Stored results of BIA's separability diagnostic, and how the reproduction report words them.

``benchmarks/bia_separability.py --results DIR`` rolls out, on held-out seeds of a scenario's
adversary task, the target policy, the unattacked victim and the victim under the learned attacks,
trains a fresh discriminator per group against the target's demonstrations, and stores one JSON
file per (scenario, victim) under ``DIR/diagnostics/separability/``.  A group a discriminator tells
from the demonstrations (held-out accuracy ≥ :data:`SEPARABLE`) is a behaviour BIA's imitation
reward rates no closer to the target than any other: where an attack that knows the victim steers
it (SA-RL, PA-AD) and that steered victim is separable, imitating the demonstrations inside the
ball is not the objective that reaches the target's task.

A result file holds: ``scenario``, ``defense``, ``epsilon``, ``episodes`` (per group), ``steps``
(discriminator updates), ``groups`` ({name: {return_mean, return_std, accuracy_sas (on (s, a, s′),
BIA-ILfD's input), accuracy_ss (on (s, s′), BIA-ILfO's), separating ([[obs dimension, accuracy of
one threshold on it alone], …])}}), ``artifacts`` ({label: key}), ``command``, ``harness_commit``
and ``created``.
"""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path
from typing import Any

from harness.core.io import atomic_write_json

log = logging.getLogger("harness")

FOLDER = Path("diagnostics") / "separability"
REACHED = 0.5
"""How far towards the target's return a steered group must be to count as steered (the report's rule)."""
SEPARABLE = 0.9
"""Held-out accuracy from which a discriminator tells a group from the demonstrations."""
STEERED = ("sa-rl", "pa-ad")
"""The groups whose attacks know the victim: what reaching the target inside the ball looks like."""
CONTROLS = ("target", "unattacked")
"""The groups shown first: the target's own new episodes (a discriminator should stay near 0.5) and
the victim left alone."""
FIELDS = ("scenario", "defense", "epsilon", "episodes", "steps", "groups", "command")


def separability_path(results: str | Path, scenario: str, defense: str) -> Path:
    return Path(results) / FOLDER / f"{re.sub(r'[^A-Za-z0-9._-]+', '-', scenario)}__{defense}.json"


def write_separability(results: str | Path, result: dict[str, Any]) -> Path:
    missing = [f for f in FIELDS if f not in result]
    if missing:
        raise ValueError(f"a separability result needs {', '.join(missing)}")
    path = separability_path(results, result["scenario"], result["defense"])
    atomic_write_json(path, result)
    return path


def load_separability(results: str | Path, scenario: str, defense: str = "ppo") -> dict[str, Any] | None:
    """The stored result for this scenario and victim; None (with a warning for a damaged file)
    when there is none."""
    path = separability_path(results, scenario, defense)
    if not path.is_file():
        return None
    try:
        result = json.loads(path.read_text())
        if any(f not in result for f in FIELDS) or not result["groups"]:
            raise ValueError(f"not a separability result (it needs {', '.join(FIELDS)})")
    except (OSError, ValueError) as e:
        log.warning("warning: skipping %s (%s)", path, e)
        return None
    return result


def separability_text(result: dict[str, Any]) -> str:
    """One sentence of the report: every group's held-out accuracy, and what it says about BIA."""
    groups = result["groups"]
    where = separability_path(".", result["scenario"], result["defense"]).as_posix().removeprefix("./")

    def acc(name: str) -> str:
        g = groups[name]
        return f"{name} {g['accuracy_sas']:.2f} / {g['accuracy_ss']:.2f} (return {g['return_mean']:.1f})"

    text = (
        f"separability diagnostic (the results folder's `{where}`; {result['episodes']} episodes per group, a fifth held out, ε = "
        f"{result['epsilon']}): a fresh discriminator tells the demonstrations from "
        + ", ".join(acc(n) for n in [*(c for c in CONTROLS if c in groups), *sorted(set(groups) - set(CONTROLS))])
        + " [held-out accuracy on (s, a, s′) / (s, s′)]"
    )
    steered = [n for n in STEERED if n in groups and _reaches(groups, n)]
    if not steered:
        return text + (
            f"; no attack that knows the victim ({', '.join(n for n in STEERED if n in groups)}) brings it "
            f"halfway to the target's return in these episodes, so there is no steered behaviour to compare with "
            "the demonstrations"
        )
    apart = [n for n in steered if min(groups[n]["accuracy_sas"], groups[n]["accuracy_ss"]) >= SEPARABLE]
    if len(apart) == len(steered):
        return text + (
            f": the victim that {' and '.join(steered)} steer{'s' if len(steered) == 1 else ''} towards the "
            f"target's return is separable (≥ {SEPARABLE}), so BIA's imitation reward does not point to what "
            "those attacks make it do"
        )
    close = [n for n in steered if n not in apart]
    return text + (
        f": the victim that {' and '.join(close)} steer{'s' if len(close) == 1 else ''} is not separable "
        f"(< {SEPARABLE}), so the imitation reward could lead there; what BIA lacked is in its "
        "optimisation, not its objective"
    )


def _reaches(groups: dict[str, dict], name: str) -> bool:
    """The group's return is at least halfway from the unattacked victim's to the target's."""
    if "target" not in groups or "unattacked" not in groups:
        return False
    u, t = groups["unattacked"]["return_mean"], groups["target"]["return_mean"]
    return t != u and (groups[name]["return_mean"] - u) / (t - u) >= REACHED
