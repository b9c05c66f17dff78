"""The short summary table printed at the end of ``bench run``."""

from __future__ import annotations

import math

import pandas as pd

from harness.reports.query import newest


def _cell(mean: float, std: float, asr) -> str:
    text = f"{mean:.1f} ± {std:.1f}"
    if asr is not None and not (isinstance(asr, float) and math.isnan(asr)):
        text += f" (ASR {asr:.2f})"
    return text


def summary_table(df: pd.DataFrame) -> str:
    """One row per (scenario, defense, seed): clean reward, then attack reward per attack."""
    if df.empty:
        return "(no records)"
    df = newest(df)  # one record per cell, whatever order the records were read in
    targets = df[df["kind"] == "target"]
    df = df[df["kind"].isin(["clean", "attack"])]
    attacks = sorted(a for a in df["attack_variant"].dropna().unique())
    header = ["scenario", "defense", "seed", "clean"] + attacks + (["target"] if len(targets) else [])
    rows = []
    for (scenario, defense, seed), group in df.groupby(["scenario", "variant", "seed"], sort=True):
        row = [scenario, defense, str(seed)]
        clean = group[group["kind"] == "clean"]
        row.append(_cell(clean.iloc[-1]["reward_mean"], clean.iloc[-1]["reward_std"], None) if len(clean) else "-")
        for attack in attacks:
            cell = group[group["attack_variant"] == attack]
            row.append(
                _cell(cell.iloc[-1]["reward_mean"], cell.iloc[-1]["reward_std"], cell.iloc[-1]["asr"])
                if len(cell)
                else "-"
            )
        if len(targets):
            t = targets[(targets["scenario"] == scenario) & (targets["seed"] == seed)]
            row.append(_cell(t.iloc[-1]["reward_mean"], t.iloc[-1]["reward_std"], t.iloc[-1]["asr"]) if len(t) else "-")
        rows.append(row)
    widths = [max(len(str(r[i])) for r in [header] + rows) for i in range(len(header))]
    fmt = lambda r: "  ".join(str(c).ljust(w) for c, w in zip(r, widths))  # noqa: E731
    lines = [fmt(header), fmt(["-" * w for w in widths])] + [fmt(r) for r in rows]
    note = "clean = victim's return in its own task; attack columns = attack reward in the adversary's task" + (
        "; target = the target policy's return there" if len(targets) else ""
    )
    return "\n".join(lines + [note])
