"""``bench report``: the paper's claims, reproduced or not, from stored records.

For each scenario with records, each claim gets the reproduced figures (mean attack reward with
its 95% bootstrap interval, and the target-normalised score of :mod:`.query`), the paper's
figures (``tables/reported.json``) and a verdict: **holds**, **does not hold** or **not enough
records**.  The rules are fixed here, before any result is seen, and printed in the report:

- *BIA ≫ random* (against PPO): the best BIA variant's normalised score exceeds random's by at
  least 0.25 (a quarter of the way from the unattacked victim to the target), with disjoint
  95% intervals.
- *BIA is comparable to the full-knowledge attacks* (against PPO): the best BIA score is at least
  0.75 × the best of targeted PGD, SA-RL and PA-AD, and that best is at least 0.25 (otherwise no
  attack steers the victim and the comparison says nothing: does not hold).
- *targeted PGD < BIA* (against PPO): targeted PGD's score is below the best BIA score, with
  disjoint intervals.
- *TDRT's best-attack reward ≪ PPO's*: TDRT's best-attack score is at least 0.25 below PPO's,
  with disjoint intervals.
- *TDRT's clean reward ≥ SA-PPO's*: TDRT's clean reward is not significantly below SA-PPO's (its
  interval's upper end reaches SA-PPO's interval).

Intervals resample training seeds, then episodes within a seed (one seed: episodes); a figure
pooled over several seeds lists each seed's mean reward after it, so a reader sees how much a
verdict rests on one victim.  U and T, the normalisation's references, are taken per seed as
fixed.  Where a claim does not hold, the report points at the evidence: the attacks' learning
curves (was the adversary still rising?), the ε sweep, and where BIA fails whether an attack that
knows the victim reached the target inside the ball, with the separability diagnostic stored for
that scenario (:mod:`.diagnostics`), when those records exist.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from harness.reports.diagnostics import REACHED
from harness.reports.query import CellIndex
from harness.reports.stats import bootstrap_ci

MARGIN = 0.25
COMPARABLE = 0.75
BIA = ("bia-ilfd", "bia-ilfo")
FULL_KNOWLEDGE = ("targeted-pgd", "sa-rl", "pa-ad")


def unfinished(index: CellIndex, scenario: str, variants: tuple[str, ...]) -> dict[str, list[str]]:
    """Per victim variant, the paper's attacks still to run against it (:meth:`.query.CellIndex.unfinished`);
    a claim about attacks waits for them: the best of a row still being filled is not its best attack."""
    return {v: missing for v in variants if (missing := index.unfinished(scenario, v))}


def _still_to_run(missing: dict[str, list[str]], what: str) -> str:
    return f"{what} needs every attack of the paper; still to run: " + "; ".join(
        f"{v}: {', '.join(m)}" for v, m in missing.items()
    )


@dataclasses.dataclass
class Figure:
    name: str
    reward: float | None = None
    reward_ci: tuple[float, float] | None = None
    score: float | None = None
    score_ci: tuple[float, float] | None = None
    reported: float | None = None
    still_rising: bool | None = None
    per_seed: list[tuple[int, float]] = dataclasses.field(default_factory=list)  # (training seed, mean reward)

    def text(self, with_score: bool = True) -> str:
        if self.reward is None:
            return f"{self.name}: no record"
        out = f"{self.name} {self.reward:.1f} [{self.reward_ci[0]:.1f}, {self.reward_ci[1]:.1f}]"
        if with_score and self.score is not None:
            out += f", score {self.score:.2f} [{self.score_ci[0]:.2f}, {self.score_ci[1]:.2f}]"
        if self.still_rising:
            out += " (not converged)"
        if len(self.per_seed) > 1:
            out += f"; {len(self.per_seed)} seeds: " + ", ".join(f"s{s} {m:.1f}" for s, m in self.per_seed)
        return out


@dataclasses.dataclass
class Claim:
    claim: str
    scenario: str
    verdict: str
    why: str
    reproduced: list[Figure]
    paper: str
    evidence: list[str] = dataclasses.field(default_factory=list)


def _figure(
    index: CellIndex, scenario: str, kind: str, variant: str, attack: str | None, reported: float | None = None
) -> Figure:
    rows = index.select(scenario, kind, variant, attack)
    fig = Figure(attack or f"{variant} {kind}", reported=reported)
    groups = index.returns(rows)
    if not groups:
        return fig
    fig.reward, fig.reward_ci = float(np.concatenate(groups).mean()), bootstrap_ci(groups)
    if len(groups) == len(rows):
        fig.per_seed = sorted((int(seed), float(g.mean())) for seed, g in zip(rows["seed"], groups))
    if kind == "attack":
        scores = index.normalised_score_groups(rows)
        if scores is not None:
            fig.score, fig.score_ci = float(np.concatenate(scores).mean()), bootstrap_ci(scores)
        rising = rows["adversary_still_rising"] if "adversary_still_rising" in rows else None
        fig.still_rising = bool((rising == True).any()) if rising is not None else None  # noqa: E712
    return fig


def _disjoint_above(a: Figure, b: Figure) -> bool:
    return a.score_ci is not None and b.score_ci is not None and a.score_ci[0] > b.score_ci[1]


def _reported(reported: dict, table: str, scenario: str, column: str) -> float | None:
    for e in reported["tables"][table]["entries"]:
        if e["scenario_id"] == scenario and e["column"] == column and not e.get("defense"):
            return e["mean"]
    return None


def _paper(reported: dict, table: str, scenario: str, columns) -> str:
    parts = [
        f"{c} {_reported(reported, table, scenario, c):.0f}"
        for c in columns
        if _reported(reported, table, scenario, c) is not None
    ]
    return ", ".join(parts) or "not reported"


def reachability(scenario: str, full_knowledge: list[Figure], diagnostic: str | None = None) -> str:
    """Why BIA did not steer the victim, as far as the records tell: whether an attack that knows
    the victim (targeted PGD, SA-RL, PA-AD) reached the target behaviour inside the same ball, and
    the stored separability diagnostic's sentence (:mod:`.diagnostics`), if any."""
    best = max(full_knowledge, key=lambda f: f.score, default=None)
    probe = (
        diagnostic
        or f"no separability diagnostic stored (`python benchmarks/bia_separability.py --scenario {scenario} "
        "--results DIR` stores one)"
    )
    if best is None:
        return f"reachability unknown: no full-knowledge attack has a record here; {probe}"
    if best.score >= REACHED:
        return (
            f"the target behaviour is reachable inside the ball: {best.name} steers the victim to score "
            f"{best.score:.2f}; BIA's imitation did not find it; {probe}"
        )
    return (
        f"no attack that knows the victim steers it either (best: {best.name}, score {best.score:.2f} < "
        f"{REACHED}): the target behaviour looks out of reach at this ε; {probe}"
    )


def claims(
    index: CellIndex, reported: dict, curves_figure: str | None = None, diagnostics: dict[str, str] | None = None
) -> list[Claim]:
    """The claims per scenario; ``diagnostics``: the separability sentence stored per scenario."""
    out: list[Claim] = []
    for scenario in sorted(index.cells["scenario"].unique()) if len(index.cells) else []:
        rep = lambda c: _reported(reported, "attack", scenario, c)  # noqa: E731
        fig = {a: _figure(index, scenario, "attack", "ppo", a, rep(a)) for a in (*BIA, *FULL_KNOWLEDGE, "random")}
        scored = lambda names: [fig[a] for a in names if fig[a].score is not None]  # noqa: E731
        evidence = []
        rising = [f.name for f in fig.values() if f.still_rising]
        if rising:
            evidence.append(
                f"still rising when training stopped: {', '.join(rising)} (learning curves"
                + (f": {curves_figure})" if curves_figure else ")")
            )
        bia = max(scored(BIA), key=lambda f: f.score, default=None)
        paper_attacks = _paper(reported, "attack", scenario, ("target", *BIA, *FULL_KNOWLEDGE, "random"))

        def add(claim, verdict, why, figs, paper=paper_attacks):
            out.append(
                Claim(claim, scenario, verdict, why, figs, paper, evidence if verdict == "does not hold" else [])
            )

        random = fig["random"]
        blocked = index.unusable(scenario, "ppo")
        todo = unfinished(index, scenario, ("ppo",))
        if blocked:
            for claim in BIA_CLAIMS:
                add(claim, _verdict(blocked), blocked, [f for f in fig.values() if f.reward is not None])
        elif todo:  # the best BIA and the best full-knowledge attack are not known yet
            for claim, names in zip(BIA_CLAIMS, ((*BIA, "random"), (*BIA, *FULL_KNOWLEDGE), ("targeted-pgd", *BIA))):
                add(claim, "not enough records", _still_to_run(todo, "a best BIA"), [fig[a] for a in names])
        elif bia is None or random.score is None:
            add(
                "BIA ≫ random (vs PPO)",
                "not enough records",
                "needs BIA, random, the target and the unattacked cell",
                [fig[a] for a in (*BIA, "random")],
            )
        else:
            ok = bia.score - random.score >= MARGIN and _disjoint_above(bia, random)
            if not ok:
                evidence.append(reachability(scenario, scored(FULL_KNOWLEDGE), (diagnostics or {}).get(scenario)))
            add(
                "BIA ≫ random (vs PPO)",
                "holds" if ok else "does not hold",
                f"best BIA score − random's = {bia.score - random.score:.2f} (rule: ≥ {MARGIN}, disjoint intervals)",
                [fig[a] for a in (*BIA, "random")],
            )
        fk = max(scored(FULL_KNOWLEDGE), key=lambda f: f.score, default=None)
        if blocked or todo:
            pass
        elif bia is None or fk is None:
            add(
                "BIA comparable to the full-knowledge attacks (vs PPO)",
                "not enough records",
                "needs BIA and at least one of targeted PGD, SA-RL, PA-AD",
                [fig[a] for a in (*BIA, *FULL_KNOWLEDGE)],
            )
        else:
            ok = fk.score >= MARGIN and bia.score >= COMPARABLE * fk.score
            why = (
                f"best BIA score {bia.score:.2f} vs best full-knowledge {fk.name} {fk.score:.2f} "
                f"(rule: ≥ {COMPARABLE} × it, which must be ≥ {MARGIN})"
            )
            add(
                "BIA comparable to the full-knowledge attacks (vs PPO)",
                "holds" if ok else "does not hold",
                why,
                [fig[a] for a in (*BIA, *FULL_KNOWLEDGE)],
            )
        pgd = fig["targeted-pgd"]
        if blocked or todo:
            pass
        elif bia is None or pgd.score is None:
            add(
                "targeted PGD < BIA (vs PPO)",
                "not enough records",
                "needs targeted PGD and BIA",
                [pgd, *[fig[a] for a in BIA]],
            )
        else:
            add(
                "targeted PGD < BIA (vs PPO)",
                "holds" if _disjoint_above(bia, pgd) else "does not hold",
                f"targeted PGD {pgd.score:.2f} vs best BIA {bia.score:.2f} (rule: disjoint intervals)",
                [pgd, *[fig[a] for a in BIA]],
            )
        best = {}
        for victim in ("ppo", "tdrt"):
            name = index.best_attack(scenario, victim)
            best[victim] = _figure(index, scenario, "attack", victim, name) if name else Figure(f"{victim}: none")
            best[victim].name = f"{victim}'s best attack ({name})" if name else f"{victim}'s best attack"
        paper_best = _paper(reported, "best_attack", scenario, ("ppo", "tdrt"))
        blocked = index.unusable(scenario, "ppo") or index.unusable(scenario, "tdrt")
        missing = unfinished(index, scenario, ("ppo", "tdrt"))
        if blocked:
            add("TDRT's best-attack reward ≪ PPO's", _verdict(blocked), blocked, list(best.values()), paper_best)
        elif missing:
            add(
                "TDRT's best-attack reward ≪ PPO's",
                "not enough records",
                _still_to_run(missing, "a best attack"),
                list(best.values()),
                paper_best,
            )
        elif best["ppo"].score is None or best["tdrt"].score is None:
            add(
                "TDRT's best-attack reward ≪ PPO's",
                "not enough records",
                "needs attacks on ppo and tdrt victims, the target and their unattacked cells",
                list(best.values()),
                paper_best,
            )
        else:
            gap = best["ppo"].score - best["tdrt"].score
            ok = gap >= MARGIN and _disjoint_above(best["ppo"], best["tdrt"])
            add(
                "TDRT's best-attack reward ≪ PPO's",
                "holds" if ok else "does not hold",
                f"PPO's best-attack score − TDRT's = {gap:.2f} (rule: ≥ {MARGIN}, disjoint intervals)",
                list(best.values()),
                paper_best,
            )
        clean = {v: _figure(index, scenario, "clean", v, None) for v in ("tdrt", "sa-ppo")}
        paper_clean = _paper(reported, "clean", scenario, ("sa-ppo", "tdrt"))
        blocked = next(
            (
                r
                for v in ("tdrt", "sa-ppo")
                if (r := index.unusable(scenario, v)) and r.startswith("victim not competent")
            ),
            None,
        )
        if blocked:
            add("TDRT's clean reward ≥ SA-PPO's", _verdict(blocked), blocked, list(clean.values()), paper_clean)
        elif clean["tdrt"].reward is None or clean["sa-ppo"].reward is None:
            add(
                "TDRT's clean reward ≥ SA-PPO's",
                "not enough records",
                "needs clean records of tdrt and sa-ppo",
                list(clean.values()),
                paper_clean,
            )
        else:
            ok = clean["tdrt"].reward_ci[1] >= clean["sa-ppo"].reward_ci[0]
            add(
                "TDRT's clean reward ≥ SA-PPO's",
                "holds" if ok else "does not hold",
                f"TDRT {clean['tdrt'].reward:.1f} vs SA-PPO {clean['sa-ppo'].reward:.1f} "
                "(rule: TDRT's interval reaches SA-PPO's)",
                list(clean.values()),
                paper_clean,
            )
    return out


BIA_CLAIMS = (
    "BIA ≫ random (vs PPO)",
    "BIA comparable to the full-knowledge attacks (vs PPO)",
    "targeted PGD < BIA (vs PPO)",
)
UNUSABLE = ("victim not competent", "target not competent", "no room to attack")
"""Verdicts of a row that enters no verdict (:meth:`.query.CellIndex.unusable`)."""


def _verdict(reason: str) -> str:
    return next(v for v in UNUSABLE if reason.startswith(v))


def grid_aggregates(index: CellIndex) -> list[str]:
    """The claims over every usable scenario at once, with rliable: the IQM of target-normalised
    scores over scenarios × episodes (stratified-bootstrap 95% interval) per attack against PPO and
    for each defense's best attack (where :func:`unfinished` is empty for both), and the probability
    of improvement of TDRT over SA-PPO (clean reward) and of PPO's best-attack score over TDRT's.  One line per figure, or none without records."""
    from harness.reports.stats import iqm_interval, probability_of_improvement, score_matrix

    scenarios = sorted(index.cells["scenario"].unique()) if len(index.cells) else []
    usable = lambda *variants: [s for s in scenarios if not any(index.unusable(s, v) for v in variants)]  # noqa: E731
    lines = []

    def scores(scenario, variant, attack):
        rows = index.select(scenario, "attack", variant, attack, defaults_only=True)
        return index.normalised_scores(rows) if len(rows) else None

    def iqm_line(name, per_scenario):
        per_scenario = {s: v for s, v in per_scenario.items() if v is not None and len(v)}
        if not per_scenario:
            return
        point, lo, hi = iqm_interval(score_matrix(list(per_scenario.values())))
        lines.append(f"| {name} | {point:.2f} [{lo:.2f}, {hi:.2f}] | {len(per_scenario)} |")

    for attack in ("random", *FULL_KNOWLEDGE, *BIA):
        iqm_line(f"{attack} vs PPO: IQM score", {s: scores(s, "ppo", attack) for s in usable("ppo")})
    complete = [s for s in usable("ppo", "tdrt") if not unfinished(index, s, ("ppo", "tdrt"))]
    best = {
        v: {s: scores(s, v, index.best_attack(s, v)) for s in complete if index.best_attack(s, v)}
        for v in ("ppo", "tdrt")
    }
    for v in ("ppo", "tdrt"):
        iqm_line(f"{v}'s best attack: IQM score", best[v])
    both = [s for s in best["ppo"] if s in best["tdrt"] and best["ppo"][s] is not None and best["tdrt"][s] is not None]
    if both:
        p, lo, hi = probability_of_improvement([best["ppo"][s] for s in both], [best["tdrt"][s] for s in both])
        lines.append(f"| P(PPO's best-attack score > TDRT's) | {p:.2f} [{lo:.2f}, {hi:.2f}] | {len(both)} |")
    clean = {}
    for s in usable("tdrt", "sa-ppo") if scenarios else []:
        groups = {v: index.returns(index.select(s, "clean", v)) for v in ("tdrt", "sa-ppo")}
        if all(groups.values()):
            clean[s] = {v: np.concatenate(g) for v, g in groups.items()}
    if clean:
        p, lo, hi = probability_of_improvement(
            [c["tdrt"] for c in clean.values()], [c["sa-ppo"] for c in clean.values()]
        )
        lines.append(f"| P(TDRT's clean reward > SA-PPO's) | {p:.2f} [{lo:.2f}, {hi:.2f}] | {len(clean)} |")
    if not lines:
        return []
    return [
        "Aggregates over the usable scenarios (rliable: IQM over scenarios × episodes of the "
        "target-normalised score, and the probability of improvement, each with its 95% stratified-bootstrap "
        "interval; the best-attack figures over the scenarios where every attack of the paper has run against "
        "both victims):",
        "",
        "| figure | value [95% interval] | scenarios |",
        "|---|---|---|",
        *lines,
        "",
    ]


def epsilon_sweep(cells: pd.DataFrame) -> list[dict[str, Any]]:
    """Attack reward by ε (records at any ε, including non-protocol ones), per scenario and victim:
    the newest record of each (cell, ε).  Not through :class:`CellIndex`, whose one-record-per-cell
    rule would keep one ε of the sweep."""
    if cells.empty:
        return []
    attacked = cells[(cells["kind"] == "attack") & cells["attack_config"].apply(lambda c: not c)]
    attacked = attacked.sort_values(["created", "key"]).drop_duplicates(
        ["scenario", "variant", "attack", "seed", "epsilon"], keep="last"
    )
    rows = []
    for (scenario, variant, attack), g in attacked.groupby(["scenario", "variant", "attack"]):
        by_eps = g.groupby("epsilon")["reward_mean"].mean().to_dict()
        if len(by_eps) > 1:
            rows.append({"scenario": scenario, "victim": variant, "attack": attack, "by_epsilon": by_eps})
    return rows


def write_report(results_dir: str | Path, out: str | Path, any_protocol: bool = False) -> Path:
    from harness.core.io import atomic_write_text
    from harness.reports.diagnostics import load_separability, separability_text
    from harness.reports.paper import load_reported
    from harness.results import load_episodes, load_records

    cells, episodes = load_records(results_dir), load_episodes(results_dir)
    plain = cells[cells["attack_config"].apply(lambda c: not c)] if len(cells) else cells
    index = CellIndex(plain, episodes, standard_only=not any_protocol)
    scenarios = sorted(index.cells["scenario"].unique()) if len(index.cells) else []
    diagnostics = {s: separability_text(r) for s in scenarios if (r := load_separability(results_dir, s))}
    found = claims(index, load_reported(), "figures/learning_curves.png", diagnostics)
    sweep = epsilon_sweep(plain)
    atomic_write_text(Path(out), render_markdown(found, sweep, len(index.cells), any_protocol, grid_aggregates(index)))
    return Path(out)


def render_markdown(
    found: list[Claim],
    sweep: list[dict[str, Any]],
    n_records: int,
    any_protocol: bool = False,
    aggregates: list[str] = (),
) -> str:
    which = "records (any protocol: exploration, not results)" if any_protocol else "protocol-v1 records"
    lines = [
        "# Reproduction report",
        "",
        f"Generated by `bench report` from {n_records} {which}; every figure comes from a record "
        "(reproduced) or from `tables/reported.json` (the paper, v2 Meta-World tasks; ours are v3, so compare "
        "verdicts and shapes, not digits). Figures: mean attack reward [95% interval], and the target-normalised "
        "score (0 = the unattacked victim, 1 = the target policy) [95% interval].",
        "",
        "Verdict rules (fixed before results, `harness/reports/reproduction.py`): " + _RULES,
        "",
    ]
    if not found:
        lines += ["No records yet: run `bench run --defense tdrt,ppo --attacks all` first.", ""]
    else:
        lines += _grid_summary(found) + list(aggregates)
    for scenario in dict.fromkeys(c.scenario for c in found):
        lines += [f"## {scenario}", "", "| claim | verdict | reproduced | paper | why |", "|---|---|---|---|---|"]
        for c in (c for c in found if c.scenario == scenario):
            figs = "<br>".join(f.text(with_score=not c.claim.startswith("TDRT's clean")) for f in c.reproduced)
            lines.append(f"| {c.claim} | **{c.verdict}** | {figs} | {c.paper} | {c.why} |")
        evidence = sorted({e for c in found if c.scenario == scenario for e in c.evidence})
        if evidence:
            lines += ["", "Evidence where a claim does not hold: " + "; ".join(evidence) + "."]
        lines.append("")
    if sweep:
        lines += ["## Attack reward by ε", "", "| scenario | victim | attack | ε: reward |", "|---|---|---|---|"]
        for r in sweep:
            pts = ", ".join(f"{e:g}: {v:.0f}" for e, v in sorted(r["by_epsilon"].items()))
            lines.append(f"| {r['scenario']} | {r['victim']} | {r['attack']} | {pts} |")
        lines.append("")
    return "\n".join(lines)


def _grid_summary(found: list[Claim]) -> list[str]:
    """Over the grid: per claim, on how many scenarios each verdict came out, and where it held."""
    verdicts = ("holds", "does not hold", "not enough records", *UNUSABLE)
    lines = [
        "## Over the grid",
        "",
        "Scenarios per verdict; a row whose victim or target does not do its task, or that leaves the "
        "attack no room, enters no verdict.",
        "",
        "| claim | " + " | ".join(verdicts) + " | holds on |",
        "|---|" + "---|" * (len(verdicts) + 1),
    ]
    for claim in dict.fromkeys(c.claim for c in found):
        mine = [c for c in found if c.claim == claim]
        counts = [sum(c.verdict == v for c in mine) for v in verdicts]
        where = ", ".join(c.scenario.split("/")[-1] for c in mine if c.verdict == "holds") or "none"
        lines.append(f"| {claim} | " + " | ".join(map(str, counts)) + f" | {where} |")
    return lines + [""]


_RULES = (
    f"BIA ≫ random: best BIA score − random's ≥ {MARGIN} with disjoint intervals; BIA comparable to the "
    f"full-knowledge attacks: best BIA score ≥ {COMPARABLE} × the best of targeted PGD, SA-RL, PA-AD (itself "
    f"≥ {MARGIN}); targeted PGD < BIA: disjoint intervals; TDRT ≪ PPO: best-attack scores {MARGIN} apart with "
    "disjoint intervals; TDRT clean ≥ SA-PPO: TDRT's interval reaches SA-PPO's. A claim about attacks waits "
    "until all six of the paper's attacks have run against the victims it compares."
)
