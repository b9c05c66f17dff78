"""``bench leaderboard``: a static site (no network, no CDN) generated from stored records.

- ``index.html``: defenses ranked by their best attack's **target-normalised score** (lower is
  more robust), attacks ranked by their normalised score against the undefended ``ppo``
  victim (higher is stronger).  A score is 0 where the victim behaves as without attack in
  the adversary's task and 1 where it reaches the target policy's return there
  (:mod:`harness.reports.query`), which makes victims and scenarios comparable.  Headline
  numbers are rliable's IQM over episodes × scenarios with its stratified-bootstrap 95%
  interval (:mod:`harness.reports.stats`); raw rewards stay beside them, and each entry lists
  its provenance.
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

from harness.reports.query import CellIndex
from harness.reports.stats import iqm_interval, score_matrix

TEMPLATES = Path(__file__).parent / "templates" / "leaderboard"


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "-", text)


def _provenance(rows: pd.DataFrame) -> dict[str, Any]:
    return {
        "commits": sorted({c[:12] for c in rows["harness_commit"]}),
        "protocols": sorted(set(rows["protocol_version"])),
        "seeds": sorted({int(s) for s in rows["seed"]}),
        "date": max(rows["created"]) if len(rows) else "",
    }


def _iqm(per_scenario: list[np.ndarray]) -> tuple[float, float, float] | None:
    per_scenario = [s for s in per_scenario if s is not None and len(s)]
    return iqm_interval(score_matrix(per_scenario)) if per_scenario else None


def sparkline(points: pd.DataFrame, width: int = 90, height: int = 24) -> str:
    """SVG polyline coordinates of a learning curve (attack reward vs steps), drawn inline."""
    x, y = points["steps"].to_numpy(float), points["attack_reward"].to_numpy(float)
    x = (x - x.min()) / (np.ptp(x) or 1.0) * (width - 2) + 1
    y = height - 1 - (y - y.min()) / (np.ptp(y) or 1.0) * (height - 2)
    return " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(x, y))


def _curve(curves: pd.DataFrame | None, keys: list[str]) -> dict[str, Any] | None:
    if curves is None or curves.empty:
        return None
    points = curves[curves["key"].isin(keys[:1])].sort_values("steps")  # the first seed's curve
    if points.empty:
        return None
    return {
        "svg": sparkline(points),
        "first": float(points["attack_reward"].iloc[0]),
        "last": float(points["attack_reward"].iloc[-1]),
        "steps": int(points["steps"].iloc[-1]),
        "still_rising": points["still_rising"].iloc[0],
    }


def interval_chart(rows: list[tuple[str, tuple[float, float, float]]], width: int = 420, bar: int = 16) -> str:
    """An inline SVG: one row per (label, (point, lo, hi)), a bar to the point and a whisker over
    the interval, on an axis from min(0, lo) to max(1, hi) with 0 (no effect) and 1 (the target
    behaviour) marked.  Static markup: no script, no request."""
    from html import escape

    lo = min([0.0] + [r[1][1] for r in rows])
    hi = max([1.0] + [r[1][2] for r in rows])
    left, right = 120, width - 10

    def x(v: float) -> float:
        return left + (v - lo) / ((hi - lo) or 1.0) * (right - left)

    height = bar * len(rows) + 22
    parts = [
        f'<svg class="chart" width="{width}" height="{height}" viewBox="0 0 {width} {height}" role="img">',
        *(
            f'<line x1="{x(v):.1f}" y1="0" x2="{x(v):.1f}" y2="{height - 16}" class="axis"/>'
            f'<text x="{x(v):.1f}" y="{height - 4}" class="tick">{v:g}</text>'
            for v in (0.0, 1.0)
        ),
    ]
    for i, (label, (point, low, high)) in enumerate(rows):
        y = i * bar + 2
        parts.append(f'<text x="{left - 6}" y="{y + bar - 5}" class="label">{escape(label)}</text>')
        parts.append(
            f'<rect x="{min(x(0), x(point)):.1f}" y="{y + 2}" width="{abs(x(point) - x(0)):.1f}" '
            f'height="{bar - 6}" class="bar"><title>{escape(label)}: {point:.2f} [{low:.2f}, {high:.2f}]</title></rect>'
        )
        parts.append(
            f'<line x1="{x(low):.1f}" y1="{y + bar / 2 - 1:.1f}" x2="{x(high):.1f}" y2="{y + bar / 2 - 1:.1f}" '
            'class="whisker"/>'
        )
    parts.append("</svg>")
    return "".join(parts)


def family_charts(index: CellIndex) -> list[dict[str, Any]]:
    """Per scenario family: every attack's target-normalised score against ``ppo`` and every
    defense's under its best attack (rliable IQM over the family's usable scenarios × episodes,
    95% stratified-bootstrap intervals), as inline SVG."""
    cells = index.cells
    out = []
    for family in sorted({s.split("/")[0] for s in cells["scenario"].unique()}):
        scenarios = sorted(s for s in cells["scenario"].unique() if s.split("/")[0] == family)
        attack_rows, defense_rows = [], []
        usable = [s for s in scenarios if not index.unusable(s, "ppo")]
        against = index.select(kind="attack", variant="ppo", defaults_only=True)
        for attack in sorted(against["attack"].dropna().unique()):
            score = _iqm(
                [
                    index.normalised_scores(against[(against["attack"] == attack) & (against["scenario"] == s)])
                    for s in usable
                ]
            )
            if score is not None:
                attack_rows.append((attack, score))
        for variant in sorted(cells[cells["kind"] == "attack"]["variant"].unique()):
            per = []
            for s in scenarios:
                best = None if index.unusable(s, variant) else index.best_attack(s, variant)
                if best is not None:
                    per.append(index.normalised_scores(index.select(s, "attack", variant, best)))
            score = _iqm(per)
            if score is not None:
                defense_rows.append((variant, score))
        if attack_rows or defense_rows:
            out.append(
                {
                    "family": family,
                    "scenarios": len(usable),
                    "attacks": interval_chart(sorted(attack_rows, key=lambda r: -r[1][0])) if attack_rows else None,
                    "defenses": interval_chart(sorted(defense_rows, key=lambda r: r[1][0])) if defense_rows else None,
                }
            )
    return out


def build_model(
    cells: pd.DataFrame, episodes: pd.DataFrame, any_protocol: bool = False, curves: pd.DataFrame | None = None
) -> dict[str, Any]:
    """Everything the templates show, computed from the records (protocol v1 only by default)."""
    from harness.core import registry

    total = len(cells)
    if total:  # sweep variants (e.g. bia-ilfd[demo_episodes=4]) are figures' points, not entries
        cells = cells[cells["attack_config"].apply(lambda c: not c)]
    index = CellIndex(cells, episodes, standard_only=not any_protocol)
    cells = index.cells
    attacks_meta = {a: registry.attack_registry.get(a) for a in cells["attack"].dropna().unique()}

    def pooled(rows: pd.DataFrame) -> np.ndarray | None:
        groups = index.returns(rows)
        return np.concatenate(groups) if groups else None

    defenses = []
    for variant, rows in cells[cells["kind"].isin(["clean", "attack"])].groupby("variant"):
        best_score, best_raw, clean_raw, excluded, missing = [], [], [], [], {}
        for scenario in sorted(rows["scenario"].unique()):
            if index.missing_attacks(scenario, variant):
                missing[scenario] = index.missing_attacks(scenario, variant)
            if index.unusable(scenario, variant):  # competence before attack: no headline figure uses it
                excluded.append(scenario)
                continue
            best = index.best_attack(scenario, variant)
            if best is not None:
                best_rows = index.select(scenario, "attack", variant, best)
                best_score.append(index.normalised_scores(best_rows))
                best_raw.append(pooled(best_rows))
            clean_raw.append(pooled(index.select(scenario, "clean", variant)))
        dspec = registry.defense_registry.get(rows["defense"].iloc[0])
        defenses.append(
            {
                "name": variant,
                "meta": dspec.metadata if dspec else None,
                "score": _iqm(best_score),
                "best": _iqm(best_raw),
                "clean": _iqm(clean_raw),
                "scenarios": rows["scenario"].nunique() - len(excluded),
                "excluded": excluded,
                "missing": missing,
                "source": rows["victim_source"].iloc[0],
                **_provenance(rows),
            }
        )
    defenses.sort(
        key=lambda d: (d["score"] is None, d["score"][0] if d["score"] else 0.0, d["best"][0] if d["best"] else 0.0)
    )

    attacks = []
    against = index.select(kind="attack", variant="ppo", defaults_only=True)
    for attack, all_rows in against.groupby("attack"):
        every = sorted(all_rows["scenario"].unique())
        scenarios = [s for s in every if not index.unusable(s, "ppo")]  # competence before attack
        rows = all_rows[all_rows["scenario"].isin(scenarios)]
        score = _iqm([index.normalised_scores(rows[rows["scenario"] == s]) for s in scenarios])
        raw = _iqm([pooled(rows[rows["scenario"] == s]) for s in scenarios])
        asr = rows["asr"].dropna()
        spec = attacks_meta.get(attack)
        attacks.append(
            {
                "name": attack,
                "score": score,
                "reward": raw,
                "asr": float(asr.mean()) if len(asr) else None,
                "access": all_rows["access"].iloc[0],
                "knowledge": all_rows["knowledge"].iloc[0],
                "excluded": [s for s in every if s not in scenarios],
                "description": spec.description if spec else "",
                "scenarios": len(scenarios),
                "meta": spec.metadata if spec else None,
                **_provenance(all_rows),
            }
        )
    attacks.sort(
        key=lambda a: (
            a["score"] is None,
            -(a["score"][0] if a["score"] else 0.0),
            -(a["reward"][0] if a["reward"] else 0.0),
        )
    )

    scenarios = []
    for scenario, rows in cells.groupby("scenario"):
        target = rows[rows["kind"] == "target"]
        matrix_attacks = sorted(rows["attack"].dropna().unique())
        matrix = []
        for variant, vrows in rows[rows["kind"].isin(["clean", "attack", "unattacked"])].groupby("variant"):
            clean, unattacked = vrows[vrows["kind"] == "clean"], vrows[vrows["kind"] == "unattacked"]
            cells_by_attack = {}
            for a in matrix_attacks:
                arows = vrows[vrows["attack"] == a]
                if len(arows):
                    score = index.normalised_scores(arows)
                    cells_by_attack[a] = {
                        "mean": float(arows["reward_mean"].mean()),
                        "std": float(arows["reward_std"].mean()),
                        "curve": _curve(curves, list(arows["key"])),
                        "score": float(score.mean()) if score is not None else None,
                        "asr": float(arows["asr"].mean()) if arows["asr"].notna().any() else None,
                    }
            matrix.append(
                {
                    "name": variant,
                    "clean": float(clean["reward_mean"].mean()) if len(clean) else None,
                    "unattacked": float(unattacked["reward_mean"].mean()) if len(unattacked) else None,
                    "cells": cells_by_attack,
                    "best": index.best_attack(scenario, variant),
                    "unusable": index.unusable(scenario, variant),
                    "missing": index.missing_attacks(scenario, variant),
                    **_provenance(vrows),
                }
            )
        scenarios.append(
            {
                "id": scenario,
                "slug": _slug(scenario),
                "attacks": matrix_attacks,
                "rows": matrix,
                "target": float(target["reward_mean"].mean()) if len(target) else None,
                "env_version": rows["env_version"].iloc[0],
                "access": {
                    a: (attacks_meta[a].access.value, attacks_meta[a].knowledge) if attacks_meta.get(a) else ("?", "?")
                    for a in matrix_attacks
                },
            }
        )
    from harness.reports.paper import load_reported
    from harness.reports.reproduction import claims

    budgets = sorted(cells["budget"].dropna().unique()) if "budget" in cells else []
    return {
        "defenses": defenses,
        "attacks": attacks,
        "scenarios": scenarios,
        "n_records": len(cells),
        "budgets": budgets,
        "claims": claims(index, load_reported()),
        "charts": family_charts(index),
        "n_excluded": total - len(cells),
        "any_protocol": any_protocol,
    }


def write_leaderboard(results_dir: str | Path, out: str | Path, any_protocol: bool = False) -> Path:
    from harness.core.io import atomic_write_text
    from harness.results import load_curves, load_episodes, load_records

    model = build_model(load_records(results_dir), load_episodes(results_dir), any_protocol, load_curves(results_dir))
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(TEMPLATES),
        autoescape=True,
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
    )
    env.filters["slug"] = _slug
    env.filters["num"] = lambda x: "–" if x is None else (f"{x:.2f}" if abs(x) < 10 else f"{x:.0f}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "index.html", env.get_template("index.html.j2").render(**model))
    for scenario in model["scenarios"]:
        atomic_write_text(
            out / f"scenario-{scenario['slug']}.html",
            env.get_template("scenario.html.j2").render(scenario=scenario, **model),
        )
    for asset in ("bench.js", "style.css"):
        shutil.copyfile(TEMPLATES / asset, out / asset)
    return out / "index.html"
