"""Result records: one JSON file per evaluated cell, schema-validated on write and read.

A record holds the environment's raw rewards per episode (never normalised ones), the
metrics derived from them, the protocol (and whether it is protocol v1), every seed, the
artifact keys it used and its provenance.  :func:`load_records` turns a results folder
into a pandas DataFrame, one row per cell; :func:`load_episodes` one row per episode.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import math
import re
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterable

from harness.core.errors import InvalidRecord, MissingInputError
from harness.core.io import atomic_write_json

if TYPE_CHECKING:  # pandas and jsonschema load when a table is read or a record checked, not on `bench --help`
    import pandas as pd

log = logging.getLogger("harness")
SCHEMA_VERSION = 1
RECORDS_DIR = "records"


@lru_cache(maxsize=None)
def _validator():
    import jsonschema

    schema = json.loads((Path(__file__).parent / "schema" / "record-v1.schema.json").read_text())
    return jsonschema.Draft202012Validator(schema)


def validate_record(record: dict[str, Any]) -> None:
    errors = sorted(_validator().iter_errors(record), key=lambda e: list(e.path))
    if errors:
        e = errors[0]
        where = "/".join(map(str, e.path)) or "(top level)"
        raise InvalidRecord(f"record does not match schema v{SCHEMA_VERSION} at {where}: {e.message}")


def results_folder(results: str | Path) -> Path:
    path = Path(results)
    if path.exists() and not path.is_dir():
        raise MissingInputError(f"results folder {path} exists and is not a folder")
    return path


def record_path(results: str | Path, record: dict[str, Any]) -> Path:
    cell = "__".join([record["scenario"], record["variant"], record.get("attack_variant") or record["kind"]])
    safe = re.sub(r"[^A-Za-z0-9._=,-]+", "-", cell)
    return results_folder(results) / RECORDS_DIR / f"{safe}__{record['key'][:12]}.json"


def write_record(results: str | Path, record: dict[str, Any]) -> Path:
    """Write a record atomically; one that is invalid, non-finite or whose metrics disagree with
    its episodes is refused (nothing is written)."""
    validate_record(record)
    check_finite(record)
    check_metrics(record)
    path = record_path(results, record)
    atomic_write_json(path, record)
    return path


def check_finite(record: dict[str, Any]) -> None:
    """No NaN or infinite return or metric: they would render as results ("inf ± --")."""
    values = [("episode return", e["return"]) for e in record["episodes"]]
    values += [(f"metrics.{k}", v) for k, v in record["metrics"].items() if isinstance(v, float)]
    bad = [name for name, v in values if isinstance(v, float) and not math.isfinite(v)]
    if bad:
        raise InvalidRecord(f"record {record['key'][:12]}: non-finite value(s) in {', '.join(sorted(set(bad)))}")


def check_metrics(record: dict[str, Any]) -> None:
    """The metrics must be what the episodes say: a record edited by hand is not a result."""
    returns = [e["return"] for e in record["episodes"]]
    m = record["metrics"]
    mean = sum(returns) / len(returns) if returns else float("nan")
    if m["episodes"] != len(returns) or not abs(m["reward_mean"] - mean) <= 1e-6 * max(1.0, abs(mean)):
        raise InvalidRecord(
            f"record {record['key'][:12]}: metrics (mean {m['reward_mean']}, {m['episodes']} "
            f"episodes) do not match its episodes (mean {mean}, {len(returns)} episodes)"
        )


_SCHEMA_VALID: set[bytes] = set()  # digests of file contents this process has validated


def read_record(path: str | Path) -> dict[str, Any]:
    """The record in ``path``, checked against the schema and its episodes; contents already
    validated in this process are not checked against the schema again (a command that renders
    several pages reads each record several times)."""
    data = Path(path).read_bytes()
    record = json.loads(data)
    digest = hashlib.blake2b(data, digest_size=16).digest()
    if digest not in _SCHEMA_VALID:
        validate_record(record)
        _SCHEMA_VALID.add(digest)
    check_metrics(record)
    return record


def find_record(results: str | Path, key: str) -> dict[str, Any] | None:
    """The valid record with this key, if one exists (used to skip finished cells)."""
    folder = results_folder(results) / RECORDS_DIR
    for path in folder.glob(f"*__{key[:12]}.json"):
        try:
            record = read_record(path)
        except (OSError, json.JSONDecodeError, InvalidRecord) as e:
            log.warning("warning: ignoring unreadable record %s (%s); the cell will be re-evaluated", path, e)
            continue
        if record["key"] == key:
            return record
    return None


def protocol_claim_problems(record: dict[str, Any]) -> list[str]:
    """Why a record that claims protocol v1 is not one (MLPerf's package checker is the model):
    protocol version and fields, ε, episode count and seeds, ball, provenance.  Empty when the
    claim holds or the record does not make it."""
    from harness.core.protocol import Protocol

    if not record.get("is_standard_protocol"):
        return []
    v1, problems = Protocol(), []
    if record.get("protocol_version") != v1.version or record.get("protocol") != v1.to_dict():
        problems.append(f"its protocol is not {v1.version}'s")
    m = record["metrics"]
    if m["episodes"] != v1.episodes:
        problems.append(f"{m['episodes']} episodes, not {v1.episodes}")
    seeds = record.get("seeds", {}).get("eval_episodes")
    if seeds != [v1.eval_seed + i for i in range(v1.episodes)]:
        problems.append("its evaluation episodes are not the protocol's seeds")
    if record.get("kind") == "attack" and record.get("epsilon") not in (v1.epsilon, v1.epsilon_image):
        problems.append(f"ε = {record.get('epsilon')}, not {v1.epsilon} (or {v1.epsilon_image:.4g} on images)")
    if m.get("ball_violations"):
        problems.append(f"{m['ball_violations']} observations outside the ε-ball")
    if record.get("kind") == "attack" and m.get("max_linf", 0) > (record.get("epsilon") or 0) + 1e-6:
        problems.append(f"‖ŝ − s‖∞ = {m['max_linf']:.4g} exceeds ε")
    if not record.get("provenance", {}).get("harness_commit"):
        problems.append("no provenance (harness commit)")
    plugin = record.get("attack_plugin")
    if (
        plugin
        and (plugin.get("source") != "harness" or plugin.get("sandboxed") is True)
        and not _jailed(plugin.get("sandboxed"))
    ):  # True: sandboxed before the jail existed
        problems.append(
            f"attack plugin {plugin.get('id')!r} ran without the jail (third-party code runs in it: "
            "harness/pipeline/jail.py)"
        )
    for check in _EXTRA_CHECKS:
        problems.extend(check(record))
    return problems


def _jailed(sandboxed: Any) -> bool:
    """Whether a record's ``attack_plugin.sandboxed`` says the plugin ran in the OS jail
    (:meth:`harness.pipeline.jail.Jail.describe`): a dict naming the jail, not just ``True``."""
    return isinstance(sandboxed, dict) and bool(sandboxed.get("jail"))


_EXTRA_CHECKS: list = []


@contextlib.contextmanager
def record_checks(*checks):
    """Extra checks for :func:`protocol_claim_problems` while the block runs, each
    ``check(record) -> [reasons]`` — e.g. the CLI's artifact check, which needs the cache
    (:func:`harness.pipeline.store.artifact_check`) that this layer cannot see."""
    _EXTRA_CHECKS.extend(checks)
    try:
        yield
    finally:
        for c in checks:
            _EXTRA_CHECKS.remove(c)


_BUDGET: list[str | None] = []


@contextlib.contextmanager
def only_budget(budget: str | None):
    """While the block runs, the loaders below see only the records of training budget
    ``budget`` (None: all): a report shows one budget, never quick- and paper-budget cells mixed
    in one table (:func:`harness.reports.query.report_budget` picks which)."""
    _BUDGET.append(budget)
    try:
        yield
    finally:
        _BUDGET.pop()


def budget_counts(results: str | Path) -> dict[str, int]:
    """How many readable records each training budget has in a results folder."""
    counts: dict[str, int] = {}
    for path in sorted((results_folder(results) / RECORDS_DIR).glob("*.json")):
        try:
            budget = read_record(path)["budget"]
        except (OSError, json.JSONDecodeError, InvalidRecord):
            continue  # iter_records names it
        counts[budget] = counts.get(budget, 0) + 1
    return counts


_WARNED: set[tuple[str, str]] = set()


def _warn_once(path: Path, message: str) -> None:
    """A record's problem is named once per process, however often a command reads the folder."""
    key = (str(path.resolve()), message)
    if key not in _WARNED:
        _WARNED.add(key)
        log.warning("%s", message)


def iter_records(results: str | Path):
    """Every readable record (of the budget :func:`only_budget` selects, if any); one that
    claims protocol v1 without meeting it is named with the reason and yielded as not protocol
    v1 (so tables and the leaderboard keep it off)."""
    folder = results_folder(results) / RECORDS_DIR
    budget = _BUDGET[-1] if _BUDGET else None
    for path in sorted(folder.glob("*.json")):
        try:
            record = read_record(path)
        except (OSError, json.JSONDecodeError, InvalidRecord) as e:
            _warn_once(path, f"warning: skipping {path}: {e}")
            continue
        if budget is not None and record["budget"] != budget:
            continue
        problems = protocol_claim_problems(record)
        if problems:
            _warn_once(
                path,
                f"warning: {path.name} claims protocol {record.get('protocol_version')} but "
                f"{'; '.join(problems)}; it is kept off the leaderboard",
            )
            record["is_standard_protocol"] = False
        yield record


CELL_COLUMNS = [
    "scenario",
    "defense",
    "variant",
    "defense_config",
    "attack",
    "attack_variant",
    "attack_config",
    "kind",
    "access",
    "knowledge",
    "reward_mean",
    "reward_std",
    "asr",
    "episodes",
    "epsilon",
    "protocol_version",
    "is_standard_protocol",
    "budget",
    "seed",
    "victim_source",
    "ball_violations",
    "max_linf",
    "victim_undertrained",
    "env_version",
    "harness_commit",
    "created",
    "wall_time_s",
    "key",
    "adversary_key",
    "adversary_still_rising",
]


def load_records(results: str | Path) -> pd.DataFrame:
    """All records in a results folder, one row per (scenario, defense, attack, seed) cell."""
    import pandas as pd

    rows = []
    for r in iter_records(results):
        m = r["metrics"]
        rows.append(
            {
                "scenario": r["scenario"],
                "defense": r["defense"],
                "variant": r["variant"],
                "defense_config": r["defense_config"],
                "attack": r["attack"],
                "attack_variant": r.get("attack_variant"),
                "attack_config": r.get("attack_config"),
                "kind": r["kind"],
                "access": r.get("access"),
                "knowledge": r.get("knowledge"),
                "reward_mean": m["reward_mean"],
                "reward_std": m["reward_std"],
                "asr": m.get("asr"),
                "episodes": m["episodes"],
                "epsilon": r.get("epsilon"),
                "protocol_version": r["protocol_version"],
                "is_standard_protocol": r["is_standard_protocol"],
                "budget": r["budget"],
                "seed": r["seeds"]["train"],
                "victim_source": r["victim"]["source"],
                "ball_violations": m["ball_violations"],
                "max_linf": m["max_linf"],
                "victim_undertrained": bool(r.get("victim_undertrained", False)),
                "env_version": r["env_version"],
                "harness_commit": r["provenance"]["harness_commit"],
                "created": r["created"],
                "wall_time_s": r["provenance"]["wall_time_s"],
                "key": r["key"],
                "adversary_key": (r.get("adversary") or {}).get("key"),
                "adversary_still_rising": (r.get("adversary") or {}).get("still_rising"),
            }
        )
    return pd.DataFrame(rows, columns=CELL_COLUMNS)


def load_episodes(results: str | Path) -> pd.DataFrame:
    """Every episode of every record, one row per episode, with its cell."""
    import pandas as pd

    rows = []
    for r in iter_records(results):
        for e in r["episodes"]:
            rows.append(
                {
                    "scenario": r["scenario"],
                    "defense": r["defense"],
                    "variant": r["variant"],
                    "attack": r["attack"],
                    "kind": r["kind"],
                    "seed": r["seeds"]["train"],
                    "key": r["key"],
                    "episode": e["index"],
                    "episode_seed": e["seed"],
                    "return": e["return"],
                    "success": e["success"],
                    "length": e["length"],
                    "max_linf": e["max_linf"],
                }
            )
    return pd.DataFrame(rows)


def load_folders(folders: Iterable[str | Path]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(:func:`load_records`, :func:`load_episodes`) of several results folders together, the
    folders without records left out; two empty frames when none has any."""
    import pandas as pd

    frames = [(load_records(f), load_episodes(f)) for f in folders]
    frames = [(c, e) for c, e in frames if len(c)]
    if not frames:
        return pd.DataFrame(), pd.DataFrame()
    return _stack([c for c, _ in frames]), _stack([e for _, e in frames])


def _stack(frames: list[pd.DataFrame]) -> pd.DataFrame:
    """The rows of ``frames`` in one frame with every column of any: a column empty (all NA) in one
    folder, such as MuJoCo's ``asr``, takes no part in deciding the column's dtype."""
    import pandas as pd

    columns = list(dict.fromkeys(c for f in frames for c in f.columns))
    return pd.concat([f.dropna(axis=1, how="all") for f in frames], ignore_index=True).reindex(columns=columns)


def load_curves(results: str | Path) -> pd.DataFrame:
    """Every learned adversary's learning curve, one row per point, with its record's cell."""
    import pandas as pd

    rows = []
    for r in iter_records(results):
        curve = (r.get("adversary") or {}).get("curve")
        if not curve or r["kind"] != "attack":
            continue
        for p in curve["points"]:
            rows.append(
                {
                    "scenario": r["scenario"],
                    "variant": r["variant"],
                    "kind": r["kind"],
                    "attack": r["attack"],
                    "attack_variant": r.get("attack_variant"),
                    "seed": r["seeds"]["train"],
                    "key": r["key"],
                    "created": r["created"],
                    "is_standard_protocol": r["is_standard_protocol"],
                    "still_rising": r["adversary"].get("still_rising"),
                    **p,
                }
            )
    return pd.DataFrame(rows)
