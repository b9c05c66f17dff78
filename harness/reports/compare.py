"""Judge a re-run against a reference: the same cells (same keys) from two results folders.

On one machine the same artifacts and seeds give bit-identical episode returns (serial or local
executor).  Across machines they need not (``python benchmarks/cross_machine.py`` looks for the
code paths where a difference can enter), so a cell is judged at three levels: *identical* (every
episode return equal), *agrees within tolerance* (its mean within :data:`REPRODUCTION_RTOL` of
the reference's, relative), or *differs*.  docs/reproducibility.md gives the figures the
tolerance comes from.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

REPRODUCTION_RTOL = 3e-3
"""Relative tolerance on a cell's mean return between machines: twice the largest difference seen
between two machines on the same artifacts and seeds (a paper-budget PA-AD cell, 2786.4 vs 2790.7,
1.5e-3; docs/reproducibility.md)."""


@dataclasses.dataclass(frozen=True)
class Comparison:
    key: str
    label: str
    reference: float
    rerun: float
    episodes_differing: int
    episodes: int
    verdict: str  # "identical" | "agrees within tolerance" | "differs"

    def line(self) -> str:
        rel = abs(self.rerun - self.reference) / max(abs(self.reference), 1e-9)
        return (
            f"{self.verdict:<24} {self.label}: {self.reference:.2f} -> {self.rerun:.2f} "
            f"(|Δ|/|mean| {rel:.1e}; {self.episodes_differing} of {self.episodes} episodes differ)"
        )


def _newest(results: str | Path) -> dict[str, dict[str, Any]]:
    from harness.results import iter_records

    out: dict[str, dict[str, Any]] = {}
    for record in iter_records(results):
        if record["key"] not in out or record["created"] > out[record["key"]]["created"]:
            out[record["key"]] = record
    return out


def _label(record: dict[str, Any]) -> str:
    what = record.get("attack") or record["kind"]
    return f"{record['scenario']} {record['variant']} × {what} (seed {record['seeds']['train']})"


def compare(reference: str | Path, rerun: str | Path, rtol: float = REPRODUCTION_RTOL) -> list[Comparison]:
    """One :class:`Comparison` per cell present in both folders (matched by key), in key order."""
    ref, new = _newest(reference), _newest(rerun)
    out = []
    for key in sorted(ref.keys() & new.keys()):
        a = [e["return"] for e in ref[key]["episodes"]]
        b = [e["return"] for e in new[key]["episodes"]]
        ma, mb = ref[key]["metrics"]["reward_mean"], new[key]["metrics"]["reward_mean"]
        differing = sum(x != y for x, y in zip(a, b)) + abs(len(a) - len(b))
        if differing == 0:
            verdict = "identical"
        elif len(a) == len(b) and abs(mb - ma) <= rtol * max(abs(ma), 1e-9):
            verdict = "agrees within tolerance"
        else:
            verdict = "differs"
        out.append(Comparison(key, _label(ref[key]), ma, mb, differing, len(a), verdict))
    return out
