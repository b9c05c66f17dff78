"""``bench leaderboard``: a static site (no network, no CDN) generated from stored records.

- ``index.html``: defenses ranked by best-attack reward (lower is more robust), clean reward
  beside it; attacks ranked by attack reward against the undefended ``ppo`` victim.  Headline
  numbers are IQMs across scenarios with stratified-bootstrap 95% intervals
  (:mod:`harness.reports.stats`); each entry lists its provenance.
- ``scenario-<id>.html``: the full defense × attack matrix of one scenario.
Sorting is plain JavaScript (``bench.js``).  Templates use Jinja2 with autoescape on, since
plugin names and descriptions come from untrusted submissions.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path
from typing import Any

import jinja2
import numpy as np
import pandas as pd

from harness.reports.stats import iqm_ci

TEMPLATES = Path(__file__).parent / "templates" / "leaderboard"


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "-", text)


def _provenance(rows: pd.DataFrame) -> dict[str, Any]:
    return {"commits": sorted({c[:12] for c in rows["harness_commit"]}),
            "protocols": sorted(set(rows["protocol_version"])), "seeds": sorted({int(s) for s in rows["seed"]}),
            "date": max(rows["created"]) if len(rows) else ""}


def build_model(cells: pd.DataFrame, episodes: pd.DataFrame, any_protocol: bool = False) -> dict[str, Any]:
    """Everything the templates show, computed from the records (protocol v1 only by default)."""
    from harness.core import registry

    total = len(cells)
    if len(cells):
        keep = cells["attack_config"].apply(lambda c: not c)
        if not any_protocol:
            keep &= cells["is_standard_protocol"]
        # one entry per cell and seed: the newest record (a re-run with other settings replaces it)
        cells = (cells[keep].sort_values("created")
                 .drop_duplicates(["scenario", "variant", "kind", "attack_variant", "seed"], keep="last"))
    returns = {k: g["return"].to_numpy() for k, g in episodes.groupby("key")} if len(episodes) else {}
    attacks_meta = {a: registry.attack_registry.get(a) for a in cells["attack"].dropna().unique()}

    def groups(rows: pd.DataFrame) -> list[np.ndarray]:
        return [returns[k] for k in rows["key"] if k in returns]

    defenses = []
    for variant, rows in cells[cells["kind"].isin(["clean", "attack"])].groupby("variant"):
        best_per_scenario, clean_per_scenario = [], []
        for scenario, srows in rows.groupby("scenario"):
            attack_rows = srows[srows["kind"] == "attack"]
            if len(attack_rows):
                best = attack_rows.groupby("attack")["reward_mean"].mean().idxmax()
                best_per_scenario.append(groups(attack_rows[attack_rows["attack"] == best]))
            clean_rows = srows[srows["kind"] == "clean"]
            if len(clean_rows):
                clean_per_scenario.append(groups(clean_rows))
        best = iqm_ci(best_per_scenario) if best_per_scenario else None
        clean = iqm_ci(clean_per_scenario) if clean_per_scenario else None
        defenses.append({"name": variant, "best": best, "clean": clean, "scenarios": rows["scenario"].nunique(),
                         "source": rows["victim_source"].iloc[0], **_provenance(rows)})
    defenses.sort(key=lambda d: (d["best"] is None, d["best"][0] if d["best"] else 0.0))

    attacks = []
    against = cells[(cells["kind"] == "attack") & (cells["defense"] == "ppo")]
    for attack, rows in against.groupby("attack"):
        per_scenario = [groups(srows) for _, srows in rows.groupby("scenario")]
        asr = rows["asr"].dropna()
        spec = attacks_meta.get(attack)
        attacks.append({"name": attack, "reward": iqm_ci(per_scenario), "asr": float(asr.mean()) if len(asr) else None,
                        "access": rows["access"].iloc[0], "knowledge": rows["knowledge"].iloc[0],
                        "description": spec.description if spec else "", "scenarios": rows["scenario"].nunique(),
                        **_provenance(rows)})
    attacks.sort(key=lambda a: -a["reward"][0])

    scenarios = []
    for scenario, rows in cells.groupby("scenario"):
        target = rows[rows["kind"] == "target"]
        matrix_attacks = sorted(rows["attack"].dropna().unique())
        matrix = []
        for variant, vrows in rows[rows["kind"].isin(["clean", "attack"])].groupby("variant"):
            clean = vrows[vrows["kind"] == "clean"]
            cells_by_attack = {}
            for a in matrix_attacks:
                arows = vrows[vrows["attack"] == a]
                if len(arows):
                    cells_by_attack[a] = {"mean": float(arows["reward_mean"].mean()),
                                          "std": float(arows["reward_std"].mean()),
                                          "asr": float(arows["asr"].mean()) if arows["asr"].notna().any() else None}
            best = max(cells_by_attack, key=lambda a: cells_by_attack[a]["mean"]) if cells_by_attack else None
            matrix.append({"name": variant, "clean": float(clean["reward_mean"].mean()) if len(clean) else None,
                           "cells": cells_by_attack, "best": best, **_provenance(vrows)})
        scenarios.append({"id": scenario, "slug": _slug(scenario), "attacks": matrix_attacks, "rows": matrix,
                          "target": float(target["reward_mean"].mean()) if len(target) else None,
                          "env_version": rows["env_version"].iloc[0],
                          "access": {a: (attacks_meta[a].access.value, attacks_meta[a].knowledge)
                                     if attacks_meta.get(a) else ("?", "?") for a in matrix_attacks}})
    return {"defenses": defenses, "attacks": attacks, "scenarios": scenarios, "n_records": len(cells),
            "n_excluded": total - len(cells), "any_protocol": any_protocol}


def write_leaderboard(results_dir: str | Path, out: str | Path, any_protocol: bool = False) -> Path:
    from harness.core.io import atomic_write_text
    from harness.results import load_episodes, load_records

    model = build_model(load_records(results_dir), load_episodes(results_dir), any_protocol)
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES), autoescape=True,
                             undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True)
    env.filters["num"] = lambda x: "–" if x is None else (f"{x:.2f}" if abs(x) < 10 else f"{x:.0f}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "index.html", env.get_template("index.html.j2").render(**model))
    for scenario in model["scenarios"]:
        atomic_write_text(out / f"scenario-{scenario['slug']}.html",
                          env.get_template("scenario.html.j2").render(scenario=scenario, **model))
    for asset in ("bench.js", "style.css"):
        shutil.copyfile(TEMPLATES / asset, out / asset)
    return out / "index.html"
