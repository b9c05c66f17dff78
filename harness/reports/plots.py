"""The paper's appendix figures from sweep records (matplotlib, PNG and PDF).

- attack reward vs ε (``bench sweep epsilon``), one panel per scenario, BIA-ILfD/ILfO;
- attack reward vs number of demonstrations (``bench sweep demos``);
- targeted PGD vs ε.
Lines are means over episodes; shaded areas ± std / 2, as in the paper's figures.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd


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
            ax.fill_between(adf.index, adf["reward_mean"] - adf["reward_std"] / 2,
                            adf["reward_mean"] + adf["reward_std"] / 2, alpha=0.2)
        ax.set_title(scenario)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("attack reward")
        ax.legend(fontsize="small")
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext in ("png", "pdf"):
        path = out / f"{name}.{ext}"
        fig.savefig(path)
        paths.append(path)
    plt.close(fig)
    return paths


def write_plots(results_dir: str | Path, out: str | Path) -> list[Path]:
    from harness.results import load_records

    df = load_records(results_dir)
    if df.empty:
        return []
    attacked = df[(df["kind"] == "attack") & (df["defense"] == "ppo")].copy()
    out = Path(out)
    paths = []
    plain = attacked[attacked["attack_config"].apply(lambda c: not c)]
    paths += _plot(plain, "epsilon", ["bia-ilfd", "bia-ilfo"], "attack budget ε", out, "bia_vs_epsilon")
    paths += _plot(plain, "epsilon", ["targeted-pgd"], "attack budget ε", out, "targeted_pgd_vs_epsilon")
    demos = attacked.copy()
    demos["demo_episodes"] = demos["attack_config"].apply(lambda c: (c or {}).get("demo_episodes", 20))
    demos = demos[demos["attack"].isin(["bia-ilfd", "bia-ilfo"]) & (demos["epsilon"] == 0.3)]
    paths += _plot(demos, "demo_episodes", ["bia-ilfd", "bia-ilfo"], "demonstration episodes", out, "bia_vs_demos")
    return paths
