"""Expand a run request (defenses × attacks × scenarios × seeds) into a job graph."""

from __future__ import annotations

import dataclasses
from typing import Any

from harness import registry
from harness.configs import load_budget
from harness.pipeline.jobs import Job, demos_spec, target_spec, variant_name, victim_spec
from harness.protocol import Protocol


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

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["protocol"] = self.protocol.to_dict()
        return d


def plan(request: RunRequest) -> list[Job]:
    """Jobs in dependency order: each victim, then each adversary it needs, then the cells."""
    protocol_dict = request.protocol.to_dict()
    jobs: list[Job] = []
    attacks = [registry.make_attack(a, **cfg) for a, cfg in request.attacks]
    for scenario_id in request.scenarios:
        scenario = registry.scenario_spec(scenario_id)
        epsilon = request.protocol.epsilon_for(scenario.image_obs)
        for seed in request.seeds:
            target_jobs, upstream = upstream_jobs(scenario_id, seed, request.budget, request.protocol, attacks)
            jobs.extend(target_jobs)
            for defense_id, defense_config in request.defenses:
                vspec = victim_spec(defense_id, defense_config, scenario_id, request.budget, seed,
                                    request.protocol)
                name = variant_name(defense_id, defense_config)
                train = Job("train_victim", vspec, (), f"train {name} victim on {scenario_id} (seed {seed})")
                jobs.append(train)
                common = {"scenario": scenario_id, "defense": defense_id, "defense_config": defense_config,
                          "victim": {"source": "harness", "key": train.key},
                          "budget": request.budget, "seed": seed, "protocol": protocol_dict}
                jobs.append(Job("evaluate", {**common, "kind": "clean"}, (train.key,),
                                f"evaluate {name} clean on {scenario_id} (seed {seed})"))
                jobs.extend(attack_jobs(common, request.attacks, epsilon, (train.key,), upstream))
    return jobs


def upstream_jobs(scenario_id: str, seed: int, budget: str, protocol: Protocol,
                  attacks: list) -> tuple[list[Job], dict[str, str]]:
    """The target policy, its evaluation and its demonstrations, if any attack needs them."""
    jobs: list[Job] = []
    upstream: dict[str, str] = {}
    if not any(att.needs for att in attacks):
        return jobs, upstream
    target = Job("train_target", target_spec(scenario_id, budget, seed, protocol), (),
                 f"train target policy on {scenario_id} (seed {seed})")
    upstream["target"] = target.key
    jobs.append(target)
    jobs.append(Job("evaluate", {"kind": "target", "scenario": scenario_id, "defense": "target",
                                 "defense_config": {}, "victim": {"source": "harness", "key": target.key},
                                 "budget": budget, "seed": seed, "protocol": protocol.to_dict()},
                    (target.key,), f"evaluate target policy on {scenario_id} (seed {seed})"))
    for n in sorted({att.demo_episodes(protocol) for att in attacks if "demos" in att.needs}):
        demos = Job("collect_demos", demos_spec(target.key, scenario_id, n, seed), (target.key,),
                    f"collect {n} demonstrations of the target on {scenario_id} (seed {seed})")
        upstream[f"demos:{n}"] = demos.key
        jobs.append(demos)
    return jobs, upstream


def attack_jobs(common: dict[str, Any], attacks, epsilon: float, deps: tuple[str, ...],
                upstream: dict[str, str] | None = None) -> list[Job]:
    """Fit (if needed) and evaluate each (attack id, config) against one victim."""
    jobs: list[Job] = []
    where = (f"{variant_name(common['defense'], common['defense_config'])} on {common['scenario']} "
             f"(seed {common['seed']})")
    scenario = registry.scenario_spec(common["scenario"])
    for attack_id, attack_config in attacks:
        attack = registry.make_attack(attack_id, **attack_config)
        name = variant_name(attack_id, attack_config)
        spec = {**common, "kind": "attack", "attack": attack_id, "attack_version": attack.spec.version,
                "attack_config": attack_config, "epsilon": epsilon}
        evaluate_deps = deps
        if attack.needs:
            wanted = {n: (f"demos:{attack.demo_episodes(Protocol(**common['protocol']))}" if n == "demos" else n)
                      for n in attack.needs}
            missing = [n for n, k in wanted.items() if k not in (upstream or {})]
            if missing:
                raise NotImplementedError(f"attack {attack_id!r} needs {missing}, which this run cannot provide")
            spec["upstream"] = {n: upstream[k] for n, k in wanted.items()}  # type: ignore[index]
            evaluate_deps = deps + tuple(spec["upstream"].values())
        if attack.needs_fit:
            steps = load_budget(common["budget"], scenario.family).adversary_steps if common["budget"] else None
            fit_spec = {**spec, "resolved_config": attack.cache_config(scenario), "adversary_steps": steps}
            fit_spec.pop("kind")
            fit = Job("fit_adversary", fit_spec, evaluate_deps, f"fit {name} adversary against {where}")
            jobs.append(fit)
            spec["adversary_key"] = fit.key
            evaluate_deps = evaluate_deps + (fit.key,)
        jobs.append(Job("evaluate", spec, evaluate_deps, f"evaluate {name} against {where}"))
    return jobs

