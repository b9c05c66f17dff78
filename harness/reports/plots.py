"""The paper's appendix figures from sweep records (matplotlib, PNG and PDF).

- attack reward vs ε (``bench sweep epsilon``), one panel per scenario, BIA-ILfD/ILfO;
- attack reward vs number of demonstrations (``bench sweep demos``);
- targeted PGD vs ε;
- the learning curve of every learned adversary (attack reward vs training steps, one panel per
  scenario and victim, four panels a row; a dashed line: the curve was still rising when training stopped).
Lines are means over episodes; shaded areas ± std / 2, as in the paper's figures.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

CURVE_COLUMNS = 4  # learning-curve panels per row of the figure


def _save(fig, out: Path, name: str) -> list[Path]:
    """Write ``fig`` as ``name.png`` and ``name.pdf`` in ``out`` and close it, byte for byte the same
    for the same records (no creation date in the PDF; `bench publish --check` compares bytes)."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext in ("png", "pdf"):
        path = out / f"{name}.{ext}"
        fig.savefig(path, metadata={"CreationDate": None} if ext == "pdf" else {"Software": None})
        paths.append(path)
    plt.close(fig)
    return paths


def _plot(df: pd.DataFrame, x: str, attacks: list[str], xlabel: str, out: Path, name: str) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    df = df[df["attack"].isin(attacks)]
    if df.empty:
        return []
    scenarios = sorted(df["scenario"].unique())
    fig, axes = plt.subplots(1, len(scenarios), figsize=(4 * len(scenarios), 3.2), squeeze=False)
    for ax, scenario in zip(axes[0], scenarios):
        sdf = df[df["scenario"] == scenario]
        for attack in attacks:
            adf = sdf[sdf["attack"] == attack].groupby(x)[["reward_mean", "reward_std"]].mean().sort_index()
            if adf.empty:
                continue
            ax.plot(adf.index, adf["reward_mean"], marker="o", label=attack)
            ax.fill_between(
                adf.index,
                adf["reward_mean"] - adf["reward_std"] / 2,
                adf["reward_mean"] + adf["reward_std"] / 2,
                alpha=0.2,
            )
        ax.set_title(scenario)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("attack reward")
        ax.legend(fontsize="small")
    return _save(fig, out, name)


def _plot_curves(curves: pd.DataFrame, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if curves.empty:
        return []
    from harness.reports.query import newest

    curves = curves[curves["key"].isin(set(newest(curves.drop_duplicates("key"))["key"]))]  # one curve per cell
    panels = sorted(curves.groupby(["scenario", "variant"]).groups)
    cols = min(CURVE_COLUMNS, len(panels))
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.5 * cols, 3.4 * rows), squeeze=False)
    for ax in axes.flat[len(panels) :]:
        ax.set_visible(False)
    for ax, (scenario, variant) in zip(axes.flat, panels):
        pdf = curves[(curves["scenario"] == scenario) & (curves["variant"] == variant)]
        for (attack, seed), c in pdf.groupby(["attack_variant", "seed"]):
            c = c.sort_values("steps")
            rising = bool(c["still_rising"].iloc[0])
            (line,) = ax.plot(
                c["steps"],
                c["attack_reward"],
                marker=".",
                linestyle="--" if rising else "-",
                label=f"{attack} (seed {seed}){' — still rising' if rising else ''}",
            )
            ax.fill_between(
                c["steps"],
                c["attack_reward"] - c["attack_reward_std"] / 2,
                c["attack_reward"] + c["attack_reward_std"] / 2,
                alpha=0.15,
                color=line.get_color(),
            )
        ax.set_title(f"{scenario}\nvictim {variant}", fontsize="small")
        ax.set_xlabel("adversary training steps")
        ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))  # 1e5 steps, not overlapping digits
        ax.set_ylabel("attack reward (curve episodes)")
        ax.legend(fontsize="x-small")
    return _save(fig, out, "learning_curves")


def write_plots(results_dir: str | Path, out: str | Path, standard_only: bool = True) -> list[Path]:
    from harness.results import load_curves, load_records

    df = load_records(results_dir)
    if df.empty:
        return []
    attacked = df[(df["kind"] == "attack") & (df["defense"] == "ppo")].copy()
    out = Path(out)
    paths = []
    # a boolean mask even when empty (no ppo attack records: --reference none); an empty object-typed
    # series would select columns instead
    plain = attacked[attacked["attack_config"].apply(lambda c: not c).astype(bool)]
    paths += _plot(plain, "epsilon", ["bia-ilfd", "bia-ilfo"], "attack budget ε", out, "bia_vs_epsilon")
    paths += _plot(plain, "epsilon", ["targeted-pgd"], "attack budget ε", out, "targeted_pgd_vs_epsilon")
    demos = attacked.copy()
    demos["demo_episodes"] = [(c or {}).get("demo_episodes", 20) for c in demos["attack_config"]]
    demos = demos[demos["attack"].isin(["bia-ilfd", "bia-ilfo"]) & (demos["epsilon"] == 0.3)]
    paths += _plot(demos, "demo_episodes", ["bia-ilfd", "bia-ilfo"], "demonstration episodes", out, "bia_vs_demos")
    curves = load_curves(results_dir)
    if standard_only and len(curves):
        curves = curves[curves["is_standard_protocol"].astype(bool)]
    paths += _plot_curves(curves, out)
    return paths
