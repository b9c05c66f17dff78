"""Job runners: one function per job kind, ``run_<kind>(job, ctx)``, whose output depends only on
the job's spec (its key) and the artifacts it names.

A runner's output lands in the content-addressed store (artifacts) or the results folder
(records) under the job's key (:mod:`harness.pipeline.jobs`).  Jobs are plain data and the
runners importable, so any executor can run them.  Kinds: ``train_victim`` →
``fit_adversary`` → ``evaluate``; attacks that know the target policy or its demonstrations
add ``train_target`` and ``collect_demos``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import time
from pathlib import Path
from typing import Any, Callable

from harness.configs import load_budget
from harness.core import registry
from harness.core.errors import UnsupportedError
from harness.core.protocol import Protocol
from harness.core.seeding import derive_seed, seed_everything
from harness.core.specs import AccessModel
from harness.pipeline.records import build_record
from harness.pipeline.jobs import Job, protocol_from_spec
from harness.pipeline.store import ArtifactStore

log = logging.getLogger("harness")


@dataclasses.dataclass(frozen=True)
class JobContext:
    store_root: str
    results_dir: str
    force: bool = False
    show_progress: bool = True
    command: str = ""
    zoo: str | None = "default"
    """Where missing artifacts are seeded from: "default" (the project's ``zoo/``), a folder, or None."""
    plugin_limits: dict[str, Any] | None = None
    """The limits of each jailed plugin job (:class:`harness.pipeline.jail.Limits` as a dict; None:
    from the ``BENCH_PLUGIN_*`` variables of the process that runs the job)."""
    victims: dict[str, Any] = dataclasses.field(default_factory=dict, hash=False, compare=False)
    """In-process victims (the Python API's model objects) by their ``sha256``: used instead of
    loading the victim for jobs whose spec names it.  Only the serial executor can use them."""

    @property
    def store(self) -> ArtifactStore:
        return ArtifactStore(self.store_root)


def _ensure_plugin(reg: registry.Registry, id: str) -> None:
    if id not in reg:  # a job running in a fresh worker: third-party plugins load on demand
        registry.load_external_plugins()


# --- artifacts -------------------------------------------------------------------------


def run_train_victim(job: Job, ctx: JobContext) -> dict[str, Any]:
    from harness.defenses.base import TrainContext

    spec = job.spec
    _ensure_plugin(registry.defense_registry, spec["defense"])
    defense = registry.make_defense(spec["defense"], **spec["defense_config"])
    scenario = registry.scenario_spec(spec["scenario"])
    budget = load_budget(spec["budget"]["name"], scenario.family)
    protocol = protocol_from_spec(spec)

    def build(out: Path) -> dict[str, Any]:
        return defense.train(
            TrainContext(
                scenario, protocol, budget, spec["seed"], out, ctx.show_progress, checkpoint=_checkpoint(job, ctx)
            )
        )

    ctx.store.build(job.key, build, meta={"job": job.kind, **spec})
    return ctx.store.manifest(job.key)["result"]


def run_train_target(job: Job, ctx: JobContext) -> dict[str, Any]:
    from harness.defenses.base import TrainContext

    spec = job.spec
    defense = registry.make_defense("ppo")
    scenario = registry.scenario_spec(spec["scenario"])
    budget = load_budget(spec["budget"]["name"], scenario.family)
    protocol = protocol_from_spec(spec)

    def build(out: Path) -> dict[str, Any]:
        return defense.train(
            TrainContext(
                scenario,
                protocol,
                budget,
                spec["seed"],
                out,
                ctx.show_progress,
                env=scenario.target_env or scenario.adversary_env,
                steps=budget.target_steps,
                checkpoint=_checkpoint(job, ctx),
            )
        )

    ctx.store.build(job.key, build, meta={"job": job.kind, **spec})
    return ctx.store.manifest(job.key)["result"]


def run_collect_demos(job: Job, ctx: JobContext) -> dict[str, Any]:
    from harness.engine.demos import collect_demos

    spec = job.spec
    scenario = registry.scenario_spec(spec["scenario"])
    # demonstrations are the target acting as protocol v1 prescribes (deterministically); the
    # demos spec carries no protocol, so a run's overrides (episodes, ε) cannot change them
    target = load_target(spec["target"], ctx, Protocol())
    ctx.store.build(
        job.key,
        lambda out: collect_demos(target, scenario.adversary_env, spec["episodes"], spec["seed"], out),
        meta={"job": job.kind, **spec},
    )
    return ctx.store.manifest(job.key)["result"]


def load_target(key: str, ctx: JobContext, protocol):
    return registry.make_defense("ppo").load_victim(ctx.store.path(key), protocol)


def _checkpoint(job: Job, ctx: JobContext) -> Path:
    """The job's training snapshot (harness/sb3/checkpoint.py); ``--force`` starts from step 0."""
    path = ctx.store.checkpoint_path(job.key)
    if ctx.force:
        path.unlink(missing_ok=True)
    return path


def _upstream(spec: dict[str, Any], ctx: JobContext) -> dict[str, Path]:
    return {name: ctx.store.path(key) for name, key in spec.get("upstream", {}).items()}


def load_victim(spec: dict[str, Any], ctx: JobContext, protocol):
    """The victim described by an evaluate/fit spec's ``victim`` entry."""
    from harness.sb3.victim import load_sb3_victim, sb3_algorithm

    v = spec["victim"]
    if v["source"] == "external":
        if v.get("sha256") in ctx.victims:  # restored after each cell if an attack changed it (run_evaluate)
            return ctx.victims[v["sha256"]]
        if "path" not in v:
            raise UnsupportedError(
                f"{spec['defense']} was passed as an object; this worker cannot load it "
                "(save it and pass its path, or use the serial executor)"
            )
        return load_sb3_victim(
            Path(v["path"]),
            Path(v["normalizer"]) if v.get("normalizer") else None,
            protocol,
            algorithm=sb3_algorithm(v.get("algo", "ppo")),
        )
    _ensure_plugin(registry.defense_registry, spec["defense"])
    defense = registry.make_defense(spec["defense"], **spec["defense_config"])
    return defense.load_victim(ctx.store.path(v["key"]), protocol)


def run_fit_adversary(job: Job, ctx: JobContext) -> dict[str, Any]:
    from harness.attacks.base import FitContext
    from harness.core.threat import make_view
    from harness.engine.curves import CURVE_SEED_OFFSET, CurveRecorder
    from harness.engine.mhat import MHatVecEnv

    from harness.pipeline import sandbox

    spec = job.spec
    _ensure_plugin(registry.attack_registry, spec["attack"])
    protocol = protocol_from_spec(spec)
    scenario = registry.scenario_spec(spec["scenario"])
    attack = sandbox.runnable_attack(spec["attack"], **spec["attack_config"])
    attack.protocol = protocol
    victim = load_victim(spec, ctx, protocol)
    epsilon = spec["epsilon"]
    budget = attack.adversary_budget(load_budget(spec["budget"], scenario.family))
    if spec.get("adversary_steps") is not None:  # what the key says, `adversary_steps` setting or budget
        budget = dataclasses.replace(budget, adversary_steps=int(spec["adversary_steps"]))

    def wrap_mhat(venv):
        """The harness's M̂ with the real victim inside (no victim actions for no-box)."""
        return MHatVecEnv.for_scenario(
            venv,
            scenario,
            victim.act,
            victim.normalize,
            epsilon,
            report_victim_actions=attack.access is not AccessModel.NO_BOX,
        )

    def build(out: Path) -> dict[str, Any]:
        seed_everything(spec["seed"])
        curve = (
            CurveRecorder(
                victim,
                scenario.adversary_env,
                attack.access,
                epsilon,
                budget.curve_episodes,
                max(1, budget.adversary_steps // max(1, budget.curve_points)),
                protocol.eval_seed + CURVE_SEED_OFFSET,
                scenario.success,
                scenario.image_obs,
                scenario.vec_env == "subproc",
                live_dir=out,
            )
            if budget.curve_points
            else None
        )
        fit_ctx = FitContext(
            scenario,
            protocol,
            budget,
            make_view(attack.access, victim, epsilon),
            epsilon,
            spec["seed"],
            out,
            ctx.show_progress,
            normalize=victim.normalize,
            upstream=_upstream(spec, ctx),
            wrap_mhat=wrap_mhat,
            curve=curve,
            checkpoint=_checkpoint(job, ctx),
        )
        if isinstance(attack, sandbox.SandboxedAttack):  # the plugin trains in its own process
            with attack:
                attack.open(
                    victim,
                    epsilon,
                    spec["seed"],
                    readable=tuple(fit_ctx.upstream.values()),
                    writable=(out,),
                    limits=ctx.plugin_limits,
                )
                meta = attack.fit(fit_ctx)
                _check_copy(attack, victim)
        else:
            meta = attack.fit(fit_ctx)
        if curve is not None and curve.points:
            summary = curve.save(out)
            meta = {**meta, "curve_points": len(summary["points"]), "still_rising": summary["still_rising"]}
        return meta

    ctx.store.build(job.key, build, meta={"job": job.kind, **spec})
    return ctx.store.manifest(job.key)["result"]


# --- evaluate --------------------------------------------------------------------------


def run_evaluate(job: Job, ctx: JobContext) -> dict[str, Any]:
    """Evaluate one cell and write its record."""
    spec = job.spec
    protocol = protocol_from_spec(spec)
    scenario = registry.scenario_spec(spec["scenario"])
    if spec["kind"] == "target":
        victim = load_target(spec["victim"]["key"], ctx, protocol)
    else:
        victim = load_victim(spec, ctx, protocol)
    seed_everything(spec["seed"])
    with contextlib.ExitStack() as cleanup:
        return _evaluate_cell(job, ctx, spec, protocol, scenario, victim, cleanup)


def _evaluate_cell(job, ctx, spec, protocol, scenario, victim, cleanup) -> dict[str, Any]:
    from harness.engine.evaluate import evaluate
    from harness.pipeline import sandbox
    from harness.results import write_record

    attack, epsilon = None, None
    if spec["kind"] == "attack":
        _ensure_plugin(registry.attack_registry, spec["attack"])
        attack = sandbox.runnable_attack(spec["attack"], **spec["attack_config"])
        attack.protocol = protocol
        epsilon = spec["epsilon"]
        adversary = ctx.store.path(spec["adversary_key"]) if attack.needs_fit else None
        upstream = _upstream(spec, ctx) if attack.needs_fit or attack.needs else {}
        if isinstance(attack, sandbox.SandboxedAttack):  # the plugin runs in its own process
            cleanup.enter_context(attack)
            attack.open(
                victim,
                epsilon,
                spec["seed"],
                readable=(*([adversary] if adversary else []), *upstream.values()),
                limits=ctx.plugin_limits,
            )
        if attack.needs_fit or attack.needs:
            attack.load(adversary, upstream)
    env_ref = scenario.victim_env if spec["kind"] == "clean" else scenario.adversary_env
    attack_seed = derive_seed(spec["seed"], "attack", spec.get("attack"))
    label = f"{spec['defense']} × {spec.get('attack') or spec['kind']} on {scenario.id}"
    from harness.sb3.victim import parameter_digest

    digest = parameter_digest(victim)
    saved = (
        {k: t.detach().clone() for k, t in victim.policy.state_dict().items()}
        if getattr(victim, "policy", None) is not None
        else None
    )
    result = evaluate(
        victim,
        env_ref,
        episodes=protocol.episodes,
        eval_seed=protocol.eval_seed,
        attack=attack,
        epsilon=epsilon or 0.0,
        attack_seed=attack_seed,
        workers=spec.get("evaluator", {}).get("width"),
        success_key=scenario.success,
        image_obs=scenario.image_obs,
        subprocess=scenario.vec_env == "subproc",
        show_progress=ctx.show_progress,
        desc=label,
    )
    if isinstance(attack, sandbox.SandboxedAttack):
        _check_copy(attack, victim, digest)
    if parameter_digest(victim) != digest:
        victim.policy.load_state_dict(saved)  # the next cell (and an in-process caller) sees the intact victim
        raise _victim_changed(spec.get("attack"))
    record = build_record(
        job,
        scenario,
        protocol,
        result,
        attack_spec=attack.spec if attack else None,
        attack_seed=attack_seed,
        victim_settings=victim_settings(spec, ctx),
        adversary=adversary_summary(spec, ctx),
        command=ctx.command,
        from_zoo=from_zoo(spec, ctx),
        plugins=plugin_identities(spec, attack),
    )
    path = write_record(ctx.results_dir, record)
    if result.ball.violations:
        log.warning(
            "warning: %s proposed %d falsified observations outside the ε-ball (projected); "
            "its record is marked as not protocol %s",
            spec.get("attack"),
            result.ball.violations,
            protocol.version,
        )
    return {"record": str(path), "reward_mean": record["metrics"]["reward_mean"]}


def _check_copy(attack, victim, digest: str | None = None) -> None:
    """A sandboxed white-box attack must leave the copy of the victim it was given unchanged."""
    from harness.sb3.victim import parameter_digest

    copy = attack.copy_digest()
    if copy is not None and copy != (digest or parameter_digest(victim)):
        raise _victim_changed(attack.spec.id)


def _victim_changed(attack_id: str | None):
    from harness.core.errors import PluginContractError

    return PluginContractError(
        f"{attack_id} changed the victim's parameters during its cell; no record is written "
        "(an attack may read the victim, never modify it)"
    )


def plugin_identities(spec: dict[str, Any], attack) -> dict[str, dict[str, Any]]:
    """The attack and defense plugins a cell used (source, version, code sha256, whether it ran
    behind the process boundary of :mod:`harness.pipeline.sandbox`: False, or the boundary and jail it
    ran in, :attr:`SandboxedAttack.boundary`), for its record."""
    out = {}
    if attack is not None:
        out["attack_plugin"] = {
            **registry.plugin_identity(attack.spec),
            "sandboxed": getattr(attack, "boundary", False),
        }
    if spec["victim"]["source"] == "harness" and spec["kind"] != "target":
        out["defense_plugin"] = registry.plugin_identity(registry.defense_spec(spec["defense"]))
    return out


def from_zoo(spec: dict[str, Any], ctx: JobContext) -> list[str]:
    """The keys of the artifacts this cell used that were seeded from the zoo."""
    keys = [spec["victim"].get("key"), spec.get("adversary_key"), *spec.get("upstream", {}).values()]
    return [
        k
        for k in keys
        if k and (ctx.store.path(k) / "manifest.json").exists() and ctx.store.manifest(k)["meta"].get("from_zoo")
    ]


def victim_settings(spec: dict[str, Any], ctx: JobContext) -> dict[str, Any]:
    """The trained victim's resolved settings (e.g. TDRT's regulariser and λ) for the record."""
    if spec["victim"]["source"] != "harness" or spec["kind"] == "target":
        return {}
    manifest = ctx.store.manifest(spec["victim"]["key"])
    return {"config": manifest["meta"]["resolved_config"], "training": manifest["result"]}


def adversary_summary(spec: dict[str, Any], ctx: JobContext) -> dict[str, Any] | None:
    """The fitted adversary's training and learning curve, for the records that use it."""
    from harness.engine.curves import load_curve

    if not spec.get("adversary_key"):
        return None
    key = spec["adversary_key"]
    curve = load_curve(ctx.store.path(key))
    return {
        "key": key,
        "training": ctx.store.manifest(key)["result"],
        "curve": curve,
        "still_rising": curve["still_rising"] if curve else None,
    }


RUNNERS: dict[str, Callable[[Job, JobContext], dict[str, Any]]] = {
    "train_victim": run_train_victim,
    "train_target": run_train_target,
    "collect_demos": run_collect_demos,
    "fit_adversary": run_fit_adversary,
    "evaluate": run_evaluate,
}


def is_done(job: Job, ctx: JobContext, repair: bool = True) -> bool:
    """Whether the job's output already exists intact (a corrupted artifact counts as missing,
    and is removed unless ``repair`` is False, as in a dry run)."""
    if job.kind == "evaluate":
        from harness.results import find_record

        return find_record(ctx.results_dir, job.key) is not None
    return ctx.store.has(job.key, repair=repair)


def job_state(job: Job, ctx: JobContext, shipped: Any = ()) -> str:
    """``cached`` (its output exists intact), ``zoo`` (a training the zoo ships, ``shipped`` being
    the zoo's :meth:`~harness.pipeline.zoo.Zoo.shipped` entries) or ``to run``; checks without repairing."""
    if is_done(job, ctx, repair=False):
        return "cached"
    if job.kind != "evaluate" and job.key in shipped:
        return "zoo"
    return "to run"


def to_compute(jobs: list[Job], ctx: JobContext) -> list[Job]:
    """The jobs a run would compute: not cached, not shipped by the zoo."""
    zoo = _zoo(ctx)
    shipped = zoo.shipped() if zoo is not None else {}
    return [j for j in jobs if job_state(j, ctx, shipped) == "to run"]


def idle_jobs(jobs: list[Job], ctx: JobContext) -> list[Job]:
    """The jobs to compute that nothing left to compute needs: a training whose every dependent is
    done (cells recorded from an adversary this cache lacks: another machine's, or a zoo that does
    not ship it) or was left out of the plan (demonstrations for fits not planned).  Evaluations are
    a run's products and are never idle.  ``jobs`` come in dependency order."""
    todo = {j.key for j in to_compute(jobs, ctx)}
    dependents: dict[str, list[str]] = {}
    for job in jobs:
        for dep in job.deps:
            dependents.setdefault(dep, []).append(job.key)
    needed: set[str] = set()
    for job in reversed(jobs):
        if job.key in todo and (job.kind == "evaluate" or needed.intersection(dependents.get(job.key, ()))):
            needed.add(job.key)
    return [j for j in jobs if j.key in todo and j.key not in needed]


def _zoo(ctx: JobContext):
    from harness.pipeline.zoo import ZOO_DIR, Zoo

    if ctx.zoo is None:
        return None
    return Zoo(ZOO_DIR if ctx.zoo == "default" else ctx.zoo)


LOCKS = ".locks"


@contextlib.contextmanager
def key_lock(job: Job, ctx: JobContext):
    """An exclusive lock on the job's key (a file under the cache's or results folder's ``.locks``),
    held while the job builds its output; it is released when the process dies, so a killed run
    never leaves a key locked."""
    from filelock import FileLock, Timeout

    root = Path(ctx.results_dir if job.kind == "evaluate" else ctx.store_root) / LOCKS
    root.mkdir(parents=True, exist_ok=True)
    lock = FileLock(str(root / f"{job.key}.lock"))
    try:
        lock.acquire(timeout=0)
    except Timeout:
        log.info("        waiting: another process is building key %s", job.key[:12])
        lock.acquire()
    try:
        yield
    finally:
        lock.release()


def execute(job: Job, ctx: JobContext) -> tuple[str, float]:
    """Run ``job`` unless its output exists (or ``ctx.force``); return (status, seconds).

    Status: "cached", "zoo" (an artifact seeded from the zoo, checksums verified) or "done"."""
    if not ctx.force and is_done(job, ctx):
        return "cached", 0.0
    with key_lock(job, ctx):  # another worker or bench process building this key: wait, then reuse
        if not ctx.force and is_done(job, ctx):
            return "cached", 0.0
        start = time.perf_counter()
        zoo = _zoo(ctx)
        if job.kind != "evaluate" and not ctx.force and zoo is not None and zoo.seed(ctx.store, job.key):
            return "zoo", time.perf_counter() - start
        RUNNERS[job.kind](job, ctx)
        return "done", time.perf_counter() - start
