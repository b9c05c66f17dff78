"""Jobs: pure functions of a JSON-able spec and upstream artifact keys.

Each job kind is a module-level function ``run_<kind>(spec, ctx)`` whose output lands in the
content-addressed store (artifacts) or the results folder (records), keyed by
:func:`harness.io.content_key` of its spec.  Because specs are plain data and the
functions are importable, a process pool or a Ray cluster can run the same jobs unchanged.

Kinds: ``train_victim`` → ``fit_adversary`` → ``evaluate`` (one attacked or clean cell).
The full-knowledge and imitation attacks add ``train_target`` and ``collect_demos``.
"""

from __future__ import annotations

import dataclasses
import datetime
import logging
import time
from pathlib import Path
from typing import Any

from harness import registry
from harness.configs import load_budget
from harness.io import content_key
from harness.pipeline.store import ArtifactStore
from harness.protocol import Protocol, attack_success_rate, summarize
from harness.provenance import provenance
from harness.seeding import derive_seed, seed_everything

log = logging.getLogger("harness")


@dataclasses.dataclass(frozen=True)
class Job:
    kind: str
    spec: dict[str, Any]
    deps: tuple[str, ...] = ()
    label: str = ""

    @property
    def key(self) -> str:
        return content_key({"job": self.kind, **self.spec})


@dataclasses.dataclass(frozen=True)
class JobContext:
    store_root: str
    results_dir: str
    force: bool = False
    show_progress: bool = True
    command: str = ""

    @property
    def store(self) -> ArtifactStore:
        return ArtifactStore(self.store_root)


def variant_name(defense_id: str, config: dict[str, Any]) -> str:
    """``tdrt`` or, with settings, ``tdrt[lam=0.1]`` (how tables and summaries name a victim)."""
    if not config:
        return defense_id
    return f"{defense_id}[{','.join(f'{k}={v}' for k, v in sorted(config.items()))}]"


def _ensure_plugin(reg: dict, id: str) -> None:
    if id not in reg:  # a job running in a fresh worker: third-party plugins load on demand
        registry.load_external_plugins()


def _protocol(spec: dict[str, Any]) -> Protocol:
    return Protocol(**spec["protocol"])


# --- train_victim ----------------------------------------------------------------------

def victim_spec(defense_id: str, defense_config: dict[str, Any], scenario_id: str, budget: str,
                seed: int, protocol: Protocol) -> dict[str, Any]:
    """The spec (and so the cache key) of a trained victim."""
    scenario = registry.scenario_spec(scenario_id)
    defense = registry.make_defense(defense_id, **defense_config)
    return {
        "defense": defense_id, "defense_version": defense.spec.version,
        "defense_config": defense_config, "resolved_config": defense.cache_config(scenario),
        "scenario": scenario_id, "env_version": scenario.env_version,
        # only what changes the victim enters its key: its steps, not the other budgets
        "budget": {"name": budget, "victim_steps": load_budget(budget, scenario.family).victim_steps},
        "seed": seed,
        # likewise only the protocol fields that change training
        "protocol": {"version": protocol.version, "obs_std_floor": protocol.obs_std_floor,
                     "obs_clip": protocol.obs_clip},
    }


def run_train_victim(spec: dict[str, Any], ctx: JobContext) -> dict[str, Any]:
    from harness.defenses.base import TrainContext

    _ensure_plugin(registry.defense_registry, spec["defense"])
    defense = registry.make_defense(spec["defense"], **spec["defense_config"])
    scenario = registry.scenario_spec(spec["scenario"])
    budget = load_budget(spec["budget"]["name"], scenario.family)
    protocol = dataclasses.replace(Protocol(), **{k: v for k, v in spec["protocol"].items()})
    key = content_key({"job": "train_victim", **spec})

    def build(out: Path) -> dict[str, Any]:
        return defense.train(TrainContext(scenario, protocol, budget, spec["seed"], out,
                                          ctx.show_progress))

    ctx.store.build(key, build, meta={"job": "train_victim", **spec})
    return ctx.store.manifest(key)["result"]


# --- train_target ----------------------------------------------------------------------

def target_spec(scenario_id: str, budget: str, seed: int, protocol: Protocol) -> dict[str, Any]:
    """The target policy: the ``ppo`` recipe trained on the adversary's task (SPEC §2)."""
    scenario = registry.scenario_spec(scenario_id)
    env = scenario.target_env or scenario.adversary_env
    return {
        "scenario": scenario_id, "env_version": scenario.env_version, "target_env": env.to_dict(),
        "resolved_config": registry.make_defense("ppo").cache_config(scenario),
        "budget": {"name": budget, "target_steps": load_budget(budget, scenario.family).target_steps},
        "seed": seed,
        "protocol": {"version": protocol.version, "obs_std_floor": protocol.obs_std_floor,
                     "obs_clip": protocol.obs_clip},
    }


def run_train_target(spec: dict[str, Any], ctx: JobContext) -> dict[str, Any]:
    from harness.defenses.base import TrainContext

    defense = registry.make_defense("ppo")
    scenario = registry.scenario_spec(spec["scenario"])
    budget = load_budget(spec["budget"]["name"], scenario.family)
    protocol = dataclasses.replace(Protocol(), **spec["protocol"])
    key = content_key({"job": "train_target", **spec})

    def build(out: Path) -> dict[str, Any]:
        return defense.train(TrainContext(scenario, protocol, budget, spec["seed"], out, ctx.show_progress,
                                          env=scenario.target_env or scenario.adversary_env,
                                          steps=budget.target_steps))

    ctx.store.build(key, build, meta={"job": "train_target", **spec})
    return ctx.store.manifest(key)["result"]


def demos_spec(target_key: str, scenario_id: str, episodes: int, seed: int) -> dict[str, Any]:
    return {"target": target_key, "scenario": scenario_id, "episodes": episodes,
            "seed": derive_seed(seed, "demos")}


def run_collect_demos(spec: dict[str, Any], ctx: JobContext) -> dict[str, Any]:
    from harness.demos import collect_demos

    scenario = registry.scenario_spec(spec["scenario"])
    target = load_target(spec["target"], ctx, Protocol())
    key = content_key({"job": "collect_demos", **spec})
    ctx.store.build(key, lambda out: collect_demos(target, scenario.adversary_env, spec["episodes"],
                                                   spec["seed"], out),
                    meta={"job": "collect_demos", **spec})
    return ctx.store.manifest(key)["result"]


def load_target(key: str, ctx: JobContext, protocol: Protocol):
    return registry.make_defense("ppo").load_victim(ctx.store.path(key), protocol)


def _upstream(spec: dict[str, Any], ctx: JobContext) -> dict[str, Path]:
    return {name: ctx.store.path(key) for name, key in spec.get("upstream", {}).items()}


def load_victim(spec: dict[str, Any], ctx: JobContext, protocol: Protocol):
    """The victim described by an evaluate/fit spec's ``victim`` entry."""
    v = spec["victim"]
    if v["source"] == "external":
        from harness.api import _algo
        from harness.defenses.ppo import load_sb3_victim

        return load_sb3_victim(Path(v["path"]), Path(v["normalizer"]) if v.get("normalizer") else None,
                               protocol, algorithm=_algo(v.get("algo", "ppo")))
    _ensure_plugin(registry.defense_registry, spec["defense"])
    defense = registry.make_defense(spec["defense"], **spec["defense_config"])
    return defense.load_victim(ctx.store.path(v["key"]), protocol)


# --- fit_adversary ---------------------------------------------------------------------

def run_fit_adversary(spec: dict[str, Any], ctx: JobContext) -> dict[str, Any]:
    from harness.attacks.base import FitContext
    from harness.mhat import MHatVecEnv
    from harness.threat import make_view

    _ensure_plugin(registry.attack_registry, spec["attack"])
    protocol = _protocol(spec)
    scenario = registry.scenario_spec(spec["scenario"])
    attack = registry.make_attack(spec["attack"], **spec["attack_config"])
    victim = load_victim(spec, ctx, protocol)
    epsilon = spec["epsilon"]
    key = content_key({"job": "fit_adversary", **spec})
    budget = load_budget(spec["budget"], scenario.family)

    def wrap_mhat(venv):
        """The harness's M̂ with the real victim inside (no victim actions for no-box)."""
        return MHatVecEnv(venv, victim.act, victim.normalize, epsilon,
                          pixel_range=(0.0, 1.0) if scenario.image_obs else None,
                          report_victim_actions=attack.access is not registry.AccessModel.NO_BOX)

    def build(out: Path) -> dict[str, Any]:
        seed_everything(spec["seed"])

        fit_ctx = FitContext(scenario, protocol, budget, make_view(attack.access, victim, epsilon),
                             epsilon, spec["seed"], out, ctx.show_progress, normalize=victim.normalize,
                             upstream=_upstream(spec, ctx), wrap_mhat=wrap_mhat)
        return attack.fit(fit_ctx)

    ctx.store.build(key, build, meta={"job": "fit_adversary", **spec})
    return ctx.store.manifest(key)["result"]


# --- evaluate --------------------------------------------------------------------------

def run_evaluate(spec: dict[str, Any], ctx: JobContext, victim=None) -> dict[str, Any]:
    """Evaluate one cell and write its record.  ``victim`` may be passed in-process (API)."""
    from harness.evaluate import evaluate
    from harness.results import write_record

    protocol = _protocol(spec)
    scenario = registry.scenario_spec(spec["scenario"])
    if spec["kind"] == "target":
        victim = load_target(spec["victim"]["key"], ctx, protocol)
    elif victim is None:
        victim = load_victim(spec, ctx, protocol)
    seed_everything(spec["seed"])
    attack, attack_spec, epsilon = None, None, None
    if spec["kind"] == "attack":
        _ensure_plugin(registry.attack_registry, spec["attack"])
        attack = registry.make_attack(spec["attack"], **spec["attack_config"])
        attack_spec = attack.spec
        epsilon = spec["epsilon"]
        if attack.needs_fit or attack.needs:
            attack.load(ctx.store.path(spec["adversary_key"]) if attack.needs_fit else None,
                        _upstream(spec, ctx))
    env_ref = scenario.victim_env if spec["kind"] == "clean" else scenario.adversary_env
    attack_seed = derive_seed(spec["seed"], "attack", spec.get("attack"))
    label = f"{spec['defense']} × {spec.get('attack') or 'clean'} on {scenario.id}"
    result = evaluate(victim, env_ref, episodes=protocol.episodes, eval_seed=protocol.eval_seed,
                      attack=attack, epsilon=epsilon or 0.0, attack_seed=attack_seed,
                      success_key=scenario.success, image_obs=scenario.image_obs,
                      subprocess=scenario.vec_env == "subproc", show_progress=ctx.show_progress,
                      desc=label)
    returns = [e["return"] for e in result.episodes]
    stats = summarize(returns)
    key = content_key({"job": "evaluate", **spec})
    artifacts = {"victim": spec["victim"].get("key") or spec["victim"].get("sha256")}
    if spec.get("adversary_key"):
        artifacts["adversary"] = spec["adversary_key"]
    artifacts.update(spec.get("upstream", {}))
    record = {
        "schema_version": 1, "kind": spec["kind"], "key": key,
        "scenario": scenario.id, "env_version": scenario.env_version,
        "defense": spec["defense"], "defense_config": spec["defense_config"],
        "variant": variant_name(spec["defense"], spec["defense_config"]), "attack": spec.get("attack"),
        "attack_config": spec.get("attack_config"),
        "attack_variant": variant_name(spec["attack"], spec["attack_config"]) if spec.get("attack") else None,
        "access": attack_spec.access.value if attack_spec else None,
        "knowledge": attack_spec.knowledge if attack_spec else None,
        "victim": {**spec["victim"], **victim_settings(spec, ctx)},
        "protocol": protocol.to_dict(), "protocol_version": protocol.version,
        "is_standard_protocol": protocol.is_standard(),
        "protocol_deviations": protocol.deviations(),
        "budget": spec.get("budget"), "epsilon": epsilon,
        "seeds": {"train": spec["seed"], "eval_episodes": [e["seed"] for e in result.episodes],
                  "attack": attack_seed if attack else None},
        "metrics": {"reward_mean": stats["mean"], "reward_std": stats["std"],
                    "asr": attack_success_rate([e["success"] for e in result.episodes]),
                    "episodes": len(result.episodes), "ball_violations": result.ball.violations,
                    "max_linf": result.ball.max_linf},
        "episodes": result.episodes,
        "artifacts": artifacts,
        "provenance": {**provenance(), "wall_time_s": result.wall_time_s, "command": ctx.command},
        "config": spec,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }
    path = write_record(ctx.results_dir, record)
    return {"record": str(path), "reward_mean": stats["mean"]}


def victim_settings(spec: dict[str, Any], ctx: JobContext) -> dict[str, Any]:
    """The trained victim's resolved settings (e.g. TDRT's regulariser and λ) for the record."""
    if spec["victim"]["source"] != "harness" or spec["kind"] == "target":
        return {}
    manifest = ctx.store.manifest(spec["victim"]["key"])
    return {"config": manifest["meta"]["resolved_config"], "training": manifest["result"]}


RUNNERS = {"train_victim": run_train_victim, "train_target": run_train_target,
           "collect_demos": run_collect_demos, "fit_adversary": run_fit_adversary,
           "evaluate": run_evaluate}


def is_done(job: Job, ctx: JobContext) -> bool:
    """Whether the job's output already exists intact (a corrupted artifact counts as missing)."""
    if job.kind == "evaluate":
        from harness.results import find_record

        return find_record(ctx.results_dir, job.key) is not None
    return ctx.store.has(job.key)


def execute(job: Job, ctx: JobContext) -> tuple[str, float]:
    """Run ``job`` unless its output exists (or ``ctx.force``); return (status, seconds)."""
    if not ctx.force and is_done(job, ctx):
        return "cached", 0.0
    start = time.perf_counter()
    RUNNERS[job.kind](job.spec, ctx)
    return "done", time.perf_counter() - start
