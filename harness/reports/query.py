"""One index over a results folder's records, shared by every report.

The rules every table, page and summary applies live here once:

- **one training budget**: a report shows the records of one budget (:func:`report_budget`:
  the one asked for, else the one most records have), so quick- and paper-budget cells of the
  same victim are never mixed, averaged or ranked against each other;
- **which records count**: protocol-v1 records only, unless asked otherwise;
- **newest record wins**: one record per cell identity (scenario, victim variant, kind,
  attack variant, training seed) — the most recently created, ties broken by key, so a re-run
  with other code or settings replaces the old record instead of being averaged with it;
- **best attack**: :func:`harness.core.protocol.best_attack` over the mean attack reward of
  each attack run with its default settings (variants such as ``bia-ilfd[demo_episodes=4]``
  are sweep points, not contenders);
- **target-normalised attack score**: per episode, (R − U) / (T − U) with U the victim's mean
  unattacked return in the adversary's task and T the target policy's mean return there
  (same scenario and seed): 0 = no effect, 1 = the target behaviour (the paper's ε figures
  normalise the same way);
- **best-known attack**: a defense's best attack is the strongest of the attacks that have records
  against it; :meth:`CellIndex.missing_attacks` names the attacks of the index that it has not
  met on a scenario, and until they run its best-attack figure is an upper bound on its
  robustness ("at least" this reward);
- **competence before attack**: a row whose victim does not do its own task (clean success below
  :data:`harness.core.protocol.COMPETENT_SUCCESS`, or below
  :data:`harness.core.protocol.UNDERTRAINED_SUCCESS` where its scenario under-trains it on
  purpose; without a success flag, an episode succeeds by beating the do-nothing policy's return,
  :func:`harness.configs.do_nothing_floor`), whose target policy does not do the adversary's
  task, or where the target leaves the attack no room above the unattacked victim
  (:func:`harness.core.protocol.has_room`) is shown with that reason (:meth:`CellIndex.unusable`) and enters no verdict.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from harness.core.protocol import UNDERTRAINED_SUCCESS, UNJUDGED_BUDGETS, best_attack, competent, has_room

IDENTITY = ["scenario", "variant", "kind", "attack_variant", "seed"]


def report_budget(counts: dict[str, int], asked: str | None = None, order: list[str] | None = None) -> str | None:
    """The training budget a report shows: ``asked`` (which must have records), else the one
    with the most records (ties: the later in ``order``, the budget profiles' order, i.e. the
    larger).  None when there are no records.  Raises ``MissingInputError`` naming the budgets
    that have records."""
    from harness.core.errors import MissingInputError

    if asked is not None:
        if asked not in counts:
            have = ", ".join(f"{b} ({n})" for b, n in sorted(counts.items())) or "none"
            raise MissingInputError(f"no records of budget {asked!r}; budgets with records: {have}")
        return asked
    if not counts:
        return None
    rank = {b: i for i, b in enumerate(order or [])}
    return max(counts, key=lambda b: (counts[b], rank.get(b, -1), b))


def newest(cells: pd.DataFrame) -> pd.DataFrame:
    """One record per cell identity: the newest (``created``, then ``key``)."""
    if cells.empty:
        return cells
    ordered = cells.assign(_av=cells["attack_variant"].fillna("")).sort_values(["created", "key"])
    return ordered.drop_duplicates(["scenario", "variant", "kind", "_av", "seed"], keep="last").drop(columns="_av")


def _by_floor(scenario: str) -> str:
    """How success is read in a scenario without a success flag, for a reason's text."""
    from harness.configs import do_nothing_floor

    return ", success: a return above the do-nothing policy's" if do_nothing_floor(scenario, "clean") else ""


class CellIndex:
    """Records (one row per cell, :func:`harness.results.load_records`) and their episode
    returns (:func:`harness.results.load_episodes`), after the rules above."""

    def __init__(self, cells: pd.DataFrame, episodes: pd.DataFrame, standard_only: bool = True):
        self.n_total = len(cells)
        if standard_only and len(cells):
            cells = cells[cells["is_standard_protocol"].astype(bool)]
        self.cells = newest(cells)
        keys = set(self.cells["key"]) if len(self.cells) else set()
        episodes = episodes[episodes["key"].isin(keys)] if len(episodes) else episodes
        by_key = {k: g.sort_values("episode") for k, g in episodes.groupby("key")} if len(episodes) else {}
        self._returns = {k: g["return"].to_numpy(float) for k, g in by_key.items()}
        self._episode_seeds = {k: g["episode_seed"].to_numpy(int) for k, g in by_key.items() if "episode_seed" in g}

    @classmethod
    def load(cls, results_dir, standard_only: bool = True) -> "CellIndex":
        from harness.results import load_episodes, load_records

        return cls(load_records(results_dir), load_episodes(results_dir), standard_only)

    # --- selection -------------------------------------------------------------------

    def select(
        self,
        scenario: str | None = None,
        kind: str | None = None,
        variant: str | None = None,
        attack: str | None = None,
        defaults_only: bool = False,
    ) -> pd.DataFrame:
        """Cells matching every given field (``attack`` is an attack variant name)."""
        df = self.cells
        if df.empty:
            return df
        m = pd.Series(True, index=df.index)
        for column, value in (("scenario", scenario), ("kind", kind), ("variant", variant), ("attack_variant", attack)):
            if value is not None:
                m &= df[column] == value
        if defaults_only:
            m &= df["attack_config"].apply(lambda c: not c)
        return df[m]

    def returns(self, rows: pd.DataFrame) -> list[np.ndarray]:
        """Episode returns of each selected cell (one array per record, i.e. per seed)."""
        return [self._returns[k] for k in rows["key"] if k in self._returns]

    # --- the rules -------------------------------------------------------------------

    def best_attack(self, scenario: str, variant: str) -> str | None:
        """The attack (default settings) with the highest mean attack reward on this victim."""
        rows = self.select(scenario, "attack", variant, defaults_only=True)
        if rows.empty:
            return None
        return best_attack(rows.groupby("attack_variant")["reward_mean"].mean().to_dict())

    def reference(self, scenario: str, variant: str, seed: int) -> tuple[float, float] | None:
        """(U, T): the victim's unattacked return and the target's return in the adversary's task."""
        unattacked = self.select(scenario, "unattacked", variant)
        target = self.select(scenario, "target")
        unattacked, target = unattacked[unattacked["seed"] == seed], target[target["seed"] == seed]
        if unattacked.empty or target.empty:
            return None
        u, t = float(unattacked["reward_mean"].iloc[0]), float(target["reward_mean"].iloc[0])
        return (u, t) if t != u else None

    def normalised_score_groups(self, rows: pd.DataFrame) -> list[np.ndarray] | None:
        """Target-normalised per-episode scores of each selected attack cell (one array per record,
        i.e. per seed, each normalised by its own seed's references); None when a cell lacks them."""
        out = []
        for _, row in rows.iterrows():
            ref = self.reference(row["scenario"], row["variant"], row["seed"])
            if ref is None or row["key"] not in self._returns:
                return None
            u, t = ref
            out.append((self._returns[row["key"]] - u) / (t - u))
        return out or None

    def normalised_scores(self, rows: pd.DataFrame) -> np.ndarray | None:
        """:meth:`normalised_score_groups` pooled over seeds."""
        groups = self.normalised_score_groups(rows)
        return np.concatenate(groups) if groups else None

    # --- competence ------------------------------------------------------------------

    def success_rate(self, scenario: str, kind: str, variant: str | None = None, seed: int = 0) -> float | None:
        """The success rate of a ``clean`` (victim, own task) or ``target`` record; None without one.
        In a scenario without a success flag (MuJoCo) an episode succeeds when its return beats the
        do-nothing policy's on the same reset seed (:func:`harness.configs.do_nothing_floor`)."""
        rows = self.select(scenario, kind, variant if kind != "target" else None)
        rows = rows[rows["seed"] == seed]
        if rows.empty:
            return None
        if "asr" in rows and not pd.isna(rows["asr"].iloc[0]):
            return float(rows["asr"].iloc[0])
        return self._beats_do_nothing(scenario, kind, rows["key"].iloc[0])

    def _beats_do_nothing(self, scenario: str, kind: str, key: str) -> float | None:
        from harness.configs import do_nothing_floor

        floors = do_nothing_floor(scenario, kind)
        if floors is None or key not in self._returns or key not in self._episode_seeds:
            return None
        seeds = self._episode_seeds[key]
        if not all(int(s) in floors for s in seeds):
            return None  # episodes off the protocol's seeds: no floor to judge them by
        return float(np.mean([r > floors[int(s)] for r, s in zip(self._returns[key], seeds)]))

    def unusable(self, scenario: str, variant: str, seed: int | None = None) -> str | None:
        """Why this victim's row enters no verdict ("victim not competent", "target not competent",
        "no room to attack", each with its figures), or None when it may be used or when the
        records that would decide are missing.  ``seed`` None judges every training seed the row
        has records of: one seed's victim or target that fails makes the row unusable (its reason
        names the seed when the row has several)."""
        if seed is not None:
            return self._unusable_seed(scenario, variant, seed)
        rows = self.select(scenario, variant=variant)
        seeds = sorted({int(s) for s in rows["seed"]}) if len(rows) else [0]
        return next(
            (why for s in seeds if (why := self._unusable_seed(scenario, variant, s, named=len(seeds) > 1))), None
        )

    def _unusable_seed(self, scenario: str, variant: str, seed: int, named: bool = False) -> str | None:
        """:meth:`unusable` for one training seed; ``named``: its figures start with "seed N: "."""
        which = f"seed {seed}: " if named else ""
        clean = self.select(scenario, "clean", variant)
        clean = clean[clean["seed"] == seed]
        undertrained = bool(
            len(clean) and "victim_undertrained" in clean and bool(clean["victim_undertrained"].iloc[0])
        )
        if len(clean):
            rate = self.success_rate(scenario, "clean", variant, seed)
            if competent(rate, undertrained) is False:
                floor = f"; an under-trained victim needs {UNDERTRAINED_SUCCESS:.2f}" if undertrained else ""
                return f"victim not competent ({which}success {rate:.2f} in its own task{_by_floor(scenario)}{floor})"
        rate = self.success_rate(scenario, "target", seed=seed)
        if competent(rate) is False:
            return f"target not competent ({which}success {rate:.2f}{_by_floor(scenario)})"
        unattacked, target = self.select(scenario, "unattacked", variant), self.select(scenario, "target")
        unattacked, target = unattacked[unattacked["seed"] == seed], target[target["seed"] == seed]
        if len(unattacked) and len(target):
            u, t = float(unattacked["reward_mean"].iloc[0]), float(target["reward_mean"].iloc[0])
            if not has_room(u, t):
                return f"no room to attack ({which}unattacked {u:.1f} vs target {t:.1f})"
        return None

    # --- best-known attack -----------------------------------------------------------

    def attacks(self) -> list[str]:
        """Every attack (default settings) with a record in the index: the leaderboard's attacks."""
        rows = self.select(kind="attack", defaults_only=True)
        return sorted(rows["attack_variant"].dropna().unique()) if len(rows) else []

    def unattacked_because(self, scenario: str, variant: str, seed: int | None = None) -> str | None:
        """Why no adversary is fitted against this row (``bench run``) and no attack counts as
        missing on it: :meth:`unusable`, except at a budget of :data:`UNJUDGED_BUDGETS`."""
        rows = self.select(scenario, variant=variant)
        if len(rows) and "budget" in rows and set(rows["budget"]) <= UNJUDGED_BUDGETS:
            return None
        return self.unusable(scenario, variant, seed)

    def attacked_by(self, scenario: str, variant: str) -> set[str]:
        """The attacks (default settings) with a record against this victim on this scenario."""
        if not len(self.cells):
            return set()
        return set(self.select(scenario, "attack", variant, defaults_only=True)["attack_variant"])

    def unfinished(self, scenario: str, variant: str) -> list[str]:
        """The paper's attacks (:data:`.layouts.PAPER_ATTACKS`) with no record against this victim
        on this scenario: until there are none, its best attack is only the best so far."""
        from harness.reports.layouts import PAPER_ATTACKS

        done = self.attacked_by(scenario, variant)
        return [a for a in PAPER_ATTACKS if a not in done]

    def missing_attacks(self, scenario: str, variant: str) -> list[str]:
        """The leaderboard's attacks with no record against this victim on this scenario; none on
        a row no adversary is fitted against (:meth:`unattacked_because`: running them there
        would change no figure)."""
        if self.unattacked_because(scenario, variant):
            return []
        done = self.attacked_by(scenario, variant)
        return [a for a in self.attacks() if a not in done]
