"""Where a cell's episode returns can differ between machines, measured on one machine.

The same zoo artifacts and seeds give bit-identical returns on one machine (serial or local
executor). Across machines they need not: the victim's and the adversary's torch forward passes
run kernels chosen at run time for the CPU's vector units (ATen's CPU capability: AVX-512, AVX2
or none), whose floating-point reductions are ordered differently; MuJoCo and NumPy's own code
are the same compiled wheels everywhere. This script evaluates one cell from the zoo under each
code path another machine's CPU would select, emulated on this one: ATen's kernels
(``ATEN_CPU_CAPABILITY``), MKL's (``MKL_ENABLE_INSTRUCTIONS``, and ``MKL_CBWR=COMPATIBLE`` for
its reproducible mode), oneDNN's (``ONEDNN_MAX_CPU_ISA``) and OpenBLAS's (``OPENBLAS_CORETYPE``),
and prints how far the cell's mean and its episodes move.

    python benchmarks/cross_machine.py [--scenario metaworld/window-close] [--attack pa-ad]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np


VARIANTS = {
    "this CPU": {},
    "ATen avx2": {"ATEN_CPU_CAPABILITY": "avx2"},
    "ATen default": {"ATEN_CPU_CAPABILITY": "default"},
    "MKL AVX2": {"MKL_ENABLE_INSTRUCTIONS": "AVX2"},
    "MKL SSE4_2": {"MKL_ENABLE_INSTRUCTIONS": "SSE4_2"},
    "MKL CBWR": {"MKL_CBWR": "COMPATIBLE"},
    "oneDNN AVX2": {"ONEDNN_MAX_CPU_ISA": "AVX2"},
    "OpenBLAS Haswell": {"OPENBLAS_CORETYPE": "Haswell"},
}


def evaluate(variant: str, scenario: str, attack: str, folder: Path) -> dict[str, np.ndarray]:
    out = folder / variant.replace(" ", "-")
    env = {**os.environ, **VARIANTS[variant], "BENCH_PROGRESS": "0"}
    args = ["run", "--defense", "ppo", "--attacks", attack, "--scenarios", scenario, "--reference", "none"]
    args += ["--executor", "serial", "--no-progress", "--cache", str(folder / "cache"), "--results", str(out)]
    subprocess.run([sys.executable, "-m", "harness.cli", *args], check=True, env=env, capture_output=True)
    cells = {}
    for path in (out / "records").glob("*.json"):
        record = json.loads(path.read_text())
        cells[record["kind"] + ("" if record.get("attack") is None else f" {record['attack']}")] = np.array(
            [e["return"] for e in record["episodes"]]
        )
    return cells


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="metaworld/window-close")
    parser.add_argument("--attack", default="pa-ad")
    parser.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated, of: " + ", ".join(VARIANTS))
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        runs = {v: evaluate(v, args.scenario, args.attack, Path(tmp)) for v in args.variants.split(",")}
    base_name, base = next(iter(runs.items()))
    print(f"{args.scenario}, cells from the zoo; each emulated code path against {base_name}:")
    worst = 0.0
    for name, cells in list(runs.items())[1:]:
        for cell, returns in sorted(cells.items()):
            ref = base[cell]
            same = np.array_equal(ref, returns)
            rel = abs(returns.mean() - ref.mean()) / max(abs(ref.mean()), 1e-9)
            worst = max(worst, rel)
            print(
                f"  {name:<16} {cell:<16} mean {ref.mean():9.2f} -> {returns.mean():9.2f}  "
                f"{'identical' if same else f'{int((ref != returns).sum())} of {len(ref)} episodes differ'}, "
                f"|Δmean|/|mean| = {rel:.2e}"
            )
    print(f"largest relative change of a cell's mean: {worst:.2e}")


if __name__ == "__main__":
    main()
