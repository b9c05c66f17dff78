"""Every job spec of a run and its cache key, built in one place.

A job is a kind and a JSON-able spec; its key is the SHA-256 of ``{"job": kind, **spec}``
(:func:`harness.core.io.content_key`), so the key hashes everything that determines the
output: plugin id and version, resolved settings (including the TOML data they read),
the budget entry that matters to this job, protocol, seed and upstream keys.  Runners,
the planner, the API and the reports all take specs and keys from here, never rebuild
them.  ``tests/test_specs.py`` pins known keys, so that a refactor cannot silently orphan
the trained artifacts in a cache or the zoo.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from harness.configs import load_budget
from harness.core import registry
from harness.core.errors import UnsupportedError
from harness.core.io import content_key
from harness.core.protocol import Protocol
from harness.core.seeding import derive_seed

KINDS = ("train_victim", "train_target", "collect_demos", "fit_adversary", "evaluate")
CELL_KINDS = ("clean", "attack", "target", "unattacked")
"""Evaluated cells: the victim in its own task (clean), attacked in the adversary's task
(attack), the target policy there (target), and the victim there without attack
(unattacked: 0 of the target-normalised attack score, the target's return being 1)."""


@dataclasses.dataclass(frozen=True)
class Job:
    kind: str
    spec: dict[str, Any]
    deps: tuple[str, ...] = ()
    label: str = ""

    @property
    def key(self) -> str:
        return content_key({"job": self.kind, **self.spec})


def unique_jobs(jobs: list[Job]) -> list[Job]:
    """``jobs`` with each key once, where it first appears (so still in dependency order): a
    repeated id (``--seeds 0,0``, ``--attacks random,random``) or two spellings of one cell
    (``sa-rl`` and ``sa-rl[adversary_steps=N]`` under a budget that gives it N steps) plan one
    job, not two that would each be run and counted."""
    seen: set[str] = set()
    out = []
    for job in jobs:
        if job.key not in seen:
            seen.add(job.key)
            out.append(job)
    return out


def variant_name(plugin_id: str, config: dict[str, Any]) -> str:
    """``tdrt`` or, with settings, ``tdrt[lam=0.1]`` (how tables and summaries name a variant)."""
    if not config:
        return plugin_id
    return f"{plugin_id}[{','.join(f'{k}={v}' for k, v in sorted(config.items()))}]"


def protocol_from_spec(spec: dict[str, Any]) -> Protocol:
    """The run's protocol as a spec stores it: the whole protocol (evaluate, fit) or only the
    fields that change training (victims, targets), the others taking protocol v1's values."""
    return dataclasses.replace(Protocol(), **spec["protocol"])


def _third_party_code(spec) -> dict[str, Any]:
    """A third-party plugin's code hash enters its keys, so editing it (without a version bump)
    invalidates what it produced; the harness's own plugins are versioned by the harness, and
    their keys stay stable across refactors (tests/test_specs.py)."""
    if spec.source == "harness":
        return {}
    return {"plugin_code_sha256": registry.plugin_code_sha256(spec)}


def _training_protocol(protocol: Protocol) -> dict[str, Any]:
    # only the protocol fields that change a trained policy enter its key
    return {"version": protocol.version, "obs_std_floor": protocol.obs_std_floor, "obs_clip": protocol.obs_clip}


# --- artifacts -------------------------------------------------------------------------


def victim_job(
    defense_id: str, defense_config: dict[str, Any], scenario_id: str, budget: str, seed: int, protocol: Protocol
) -> Job:
    """Train a victim with a defense on the scenario's victim task."""
    scenario = registry.scenario_spec(scenario_id)
    defense = registry.make_defense(defense_id, **defense_config)
    spec = {
        "defense": defense_id,
        "defense_version": defense.spec.version,
        **_third_party_code(defense.spec),
        "defense_config": defense_config,
        "resolved_config": defense.cache_config(scenario),
        "scenario": scenario_id,
        "env_version": scenario.env_version,
        # only what changes the victim enters its key: its steps, not the other budgets
        "budget": {"name": budget, "victim_steps": load_budget(budget, scenario.family).victim_steps},
        "seed": seed,
        "protocol": _training_protocol(protocol),
    }
    if scenario.victim_version > 1:  # absent at 1, so that the keys of unchanged scenarios stay
        spec["scenario_victim_version"] = scenario.victim_version
    name = variant_name(defense_id, defense_config)
    return Job("train_victim", spec, (), f"train {name} victim on {scenario_id} (seed {seed})")


def target_job(scenario_id: str, budget: str, seed: int, protocol: Protocol) -> Job:
    """The target policy: the ``ppo`` recipe trained on the adversary's task (SPEC §2)."""
    scenario = registry.scenario_spec(scenario_id)
    env = scenario.target_env or scenario.adversary_env
    spec = {
        "scenario": scenario_id,
        "env_version": scenario.env_version,
        "target_env": env.to_dict(),
        "resolved_config": {"ppo": registry.make_defense("ppo").hyperparameters(scenario, env)},
        "budget": {"name": budget, "target_steps": load_budget(budget, scenario.family).target_steps},
        "seed": seed,
        "protocol": _training_protocol(protocol),
    }
    return Job("train_target", spec, (), f"train target policy on {scenario_id} (seed {seed})")


def demos_job(target: Job, scenario_id: str, episodes: int, seed: int) -> Job:
    spec = {"target": target.key, "scenario": scenario_id, "episodes": episodes, "seed": derive_seed(seed, "demos")}
    return Job(
        "collect_demos",
        spec,
        (target.key,),
        f"collect {episodes} demonstrations of the target on {scenario_id} (seed {seed})",
    )


# --- cells -----------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class VictimRef:
    """What the evaluation and fit specs say about the victim they use."""

    defense: str  # a defense id, or "external:<name>" for a victim trained elsewhere
    defense_config: dict[str, Any]
    victim: dict[str, Any]  # {"source": "harness", "key": ...} or the external victim's identity
    deps: tuple[str, ...] = ()

    @classmethod
    def trained(cls, job: Job) -> "VictimRef":
        return cls(job.spec["defense"], job.spec["defense_config"], {"source": "harness", "key": job.key}, (job.key,))

    @property
    def name(self) -> str:
        return variant_name(self.defense, self.defense_config)


def _common(ref: VictimRef, scenario_id: str, budget: str | None, seed: int, protocol: Protocol) -> dict[str, Any]:
    return {
        "scenario": scenario_id,
        "defense": ref.defense,
        "defense_config": ref.defense_config,
        "victim": ref.victim,
        "budget": budget,
        "seed": seed,
        "protocol": protocol.to_dict(),
    }


def _evaluator() -> dict[str, Any]:
    """How the evaluator batches episodes and seeds attack noise: part of every evaluation cell's
    key, so records computed another way are never reused as these (harness/engine/evaluate.py)."""
    from harness.engine.evaluate import EVALUATOR

    return {"evaluator": dict(EVALUATOR)}


def clean_job(ref: VictimRef, scenario_id: str, budget: str | None, seed: int, protocol: Protocol) -> Job:
    """The victim in its own task, no attack (the clean reward)."""
    return Job(
        "evaluate",
        {**_common(ref, scenario_id, budget, seed, protocol), "kind": "clean", **_evaluator()},
        ref.deps,
        f"evaluate {ref.name} clean on {scenario_id} (seed {seed})",
    )


def unattacked_job(ref: VictimRef, scenario_id: str, budget: str | None, seed: int, protocol: Protocol) -> Job:
    """The victim in the adversary's task, no attack (0 of the target-normalised score)."""
    return Job(
        "evaluate",
        {**_common(ref, scenario_id, budget, seed, protocol), "kind": "unattacked", **_evaluator()},
        ref.deps,
        f"evaluate {ref.name} unattacked in the adversary's task on {scenario_id} (seed {seed})",
    )


def target_eval_job(target: Job, scenario_id: str, budget: str, seed: int, protocol: Protocol) -> Job:
    """The target policy in the adversary's task (the "target reward", 1 of the normalised score)."""
    spec = {
        "kind": "target",
        "scenario": scenario_id,
        "defense": "target",
        "defense_config": {},
        "victim": {"source": "harness", "key": target.key},
        "budget": budget,
        "seed": seed,
        "protocol": protocol.to_dict(),
        **_evaluator(),
    }
    return Job("evaluate", spec, (target.key,), f"evaluate target policy on {scenario_id} (seed {seed})")


@dataclasses.dataclass(frozen=True)
class Upstream:
    """The target policy and demonstrations jobs of one (scenario, seed), keyed by name:
    ``"target"`` and ``"demos:<episodes>"``."""

    jobs: tuple[Job, ...] = ()
    keys: tuple[tuple[str, str], ...] = ()

    def key(self, name: str) -> str | None:
        return dict(self.keys).get(name)


def upstream_jobs(
    scenario_id: str, seed: int, budget: str, protocol: Protocol, attacks: list, scored: bool = False
) -> Upstream:
    """The target policy, its evaluation and its demonstrations, if any attack needs them (the
    target and its evaluation also when ``scored``: the normalised score's T)."""
    if not scored and not any(att.needs for att in attacks):
        return Upstream()
    target = target_job(scenario_id, budget, seed, protocol)
    jobs = [target, target_eval_job(target, scenario_id, budget, seed, protocol)]
    keys = [("target", target.key)]
    for n in sorted({att.demo_episodes(protocol) for att in attacks if "demos" in att.needs}):
        demos = demos_job(target, scenario_id, n, seed)
        keys.append((f"demos:{n}", demos.key))
        jobs.append(demos)
    return Upstream(tuple(jobs), tuple(keys))


def _without_steps(config: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in config.items() if k != "adversary_steps"}


def _without_default_steps(attack_id: str, config: dict[str, Any], budget: str | None, family: str) -> dict[str, Any]:
    """``config`` without an ``adversary_steps`` setting that equals the budget's own steps for
    this attack: ``sa-rl[adversary_steps=N]`` is then the same cell (key, record name) as plain
    ``sa-rl`` once budgets.toml gives it N steps (its fit is the same either way, see
    :func:`attack_jobs`)."""
    if "adversary_steps" not in config or budget is None:
        return config
    rest = _without_steps(config)
    steps = registry.make_attack(attack_id, **rest).adversary_budget(load_budget(budget, family)).adversary_steps
    return rest if int(config["adversary_steps"]) == steps else config


def attack_jobs(
    ref: VictimRef,
    scenario_id: str,
    budget: str | None,
    seed: int,
    protocol: Protocol,
    attacks: list[tuple[str, dict[str, Any]]],
    upstream: Upstream = Upstream(),
) -> list[Job]:
    """Fit (if needed) and evaluate each (attack id, config) against one victim."""
    jobs: list[Job] = []
    scenario = registry.scenario_spec(scenario_id)
    epsilon = protocol.epsilon_for(scenario.image_obs)
    where = f"{ref.name} on {scenario_id} (seed {seed})"
    for attack_id, attack_config in attacks:
        attack_config = _without_default_steps(attack_id, attack_config, budget, scenario.family)
        attack = registry.make_attack(attack_id, **attack_config)
        name = variant_name(attack_id, attack_config)
        spec = {
            **_common(ref, scenario_id, budget, seed, protocol),
            "kind": "attack",
            "attack": attack_id,
            "attack_version": attack.spec.version,
            "attack_config": attack_config,
            "epsilon": epsilon,
            **_third_party_code(attack.spec),
        }
        deps = ref.deps
        if attack.needs:
            wanted = {n: (f"demos:{attack.demo_episodes(protocol)}" if n == "demos" else n) for n in attack.needs}
            missing = [n for n, k in wanted.items() if upstream.key(k) is None]
            if missing:
                raise UnsupportedError(f"attack {attack_id!r} needs {missing}, which this run cannot provide")
            spec["upstream"] = {n: upstream.key(k) for n, k in wanted.items()}
            deps = deps + tuple(spec["upstream"].values())
        if attack.needs_fit:
            steps = attack.adversary_budget(load_budget(budget, scenario.family)).adversary_steps if budget else None
            # the steps enter the key once, resolved: an `adversary_steps` setting is not also a
            # setting of the adversary, so sa-rl[adversary_steps=N] trains (and reuses) the same
            # adversary as plain sa-rl under a budget that gives it N steps
            fit_spec = {
                **spec,
                "attack_config": _without_steps(spec["attack_config"]),
                "resolved_config": _without_steps(attack.cache_config(scenario)),
                "adversary_steps": steps,
            }
            fit_spec.pop("kind")
            fit = Job("fit_adversary", fit_spec, deps, f"fit {name} adversary against {where}")
            jobs.append(fit)
            spec["adversary_key"] = fit.key
            deps = deps + (fit.key,)
        jobs.append(Job("evaluate", {**spec, **_evaluator()}, deps, f"evaluate {name} against {where}"))
    return jobs


def victim_cells(
    ref: VictimRef,
    scenario_id: str,
    budget: str | None,
    seed: int,
    protocol: Protocol,
    attacks: list[tuple[str, dict[str, Any]]],
    upstream: Upstream,
) -> list[Job]:
    """Every cell of one victim: clean, unattacked (where a target gives the scale) and attacked."""
    jobs = [clean_job(ref, scenario_id, budget, seed, protocol)]
    if upstream.key("target") is not None:
        jobs.append(unattacked_job(ref, scenario_id, budget, seed, protocol))
    return jobs + attack_jobs(ref, scenario_id, budget, seed, protocol, attacks, upstream)
