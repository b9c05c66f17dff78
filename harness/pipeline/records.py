"""The record builder: one evaluated cell's job spec and evaluation result → the record.

The record's schema (and reading and writing records) belongs to :mod:`harness.results`;
this module is the one place that fills it in.
"""

from __future__ import annotations

import datetime
from typing import Any

from harness.core.protocol import Protocol, attack_success_rate, summarize
from harness.core.provenance import provenance
from harness.core.specs import AttackSpec, ScenarioSpec
from harness.pipeline.jobs import Job, variant_name
from harness.results import SCHEMA_VERSION


def build_record(
    job: Job,
    scenario: ScenarioSpec,
    protocol: Protocol,
    result: Any,
    *,
    attack_spec: AttackSpec | None,
    attack_seed: int | None,
    victim_settings: dict[str, Any],
    command: str,
    adversary: dict[str, Any] | None = None,
    from_zoo: list[str] = (),
    plugins: dict[str, dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """The record of an ``evaluate`` job (``result``: :class:`harness.engine.evaluate.EvalResult`)."""
    spec = job.spec
    returns = [e["return"] for e in result.episodes]
    stats = summarize(returns)
    artifacts = {"victim": spec["victim"].get("key") or spec["victim"].get("sha256")}
    if spec.get("adversary_key"):
        artifacts["adversary"] = spec["adversary_key"]
    artifacts.update(spec.get("upstream", {}))
    attack = spec.get("attack")
    return {
        "schema_version": SCHEMA_VERSION,
        "kind": spec["kind"],
        "key": job.key,
        "scenario": scenario.id,
        "env_version": scenario.env_version,
        "defense": spec["defense"],
        "defense_config": spec["defense_config"],
        "variant": variant_name(spec["defense"], spec["defense_config"]),
        "attack": attack,
        "attack_config": spec.get("attack_config"),
        "attack_variant": variant_name(attack, spec["attack_config"]) if attack else None,
        "access": attack_spec.access.value if attack_spec else None,
        "knowledge": attack_spec.knowledge if attack_spec else None,
        "victim": {**spec["victim"], **victim_settings},
        # the scenario under-trains its victim on purpose (MuJoCo setting A, MiniGrid): such a victim
        # is not required to do its own task (harness.core.protocol.COMPETENT_SUCCESS)
        "victim_undertrained": scenario.victim_steps_fraction < 1,
        "adversary": adversary,
        "protocol": protocol.to_dict(),
        "protocol_version": protocol.version,
        # an attack that proposed observations outside the ball was projected, but it did not
        # follow the threat model: its record is not a protocol-v1 result
        "is_standard_protocol": protocol.is_standard() and result.ball.violations == 0,
        "protocol_deviations": {
            **protocol.deviations(),
            **({"ball_violations": result.ball.violations} if result.ball.violations else {}),
        },
        "budget": spec.get("budget"),
        "epsilon": spec.get("epsilon") if attack else None,
        "seeds": {
            "train": spec["seed"],
            "eval_episodes": [e["seed"] for e in result.episodes],
            "attack": attack_seed if attack else None,
        },
        "metrics": {
            "reward_mean": stats["mean"],
            "reward_std": stats["std"],
            "asr": attack_success_rate([e["success"] for e in result.episodes]),
            "episodes": len(result.episodes),
            "ball_violations": result.ball.violations,
            "max_linf": result.ball.max_linf,
        },
        "episodes": result.episodes,
        "artifacts": artifacts,
        "artifacts_from_zoo": list(from_zoo),
        **(plugins or {}),
        "provenance": {**provenance(), "wall_time_s": result.wall_time_s, "command": command},
        "config": spec,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }
