"""Expand a run request (defenses × attacks × scenarios × seeds) into a job graph."""

from __future__ import annotations

import dataclasses
from typing import Any

from harness.core import registry
from harness.core.protocol import Protocol
from harness.pipeline.jobs import Job, VictimRef, unique_jobs, upstream_jobs, victim_cells, victim_job


@dataclasses.dataclass(frozen=True)
class RunRequest:
    """One ``bench run``: the frozen config that is saved beside its results."""

    defenses: tuple[tuple[str, dict[str, Any]], ...]
    """(defense id, its config) pairs: the same id may appear with several configs (sweeps)."""
    attacks: tuple[tuple[str, dict[str, Any]], ...]
    """(attack id, its config) pairs, likewise."""
    scenarios: tuple[str, ...]
    budget: str = "quick"
    seeds: tuple[int, ...] = (0,)
    protocol: Protocol = Protocol()
    scored: bool = False
    """Plan the target policy and the unattacked cells even when no attack needs the target: the T
    and U of the target-normalised score that the leaderboard ranks by."""

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["protocol"] = self.protocol.to_dict()
        return d


def plan(request: RunRequest) -> list[Job]:
    """Jobs in dependency order: each scenario's target policy and demonstrations (if an
    attack needs them), then each victim, its cells, and the adversaries they need; each job
    once (:func:`unique_jobs`)."""
    jobs: list[Job] = []
    attacks = [registry.make_attack(a, **cfg) for a, cfg in request.attacks]
    for scenario_id in request.scenarios:
        for seed in request.seeds:
            upstream = upstream_jobs(scenario_id, seed, request.budget, request.protocol, attacks, request.scored)
            jobs.extend(upstream.jobs)
            for defense_id, defense_config in request.defenses:
                train = victim_job(defense_id, defense_config, scenario_id, request.budget, seed, request.protocol)
                jobs.append(train)
                jobs.extend(
                    victim_cells(
                        VictimRef.trained(train),
                        scenario_id,
                        request.budget,
                        seed,
                        request.protocol,
                        list(request.attacks),
                        upstream,
                    )
                )
    return unique_jobs(jobs)
