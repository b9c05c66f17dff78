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
from harness.reports.stats import iqm_interval, performance_profile, score_matrix
from harness.reports.svg import Line, interval_chart, line_chart, sparkline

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


def _curve(curves: pd.DataFrame | None, keys: list[str]) -> dict[str, Any] | None:
    if curves is None or curves.empty:
        return None
    points = curves[curves["key"].isin(keys[:1])].sort_values("steps")  # the first seed's curve
    if points.empty:
        return None
    return {
        "svg": sparkline(points["steps"], points["attack_reward"]),
        "first": float(points["attack_reward"].iloc[0]),
        "last": float(points["attack_reward"].iloc[-1]),
        "steps": int(points["steps"].iloc[-1]),
        "still_rising": points["still_rising"].iloc[0],
    }


def curve_charts(curves: pd.DataFrame | None, scenario: str, keys: set[str]) -> list[dict[str, Any]]:
    """Per victim of ``scenario``: its learned adversaries' learning curves (attack reward vs
    training steps, ± std/2 over the curve episodes; dashed: still rising when training stopped),
    for the cells on the page (``keys``)."""
    if curves is None or curves.empty:
        return []
    mine = curves[(curves["scenario"] == scenario) & curves["key"].isin(keys)]
    out = []
    for variant, vc in sorted(mine.groupby("variant")):
        lines = []
        for (attack, seed), c in sorted(vc.groupby(["attack_variant", "seed"])):
            c = c.sort_values("steps")
            y, sd = c["attack_reward"].to_numpy(float), c["attack_reward_std"].fillna(0).to_numpy(float)
            rising = bool(c["still_rising"].iloc[0])
            lines.append(
                Line(
                    f"{attack} (seed {seed})",
                    list(c["steps"].astype(float)),
                    list(y),
                    band=(list(y - sd / 2), list(y + sd / 2)),
                    dashed=rising,
                    note="still rising" if rising else "",
                )
            )
        out.append({"victim": variant, "svg": line_chart(lines, "adversary training steps", "attack reward")})
    return out


def sweep_chart(cells: pd.DataFrame, scenario: str) -> str | None:
    """Attack reward vs ε of every attack run at several ε on ``scenario`` (``bench sweep epsilon``):
    mean over episodes, ± std/2; one line per (attack, victim)."""
    if cells.empty:
        return None
    rows = cells[(cells["scenario"] == scenario) & (cells["kind"] == "attack")]
    rows = rows[rows["attack_config"].apply(lambda c: not c).astype(bool)]
    lines = []
    for (attack, variant), g in sorted(rows.groupby(["attack", "variant"])):
        g = g.groupby("epsilon")[["reward_mean", "reward_std"]].mean().sort_index()
        if len(g) < 2:
            continue
        y, sd = g["reward_mean"].to_numpy(float), g["reward_std"].to_numpy(float)
        lines.append(
            Line(
                f"{attack} vs {variant}",
                list(g.index.astype(float)),
                list(y),
                band=(list(y - sd / 2), list(y + sd / 2)),
            )
        )
    return line_chart(lines, "attack budget ε", "attack reward") if lines else None


def profile_chart(per_defense: dict[str, list[np.ndarray]]) -> str:
    """rliable's performance profiles of the defenses under their best attack: for each τ, the
    fraction of episodes (over the scenarios) whose target-normalised score exceeds τ, with its
    95% stratified-bootstrap band; the lower a defense's curve, the more robust it is."""
    everything = np.concatenate([np.concatenate(p) for p in per_defense.values()])
    taus = np.linspace(min(0.0, float(everything.min())), max(1.0, float(everything.max())), 41)
    lines = []
    for name, per in sorted(per_defense.items()):
        point, low, high = performance_profile(per, taus)
        lines.append(Line(name, list(taus), list(point), band=(list(low), list(high))))
    return line_chart(lines, "target-normalised score τ", "fraction of episodes > τ")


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
        under_best = {}
        for variant in sorted(cells[cells["kind"] == "attack"]["variant"].unique()):
            per = []
            for s in scenarios:
                best = None if index.unusable(s, variant) else index.best_attack(s, variant)
                if best is not None:
                    per.append(index.normalised_scores(index.select(s, "attack", variant, best)))
            per = [p for p in per if p is not None and len(p)]
            score = _iqm(per)
            if score is not None:
                defense_rows.append((variant, score))
                under_best[variant] = per
        if attack_rows or defense_rows:
            out.append(
                {
                    "family": family,
                    "scenarios": len(usable),
                    "attacks": interval_chart(sorted(attack_rows, key=lambda r: -r[1][0])) if attack_rows else None,
                    "defenses": interval_chart(sorted(defense_rows, key=lambda r: r[1][0])) if defense_rows else None,
                    "profile": profile_chart(under_best) if under_best else None,
                }
            )
    return out


def build_model(
    cells: pd.DataFrame, episodes: pd.DataFrame, any_protocol: bool = False, curves: pd.DataFrame | None = None
) -> dict[str, Any]:
    """Everything the templates show, computed from the records (protocol v1 only by default)."""
    from harness.core import registry

    total = len(cells)
    every_cell = cells  # ε-sweeps are figures of every ε run, not protocol-v1 entries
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
                "families": sorted({sc.split("/")[0] for sc in rows["scenario"].unique()}),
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
                "families": sorted({sc.split("/")[0] for sc in every}),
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
    records_per_scenario = every_cell["scenario"].value_counts() if total else {}
    for scenario, rows in cells.groupby("scenario"):
        target = rows[rows["kind"] == "target"]
        figures = {
            "curves": curve_charts(curves, scenario, set(rows["key"])),
            "sweep": sweep_chart(every_cell, scenario),
        }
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
                "family": scenario.split("/")[0],
                "figures": figures,
                "n_records": len(rows),
                "n_excluded": int(records_per_scenario[scenario]) - len(rows),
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
        "families": sorted({sc.split("/")[0] for sc in cells["scenario"].unique()}) if total else [],
        "access_models": sorted({a["access"] for a in attacks}),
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
            # its own counts: a record added to another scenario leaves this page as it was
            env.get_template("scenario.html.j2").render(
                scenario=scenario, **{**model, "n_records": scenario["n_records"], "n_excluded": scenario["n_excluded"]}
            ),
        )
    for asset in ("bench.js", "style.css"):
        shutil.copyfile(TEMPLATES / asset, out / asset)
    return out / "index.html"
