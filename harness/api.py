"""Bring your own victim: evaluate a policy trained anywhere under the fixed protocol.

What RobustBench's ``benchmark(model, ...)`` is for image classifiers::

    from stable_baselines3 import PPO
    import harness

    model = PPO.load("my_victim.zip")
    df = harness.benchmark(model, scenario="metaworld/window-close", attacks="random",
                           normalizer="vecnormalize.pkl")

Records are the same as for harness-trained victims, marked ``victim.source = "external"``.
"""

from __future__ import annotations

import hashlib
import os
import time
import uuid
from pathlib import Path
from typing import Any, Callable

import pandas as pd
import torch

from harness import registry
from harness.defenses.ppo import load_normalizer
from harness.io import file_sha256
from harness.pipeline.jobs import Job, JobContext, execute, is_done, run_evaluate
from harness.pipeline.plan import attack_jobs, upstream_jobs
from harness.protocol import Protocol
from harness.victim import Victim

SB3_ALGOS = ("ppo", "a2c", "sac", "td3", "ddpg", "dqn")


def _algo(name: str):
    import stable_baselines3 as sb3

    if name not in SB3_ALGOS:
        raise registry.UnknownPluginError("algorithm", name, list(SB3_ALGOS))
    return getattr(sb3, name.upper())


def _module_digest(module: torch.nn.Module) -> str:
    h = hashlib.sha256()
    for name, tensor in sorted(module.state_dict().items()):
        h.update(name.encode())
        h.update(tensor.detach().cpu().numpy().tobytes())
    return h.hexdigest()


def _victim_from_object(policy: Any, normalizer, protocol: Protocol) -> tuple[Victim, dict[str, Any]]:
    if isinstance(normalizer, (str, Path)):
        normalizer = load_normalizer(Path(normalizer), protocol)
    if hasattr(policy, "predict") and isinstance(getattr(policy, "policy", policy), torch.nn.Module):
        victim = Victim.from_sb3(policy, normalizer, protocol.deterministic_victim)
        digest = _module_digest(victim.policy)
    elif callable(policy):
        raise TypeError("a bare callable needs its spaces: wrap it as harness.victim.Victim(obs_space, "
                        "action_space, normalizer, act_fn=...)")
    elif isinstance(policy, Victim):
        victim = policy
        digest = _module_digest(victim.policy) if victim.policy is not None else uuid.uuid4().hex
    else:
        raise TypeError(f"cannot use a {type(policy).__name__} as a victim: pass an SB3 model, an SB3 "
                        "policy or a harness.victim.Victim")
    if normalizer is not None and victim.normalizer is None:
        victim.normalizer = normalizer
    norm_digest = None
    if victim.normalizer is not None:
        norm_digest = hashlib.sha256(repr(victim.normalizer.to_dict()).encode()).hexdigest()
    return victim, {"source": "external", "sha256": digest, "normalizer_sha256": norm_digest}


def benchmark(policy: Any, scenario: str, attacks: str | list[str] = "random", *,
              normalizer: str | Path | None = None, results: str | Path = "results",
              protocol: Protocol | None = None, seed: int = 0, name: str = "external",
              algo: str = "ppo", budget: str = "quick", cache: str | Path | None = None,
              show_progress: bool = True, force: bool = False,
              echo: Callable[[str], None] = print) -> pd.DataFrame:
    """Evaluate ``policy`` (an SB3 model or policy, a :class:`Victim`, or a path to an SB3
    ``.zip``) on ``scenario``: a clean cell plus one cell per attack, under ``protocol``
    (default: protocol v1).  Target policies, demonstrations and adversaries the attacks
    need are trained at ``budget`` and cached in ``cache``.  Returns the records as a
    DataFrame, one row per cell.
    """
    from harness.results import load_records

    protocol = protocol or Protocol()
    spec_scenario = registry.scenario_spec(scenario)
    attack_ids = registry.resolve_ids("attack", attacks, registry.attack_registry)
    if isinstance(policy, (str, Path)):
        path = Path(policy)
        if not path.is_file():
            raise FileNotFoundError(f"victim model {path} does not exist")
        victim = Victim.from_sb3(_algo(algo).load(path, device="cpu"),
                                 load_normalizer(Path(normalizer), protocol) if normalizer else None,
                                 protocol.deterministic_victim)
        vinfo = {"source": "external", "path": str(path.resolve()), "algo": algo,
                 "sha256": file_sha256(path),
                 "normalizer": str(Path(normalizer).resolve()) if normalizer else None,
                 "normalizer_sha256": file_sha256(Path(normalizer)) if normalizer else None}
    else:
        victim, vinfo = _victim_from_object(policy, normalizer, protocol)
    vinfo["name"] = name
    expected = spec_scenario.adversary_env.make().observation_space.shape
    if victim.observation_space.shape != expected:
        raise ValueError(f"victim observes shape {victim.observation_space.shape} but scenario "
                         f"{scenario} has observations of shape {expected}")
    store = cache or os.environ.get("BENCH_CACHE", ".bench-cache")
    ctx = JobContext(store_root=str(store), results_dir=str(results), force=force, show_progress=show_progress,
                     command=f"harness.benchmark({name!r})")
    common = {"scenario": scenario, "defense": f"external:{name}", "defense_config": {},
              "victim": vinfo, "budget": budget, "seed": seed, "protocol": protocol.to_dict()}
    attack_objs = [registry.make_attack(a) for a in attack_ids]
    jobs, upstream = upstream_jobs(scenario, seed, budget, protocol, attack_objs)
    jobs.append(Job("evaluate", {**common, "kind": "clean"}, (), f"evaluate {name} clean on {scenario}"))
    jobs += attack_jobs(common, [(a, {}) for a in attack_ids], protocol.epsilon_for(spec_scenario.image_obs), (),
                        upstream)
    keys = []
    for job in jobs:
        if job.kind == "fit_adversary" and "path" not in vinfo:
            raise NotImplementedError(f"{job.spec['attack']} fits an adversary, which needs the victim as a file: "
                                      "save it and pass its path (bench evaluate --victim PATH)")
        if job.kind == "evaluate":
            keys.append(job.key)
        if not force and is_done(job, ctx):
            echo(f"{job.label}: reused (key {job.key[:12]})")
            continue
        start = time.perf_counter()
        if job.kind == "evaluate" and job.spec["kind"] != "target":
            run_evaluate(job.spec, ctx, victim=victim)
        else:
            execute(job, ctx)
        echo(f"{job.label}: done in {time.perf_counter() - start:.1f}s")
    df = load_records(results)
    return df[df["key"].isin(keys)].reset_index(drop=True)
