"""Bring your own victim: evaluate a policy trained anywhere under the fixed protocol.

What RobustBench's ``benchmark(model, ...)`` is for image classifiers::

    from stable_baselines3 import PPO
    import harness

    model = PPO.load("my_victim.zip")
    df = harness.benchmark(model, scenario="metaworld/window-close", attacks="random",
                           normalizer="vecnormalize.pkl")

Records are the same as for harness-trained victims, marked ``victim.source = "external"``.
The jobs run through the pipeline's executor like any ``bench run``.
"""

from __future__ import annotations

import hashlib
import os
import uuid
from pathlib import Path
from typing import Any, Callable

import pandas as pd
import torch

from harness.core import registry
from harness.core.errors import ConfigError, MissingInputError
from harness.core.io import file_sha256
from harness.core.protocol import Protocol
from harness.pipeline.run import run_jobs, save_run
from harness.pipeline.runners import JobContext
from harness.pipeline.jobs import VictimRef, unique_jobs, upstream_jobs, victim_cells
from harness.sb3.victim import Victim, detect_algorithm, load_normalizer, parameter_digest, sb3_algorithm


def _victim_from_object(policy: Any, normalizer, protocol: Protocol) -> tuple[Victim, dict[str, Any]]:
    if isinstance(normalizer, (str, Path)):
        normalizer = load_normalizer(Path(normalizer), protocol)
    if hasattr(policy, "predict") and isinstance(getattr(policy, "policy", policy), torch.nn.Module):
        victim = Victim.from_sb3(policy, normalizer, protocol.deterministic_victim)
        digest = parameter_digest(victim)
    elif isinstance(policy, Victim):
        victim = policy
        digest = parameter_digest(victim) if victim.policy is not None else uuid.uuid4().hex
    elif callable(policy):
        raise ConfigError(
            "a bare callable needs its spaces: wrap it as harness.sb3.victim.Victim(obs_space, "
            "action_space, normalizer, act_fn=...)"
        )
    else:
        raise ConfigError(
            f"cannot use a {type(policy).__name__} as a victim: pass an SB3 model, an SB3 "
            "policy or a harness.sb3.victim.Victim"
        )
    if normalizer is not None and victim.normalizer is None:
        victim.normalizer = normalizer
    norm_digest = None
    if victim.normalizer is not None:
        norm_digest = hashlib.sha256(repr(victim.normalizer.to_dict()).encode()).hexdigest()
    return victim, {"source": "external", "sha256": digest, "normalizer_sha256": norm_digest}


def _victim_from_file(path: Path, normalizer, protocol: Protocol, algo: str) -> tuple[Victim, dict[str, Any]]:
    if not path.is_file():
        raise MissingInputError(f"victim model {path} does not exist")
    found = detect_algorithm(path)
    algorithm = found if algo == "auto" else sb3_algorithm(algo)
    if algorithm is not found:
        raise ConfigError(
            f"{path} was saved by {found.__name__}, not {algorithm.__name__}: pass --algo "
            f"{found.__name__.lower()} (or leave --algo auto)"
        )
    algo = found.__name__.lower()
    victim = Victim.from_sb3(
        algorithm.load(path, device="cpu"),
        load_normalizer(Path(normalizer), protocol) if normalizer else None,
        protocol.deterministic_victim,
    )
    return victim, {
        "source": "external",
        "path": str(path.resolve()),
        "algo": algo,
        "sha256": file_sha256(path),
        "normalizer": str(Path(normalizer).resolve()) if normalizer else None,
        "normalizer_sha256": file_sha256(Path(normalizer)) if normalizer else None,
    }


def _space_text(space) -> str:
    return f"Discrete({space.n})" if hasattr(space, "n") else f"{type(space).__name__}{tuple(space.shape)}"


def check_victim_spaces(victim: Victim, scenario) -> None:
    """An external victim must observe and act in the scenario's spaces (and its normaliser
    must have one entry per observation dimension), or every record would be meaningless."""
    env = scenario.adversary_env.make()
    try:
        obs_space, act_space = env.observation_space, env.action_space
    finally:
        env.close()
    if victim.observation_space.shape != obs_space.shape:
        raise ConfigError(
            f"victim observes shape {victim.observation_space.shape} but scenario "
            f"{scenario.id} has observations of shape {obs_space.shape}"
        )
    same = type(victim.action_space) is type(act_space) and (
        victim.action_space.n == act_space.n
        if hasattr(act_space, "n")
        else victim.action_space.shape == act_space.shape
    )
    if not same:
        raise ConfigError(
            f"victim acts in {_space_text(victim.action_space)} but scenario {scenario.id} needs "
            f"actions in {_space_text(act_space)}"
        )
    norm = victim.normalizer
    if norm is not None and norm.mean.shape != obs_space.shape:
        raise ConfigError(
            f"the victim's normalizer has {norm.mean.shape[0] if norm.mean.ndim else 0} entries but "
            f"scenario {scenario.id} has observations of shape {obs_space.shape}"
        )


def benchmark(
    policy: Any,
    scenario: str,
    attacks: str | list[str] = "random",
    *,
    normalizer: str | Path | None = None,
    results: str | Path = "results",
    protocol: Protocol | None = None,
    seed: int = 0,
    name: str = "external",
    algo: str = "auto",
    budget: str = "quick",
    cache: str | Path | None = None,
    show_progress: bool = True,
    force: bool = False,
    executor: str = "serial",
    echo: Callable[[str], None] = print,
) -> pd.DataFrame:
    """Evaluate your own victim under the protocol: a clean cell plus one cell per attack.

    Args:
        policy: an SB3 model or policy, a :class:`Victim`, or the path of an SB3 ``.zip``.
        scenario: a scenario id (``bench list scenarios``), e.g. ``"metaworld/window-close"``.
        attacks: attack ids, comma-separated or a list, or ``"all"``.
        normalizer: the path of the SB3 ``VecNormalize`` statistics the policy was trained with
            (``.pkl``), if it was; observations are normalised with them before the policy acts.
        results: the folder the records are written to.
        protocol: the evaluation protocol (default: protocol v1: 50 episodes, ε = 0.3); records
            under another are marked not protocol v1.
        seed: the training seed of the target policies, demonstrations and adversaries.
        name: how the victim is named in the records (``victim.source = "external"``).
        algo: the SB3 algorithm class of a ``.zip`` (``"auto"``: read from the file).
        budget: the budget profile (``smoke``, ``quick``, ``paper``) of what the attacks train.
        cache: the artifact cache (default: ``$BENCH_CACHE`` or ``./.bench-cache``).
        show_progress: progress bars on long jobs.
        force: recompute what is cached.
        executor: where the jobs run; the default ``"serial"`` is the one that shares this
            process, where the victim lives, with its jobs.
        echo: where the per-job lines go.

    Returns:
        The records as a DataFrame, one row per cell (:func:`harness.results.load_records`).
    """
    from harness.results import load_records

    protocol = protocol or Protocol()
    spec_scenario = registry.scenario_spec(scenario)
    attack_ids = registry.attack_registry.resolve(attacks)
    if isinstance(policy, (str, Path)):
        victim, vinfo = _victim_from_file(Path(policy), normalizer, protocol, algo)
    else:
        victim, vinfo = _victim_from_object(policy, normalizer, protocol)
    vinfo["name"] = name
    check_victim_spaces(victim, spec_scenario)
    from harness.pipeline import sandbox

    attacks_made = [sandbox.runnable_attack(a) for a in attack_ids]
    for attack in attacks_made:  # a sandboxed attack checks its view of the victim in its own process
        attack.check_victim(victim)
    store = cache or os.environ.get("BENCH_CACHE", ".bench-cache")
    ctx = JobContext(
        store_root=str(store),
        results_dir=str(results),
        force=force,
        show_progress=show_progress,
        command=f"harness.benchmark({name!r})",
        victims={vinfo["sha256"]: victim},
    )
    ref = VictimRef(f"external:{name}", {}, vinfo)
    upstream = upstream_jobs(scenario, seed, budget, protocol, attacks_made)
    jobs = unique_jobs(
        list(upstream.jobs)
        + victim_cells(ref, scenario, budget, seed, protocol, [(a, {}) for a in attack_ids], upstream)
    )
    save_run(
        ctx,
        {
            "api": "harness.benchmark",
            "scenario": scenario,
            "attacks": attack_ids,
            "victim": vinfo,
            "budget": budget,
            "seed": seed,
            "protocol": protocol.to_dict(),
        },
        jobs,
        executor,
    )
    result = run_jobs(jobs, ctx, executor, echo, summary=False)
    if result.failed:
        raise RuntimeError(
            f"{len(result.failed)} job(s) failed: "
            + "; ".join(j.label for j in result.failed)
            + f" (tracebacks in {Path(results) / 'failures'})"
        )
    df = load_records(results)
    return df[df["key"].isin(result.cells)].reset_index(drop=True)
