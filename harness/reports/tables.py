"""``bench tables``: the paper's tables in LaTeX, from stored records (and reported data).

Every reproduced number comes from the records in a results folder; every reported number
from ``tables/reported.json`` (:mod:`harness.reports.paper`).  A cell with no record is a
dash.  Each table can show the reproduced values, the reported ones, or both (reproduced,
then the reported mean; † marks a reported mean outside the reproduced 95% bootstrap
interval).  Rendering is done by Jinja2 templates with a LaTeX-escaping filter.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import jinja2
import numpy as np
import pandas as pd

from harness.core.errors import ConfigError
from harness.reports.layouts import ATTACK_TITLES, DEFENSE_TITLES, METAWORLD, PAPER_ATTACKS, PAPER_DEFENSES, columns
from harness.reports.paper import load_reported
from harness.reports.query import CellIndex
from harness.reports.stats import bootstrap_ci

TEMPLATES = Path(__file__).parent / "templates"
MODES = ("reproduced", "reported", "both")


def latex_escape(text: Any) -> str:
    """Escape LaTeX's special characters in untrusted text."""
    table = {
        "\\": r"\textbackslash{}",
        "&": r"\&",
        "%": r"\%",
        "$": r"\$",
        "#": r"\#",
        "_": r"\_",
        "{": r"\{",
        "}": r"\}",
        "~": r"\textasciitilde{}",
        "^": r"\textasciicircum{}",
        "±": r"$\pm$",
        "λ": r"$\lambda$",
        "ε": r"$\epsilon$",
        "×": r"$\times$",
        "γ": r"$\gamma$",
        "<": r"\textless{}",
        ">": r"\textgreater{}",
    }
    return "".join(table.get(ch, ch) for ch in str(text))


@dataclasses.dataclass
class Cell:
    """One table cell: reproduced (from records) and/or reported (from the paper)."""

    mean: float | None = None
    std: float | None = None
    ci: tuple[float, float] | None = None
    reported: float | None = None
    reported_std: float | None = None
    bold: bool = False
    note: str = ""  # e.g. which attack was the best one
    percent: bool = False
    unconverged: bool = False  # the adversary's learning curve was still rising when training stopped
    flag: str = ""  # why the victim's row enters no verdict (CellIndex.unusable), shortened: FLAGS

    @property
    def excludes_reported(self) -> bool:
        return self.ci is not None and self.reported is not None and not (self.ci[0] <= self.reported <= self.ci[1])

    def value(self, mode: str) -> float | None:
        return self.reported if mode == "reported" else self.mean


@dataclasses.dataclass
class Row:
    label: list[str]
    cells: list[Cell]
    flag: str = ""  # as Cell.flag, for a row that is one victim's


FLAGS = {"victim not competent": "n.c.", "target not competent": "t.n.c.", "no room to attack": "n.r."}
"""Short marks of :meth:`.query.CellIndex.unusable`'s reasons, explained in every caption."""


PARTIAL = "part."
"""The mark of a best attack taken over a row still being filled (:meth:`.query.CellIndex.unfinished`)."""


def flag(reason: str | None) -> str:
    """The short mark of an unusable row's reason ('' when the row may be used)."""
    return next((short for text, short in FLAGS.items() if reason and reason.startswith(text)), "")


@dataclasses.dataclass
class TableModel:
    name: str
    label: str
    caption: str
    key_titles: list[str]
    columns: list[tuple[str, str]]  # (title, subtitle)
    rows: list[Row]
    better: str = "higher"  # which attack/defense value the bold marks ("higher" or "lower")
    bold_columns: tuple[int, ...] = ()  # indices the bolding rule compares; () = all
    notes: list[str] = dataclasses.field(default_factory=list)


class Results:
    """Table cells from the records of a results folder (rules: :class:`.query.CellIndex`)."""

    def __init__(self, cells: pd.DataFrame, episodes: pd.DataFrame, standard_only: bool = True):
        self.index = CellIndex(cells, episodes, standard_only)
        self.cells = self.index.cells

    def cell(
        self, scenario: str, kind: str, variant: str | None = None, attack: str | None = None, metric: str = "reward"
    ) -> Cell:
        rows = self.index.select(scenario, kind, variant, attack)
        if rows.empty:
            return Cell()
        if metric == "asr":
            values = rows["asr"].dropna().to_numpy(dtype=float)
            return Cell(float(values.mean())) if len(values) else Cell()
        groups = self.index.returns(rows)
        pooled = np.concatenate(groups)
        rising = bool((rows["adversary_still_rising"] == True).any()) if "adversary_still_rising" in rows else False  # noqa: E712
        return Cell(float(pooled.mean()), float(pooled.std()), bootstrap_ci(groups), unconverged=bool(rising))

    def best_attack(self, scenario: str, variant: str) -> Cell:
        best = self.index.best_attack(scenario, variant)
        if best is None:
            return Cell()
        cell = self.cell(scenario, "attack", variant, best)
        cell.note = best
        cell.flag = self.flag(scenario, variant) or (PARTIAL if self.index.unfinished(scenario, variant) else "")
        return cell

    def flag(self, scenario: str, variant: str) -> str:
        """The short mark of why this victim's row enters no verdict ('' when it may be used)."""
        return flag(self.index.unusable(scenario, variant))

    def training_hours(self, scenario: str, variant: str) -> Cell:
        """Victim training wall time (hours), from the clean records' victim.training."""
        rows = self.index.select(scenario, "clean", variant)
        if rows.empty or "train_hours" not in rows:
            return Cell()
        return Cell(float(rows["train_hours"].mean()))


def _reported(reported: dict[str, Any], table: str, **keys: Any) -> dict[tuple, dict[str, Any]]:
    out = {}
    for e in reported["tables"][table]["entries"]:
        if all(str(e.get(k)) == str(v) for k, v in keys.items()):
            out[(e["scenario_id"], e.get("defense"), e.get("lam"), e["column"])] = e
    return out


def _with_reported(cell: Cell, entry: dict[str, Any] | None) -> Cell:
    if entry is not None:
        cell.reported, cell.reported_std = entry["mean"], entry.get("std")
    return cell


def _scenario_rows(results: Results, prefix: str = "metaworld/") -> list[str]:
    return [f"{prefix}{t}" for t in METAWORLD]


# --- the tables ------------------------------------------------------------------------


def table_attack(results: Results, reported: dict[str, Any]) -> TableModel:
    """Table 1: attack rewards against PPO, with the target reward."""
    rep = _reported(reported, "attack")
    rows = []
    for sid in _scenario_rows(results):
        cells = [_with_reported(results.cell(sid, "target"), rep.get((sid, None, None, "target")))]
        for a in PAPER_ATTACKS:
            cells.append(_with_reported(results.cell(sid, "attack", "ppo", a), rep.get((sid, None, None, a))))
        rows.append(Row([sid.split("/")[1]], cells, results.flag(sid, "ppo")))
    return TableModel(
        "attack",
        "tab:attack_results",
        "Attack rewards against PPO victims (mean ± std over the protocol's episodes)",
        ["Adv Task"],
        [ATTACK_TITLES["target"]] + [ATTACK_TITLES[a] for a in PAPER_ATTACKS],
        rows,
        better="higher",
        bold_columns=tuple(range(1, 7)),
    )


def table_best_attack(results: Results, reported: dict[str, Any]) -> TableModel:
    """Table 2: best-attack reward per defense (lower is more robust)."""
    rep = _reported(reported, "best_attack")
    rows = [
        Row(
            [sid.split("/")[1]],
            [_with_reported(results.best_attack(sid, d), rep.get((sid, None, None, d))) for d in PAPER_DEFENSES],
        )
        for sid in _scenario_rows(results)
    ]
    return TableModel(
        "best_attack",
        "tab:best_attack_overview",
        "Best attack reward per defense",
        ["Task"],
        [(DEFENSE_TITLES[d], "") for d in PAPER_DEFENSES],
        rows,
        better="lower",
    )


def table_clean(results: Results, reported: dict[str, Any]) -> TableModel:
    """Table 3: clean reward, TDRT-PPO vs SA-PPO, with the per-task % change and its average."""
    rep = _reported(reported, "clean")
    rows, changes = [], []
    for sid in _scenario_rows(results):
        sa = _with_reported(results.cell(sid, "clean", "sa-ppo"), rep.get((sid, None, None, "sa-ppo")))
        td = _with_reported(results.cell(sid, "clean", "tdrt"), rep.get((sid, None, None, "tdrt")))
        change = Cell(percent=True)
        if sa.mean is not None and td.mean is not None and sa.mean != 0:
            change.mean = 100 * (td.mean - sa.mean) / abs(sa.mean)
            changes.append(change.mean)
        if sa.reported is not None and td.reported is not None:
            change.reported = 100 * (td.reported - sa.reported) / abs(sa.reported)
        rows.append(Row([sid.split("/")[1]], [sa, td, change]))
    avg = Cell(
        float(np.mean(changes)) if changes else None,
        percent=True,
        reported=reported["tables"]["clean"].get("average_improvement_percent"),
    )
    rows.append(Row(["avg. change"], [Cell(), Cell(), avg]))
    return TableModel(
        "clean",
        "tab:clean_performance_comparison",
        "Clean rewards: TDRT-PPO vs SA-PPO",
        ["Task"],
        [("SA-PPO", "w/o time-discounting"), ("TDRT-PPO", "w/ time-discounting"), ("change", "%")],
        rows,
        better="higher",
        bold_columns=(0, 1),
    )


def table_asr(results: Results, reported: dict[str, Any]) -> TableModel:
    rep = _reported(reported, "asr")
    rows = [
        Row(
            [sid.split("/")[1]],
            [
                _with_reported(results.cell(sid, "attack", "ppo", a, metric="asr"), rep.get((sid, None, None, a)))
                for a in PAPER_ATTACKS
            ],
            results.flag(sid, "ppo"),
        )
        for sid in _scenario_rows(results)
    ]
    return TableModel(
        "asr",
        "tab:attack_results_ASR",
        "Attack success rate (ASR) against PPO",
        ["Task"],
        [ATTACK_TITLES[a] for a in PAPER_ATTACKS],
        rows,
        better="higher",
    )


def table_defense_complete(results: Results, reported: dict[str, Any]) -> TableModel:
    rep = _reported(reported, "defense_complete")
    order = columns("defense_complete")[1:-1]  # between the clean and best-attack columns
    rows = []
    for sid in _scenario_rows(results):
        for d in PAPER_DEFENSES:
            cells = [_with_reported(results.cell(sid, "clean", d), rep.get((sid, d, None, "clean")))]
            cells += [_with_reported(results.cell(sid, "attack", d, a), rep.get((sid, d, None, a))) for a in order]
            cells.append(_with_reported(results.best_attack(sid, d), rep.get((sid, d, None, "best"))))
            rows.append(Row([sid.split("/")[1], DEFENSE_TITLES[d]], cells, results.flag(sid, d)))
    return TableModel(
        "defense_complete",
        "tab:complete_defense_results",
        "Clean reward, every attack and the best attack per defense",
        ["Adv Task", "Method"],
        [ATTACK_TITLES["clean"]] + [ATTACK_TITLES[a] for a in order] + [ATTACK_TITLES["best"]],
        rows,
        better="none",
    )


def table_lambda(results: Results, reported: dict[str, Any]) -> TableModel:
    from harness.configs import lambda_ablation

    rep = _reported(reported, "lambda")
    rows = []
    for sid in _scenario_rows(results):
        for lam in lambda_ablation():
            cells = []
            for d in ("tdrt", "sa-ppo"):
                variant = f"{d}[lam={lam}]"
                clean, best = results.cell(sid, "clean", variant), results.best_attack(sid, variant)
                if clean.mean is None and lam == 0.3:  # the default λ is also the plain variant
                    clean, best = results.cell(sid, "clean", d), results.best_attack(sid, d)
                cells.append(_with_reported(clean, rep.get((sid, None, str(lam), f"{d}:clean"))))
                cells.append(_with_reported(best, rep.get((sid, None, str(lam), f"{d}:best"))))
            rows.append(Row([sid.split("/")[1], f"{lam:g}"], cells))
    return TableModel(
        "lambda",
        "tab:lambda_ablation",
        "TDRT-PPO vs SA-PPO for several λ",
        ["Adv Task", "λ"],
        [("TDRT clean", ""), ("TDRT best attack", ""), ("SA-PPO clean", ""), ("SA-PPO best attack", "")],
        rows,
        better="none",
    )


FAMILY_DEFENSES = ["ppo", "sa-ppo", "tdrt"]
"""The rows of the MuJoCo and MiniGrid attack tables: the paper's PPO and TDRT-PPO, and SA-PPO
wherever the records hold it (the paper reports it in the defense tables only)."""


def _family_table(
    results: Results,
    reported: dict[str, Any],
    name: str,
    defenses: list[str],
    attacks: list[str],
    label: str,
    caption: str,
) -> TableModel:
    rep = _reported(reported, name)
    scenarios = sorted({e["scenario_id"] for e in reported["tables"][name]["entries"]})
    rows = []
    for sid in scenarios:
        for d in defenses:
            if not any(k[:2] == (sid, d) for k in rep) and results.index.select(sid, "clean", d).empty:
                continue  # neither the paper nor the records have this defense here
            target = results.cell(sid, "target")
            reported_target = next(
                (
                    e["target"]
                    for e in reported["tables"][name]["entries"]
                    if e["scenario_id"] == sid and e.get("target")
                ),
                None,
            )
            cells = [_with_reported(target, reported_target)]
            cells.append(_with_reported(results.cell(sid, "clean", d), rep.get((sid, d, None, "clean"))))
            attack_cells = [
                _with_reported(results.cell(sid, "attack", d, a), rep.get((sid, d, None, a))) for a in attacks
            ]
            means = [c.mean for c in attack_cells if c.mean is not None]
            avg = Cell(float(np.mean(means)) if len(means) == len(attacks) else None)
            rows.append(
                Row(
                    [sid.split("/")[1], DEFENSE_TITLES[d]],
                    cells + attack_cells + [_with_reported(avg, rep.get((sid, d, None, "avg")))],
                    results.flag(sid, d),
                )
            )
    return TableModel(
        name,
        label,
        caption,
        ["Task", "Method"],
        [ATTACK_TITLES["target"], ATTACK_TITLES["clean"]]
        + [ATTACK_TITLES[a] for a in attacks]
        + [ATTACK_TITLES["avg"]],
        rows,
        better="none",
    )


def _victim_reward(cell: Cell) -> Cell:
    """A negated-reward scenario's attack cell as the victim's own reward (−attack reward), the
    paper's convention in that table (higher: the victim held better)."""
    if cell.mean is not None:
        cell.mean = -cell.mean
    if cell.ci is not None:
        cell.ci = (-cell.ci[1], -cell.ci[0])
    return cell


def table_defense_best(
    results: Results, reported: dict[str, Any], name: str, label: str, caption: str, negated: bool = False
) -> TableModel:
    """Clean and best-attack rewards per defense.  ``negated``: the adversary's reward is the
    victim's negated one, and the paper reports the victim's own reward under the best attack
    there, so the reproduced cell is shown the same way (the best attack is still the one with
    the highest attack reward, i.e. the lowest victim reward)."""
    rep = _reported(reported, name)
    scenarios = sorted({e["scenario_id"] for e in reported["tables"][name]["entries"]})
    flip = _victim_reward if negated else (lambda c: c)
    rows = [
        Row(
            [sid.split("/")[1], DEFENSE_TITLES[d]],
            [
                _with_reported(results.cell(sid, "clean", d), rep.get((sid, d, None, "clean"))),
                _with_reported(flip(results.best_attack(sid, d)), rep.get((sid, d, None, "best"))),
            ],
        )
        for sid in scenarios
        for d in ("ppo", "sa-ppo", "tdrt")
    ]
    return TableModel(
        name, label, caption, ["Task", "Method"], [ATTACK_TITLES["clean"], ATTACK_TITLES["best"]], rows, better="none"
    )


def table_training_time(results: Results, reported: dict[str, Any]) -> TableModel:
    rep = _reported(reported, "training_time")
    rows = []
    for sid in ("metaworld/window-close", "metaworld/window-open"):
        rows.append(
            Row(
                [sid.split("/")[1]],
                [_with_reported(results.training_hours(sid, d), rep.get((sid, None, None, d))) for d in PAPER_DEFENSES],
            )
        )
    return TableModel(
        "training_time",
        "tab:training_time_comparison",
        "Victim training time in hours (reproduced: this machine, the run's budget; reported: 3M steps on an H100)",
        ["Task"],
        [(DEFENSE_TITLES[d], "") for d in PAPER_DEFENSES],
        rows,
        better="none",
    )


def table_all_plugins(results: Results, reported: dict[str, Any]) -> TableModel:
    """Every defense variant × every attack in the records, per scenario (third-party plugins
    included): the paper's tables stay as they are, this one shows what else was run."""
    cells = results.cells
    defaults = cells[cells["attack_config"].apply(lambda c: not c)] if len(cells) else cells
    attacks = sorted(defaults[defaults["kind"] == "attack"]["attack"].dropna().unique()) if len(cells) else []
    rows = []
    for sid in sorted(cells["scenario"].unique()) if len(cells) else []:
        for variant in sorted(cells[(cells["scenario"] == sid) & (cells["kind"] == "clean")]["variant"].unique()):
            rows.append(
                Row(
                    [sid, variant],
                    [results.cell(sid, "clean", variant)] + [results.cell(sid, "attack", variant, a) for a in attacks],
                )
            )
    return TableModel(
        "all_plugins",
        "tab:all_plugins",
        "Every registered attack and defense in the records: clean "
        "reward and attack rewards (mean ± std over the protocol's episodes)",
        ["Scenario", "Defense"],
        [("Clean", "")] + [(a, "") for a in attacks],
        rows,
        better="higher",
        bold_columns=tuple(range(1, 1 + len(attacks))),
    )


def build_tables(results: Results, reported: dict[str, Any]) -> list[TableModel]:
    return [
        table_all_plugins(results, reported),
        table_attack(results, reported),
        table_best_attack(results, reported),
        table_clean(results, reported),
        table_asr(results, reported),
        table_defense_complete(results, reported),
        table_lambda(results, reported),
        _family_table(
            results,
            reported,
            "mujoco",
            FAMILY_DEFENSES,
            columns("mujoco")[1:-1],
            "tab:mujoco",
            "MuJoCo, under-trained victims (setting A)",
        ),
        table_defense_best(
            results,
            reported,
            "mujoco_defense",
            "tab:mujoco_defense",
            "MuJoCo, negated-reward target (setting B); best attack: the victim's own reward "
            "under the attack that lowers it most",
            negated=True,
        ),
        _family_table(
            results,
            reported,
            "minigrid_coords",
            FAMILY_DEFENSES,
            columns("minigrid_coords")[1:-1],
            "tab:minigrid_coords",
            "MiniGrid with coordinate states",
        ),
        _family_table(
            results,
            reported,
            "minigrid_rgb",
            FAMILY_DEFENSES,
            columns("minigrid_rgb")[1:-1],
            "tab:minigrid_rgb",
            "MiniGrid with RGB image states",
        ),
        table_defense_best(
            results, reported, "minigrid_defense", "tab:minigrid_defense", "MiniGrid defenses (coordinate states)"
        ),
        table_training_time(results, reported),
    ]


# --- rendering -------------------------------------------------------------------------


def apply_bold(table: TableModel, mode: str) -> None:
    """The paper's rule: per row, bold the best value among the compared columns.  Reproduced
    values compete only where a verdict may use them: a row or cell marked :data:`FLAGS` (its victim
    or target does not do its task, or there is no room to attack) or :data:`PARTIAL` (a best
    attack over some of the attacks only) is never bold."""
    if table.better not in ("higher", "lower"):
        return
    for row in table.rows:
        idx = table.bold_columns or tuple(range(len(row.cells)))
        if mode != "reported":
            idx = () if row.flag else tuple(i for i in idx if not row.cells[i].flag)
        values = {i: row.cells[i].value(mode) for i in idx if row.cells[i].value(mode) is not None}
        for c in row.cells:
            c.bold = False
        if values:
            pick = max if table.better == "higher" else min
            best = pick(values.values())
            for i, v in values.items():
                if v == best:
                    row.cells[i].bold = True


def environment() -> jinja2.Environment:
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(TEMPLATES),
        autoescape=False,
        undefined=jinja2.StrictUndefined,
        block_start_string="((*",
        block_end_string="*))",
        variable_start_string="((",
        variable_end_string="))",
        comment_start_string="((=",
        comment_end_string="=))",
        trim_blocks=True,
        lstrip_blocks=True,
    )
    env.filters["latex"] = latex_escape
    env.filters["num"] = _num
    env.filters["pct"] = lambda x: f"{x:+.1f}\\%"
    env.filters["paren"] = lambda s: f"({s})"
    return env


def _num(x: float | None, ref: float | None = None) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "--"
    scale = abs(ref) if ref is not None else abs(x)
    return f"{x:.2f}" if scale < 10 else f"{x:.0f}"


def render_table(table: TableModel, mode: str, n_records: int) -> str:
    if mode not in MODES:
        raise ConfigError(f"mode must be one of {MODES}, got {mode!r}")
    apply_bold(table, mode)
    return environment().get_template("table.tex.j2").render(table=table, mode=mode, n_records=n_records)


def write_tables(
    results_dir: str | Path, out: str | Path, mode: str = "both", standard_only: bool = True
) -> list[Path]:
    from harness.core.io import atomic_write_text
    from harness.results import load_episodes, load_records

    cells = load_records(results_dir)
    cells = _with_training_hours(cells, results_dir)
    results = Results(cells, load_episodes(results_dir), standard_only)
    reported = load_reported()
    out = Path(out)
    written = []
    for table in build_tables(results, reported):
        path = out / f"{table.name}.tex"
        atomic_write_text(path, render_table(table, mode, len(cells)))
        written.append(path)
    return written


def _with_training_hours(cells: pd.DataFrame, results_dir) -> pd.DataFrame:
    from harness.results import iter_records

    hours = {}
    for r in iter_records(results_dir):
        training = r["victim"].get("training") or {}
        if "train_wall_time_s" in training:
            hours[r["key"]] = training["train_wall_time_s"] / 3600
    cells = cells.copy()
    cells["train_hours"] = cells["key"].map(hours)
    return cells
