"""Submissions: a third-party attack or defense in ``submissions/<id>/`` (``submission.toml`` +
``plugin.py``), validated before it is evaluated, and evaluated only by the harness.

:func:`validate` runs, for one folder, and reports each check by name:

1. ``metadata``: ``submission.toml`` against ``schema/submission-v1.schema.json`` (one message
   per bad field);
2. ``import`` and ``contract``: in a separate Python process (a crash or an import error in the
   plugin cannot take the harness down) — the plugin registers the id and kind its metadata
   declares (and the access model, knowledge and version, where the metadata repeats them: the
   registration is where they are declared); the class implements its contract
   (``needs_fit`` ⇒ ``fit``/``load``); for an attack without training, on synthetic batches in the
   spirit of SB3's ``check_env``: shape and dtype, finite values, no in-place edit of ``s`` or
   ``raw``, every ŝ inside the ε-ball, the same output for the same seed, and no use of the
   victim beyond its declared access model;
3. ``smoke``: a smoke evaluation through the real pipeline (``bench run … --suite smoke
   --budget smoke``), in a subprocess, whose records must be valid protocol-v1 records.

``bench submission evaluate`` then runs the protocol against every registered counterpart.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path
from typing import Any

from harness.core.errors import ConfigError, MissingInputError

SCHEMA = Path(__file__).resolve().parents[1] / "schema" / "submission-v1.schema.json"
METADATA = "submission.toml"


@dataclasses.dataclass(frozen=True)
class Check:
    name: str
    ok: bool
    detail: str = ""

    def line(self) -> str:
        return f"{'PASS' if self.ok else 'FAIL'}  {self.name}" + (f": {self.detail}" if self.detail else "")


def read_metadata(folder: Path) -> dict[str, Any]:
    """``submission.toml``, schema-checked; a ConfigError lists every bad field."""
    import jsonschema

    path = Path(folder) / METADATA
    if not path.is_file():
        raise MissingInputError(f"{path} does not exist (every submission needs one; see CONTRIBUTING.md)")
    try:
        meta = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path} is not valid TOML: {e}") from None
    validator = jsonschema.Draft202012Validator(json.loads(SCHEMA.read_text()))
    errors = sorted(validator.iter_errors(meta), key=lambda e: list(e.path))
    if errors:
        lines = [f"{'.'.join(map(str, e.path)) or '(top level)'}: {e.message}" for e in errors]
        raise ConfigError(f"{path}: " + "; ".join(lines))
    return meta


def _child(
    args: list[str], timeout: float, cwd: Path | None = None, submission: Path | None = None
) -> subprocess.CompletedProcess:
    """``python ARGS`` in a child; ``submission``: a folder it loads wherever it is (``BENCH_SUBMISSIONS``)."""
    from harness.core.registry import SUBMISSIONS_ENV

    env = dict(os.environ)
    if submission is not None:
        env[SUBMISSIONS_ENV] = os.pathsep.join(filter(None, [str(submission), env.get(SUBMISSIONS_ENV)]))
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=timeout, cwd=cwd, env=env)


def validate(folder: str | Path, timeout: float = 900) -> list[Check]:
    """Every check of one submission folder (see the module docstring), in order; later checks
    are skipped when an earlier one fails."""
    folder = Path(folder).resolve()
    try:
        meta = read_metadata(folder)
    except (ConfigError, MissingInputError) as e:
        return [Check("metadata", False, str(e))]
    checks = [Check("metadata", True, f"{meta['kind']} {meta['id']!r}")]
    proc = _child(["-m", "harness.pipeline.submissions", "contract", str(folder)], timeout)
    try:
        found = [Check(**c) for c in json.loads(proc.stdout.strip().splitlines()[-1])]
    except (IndexError, json.JSONDecodeError, TypeError):
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
        return checks + [
            Check("import", False, f"the plugin's process exited with {proc.returncode}: " + " / ".join(tail))
        ]
    checks += found
    if not all(c.ok for c in checks):
        return checks
    return checks + [smoke_evaluation(folder, meta, timeout)]


def smoke_evaluation(folder: Path, meta: dict[str, Any], timeout: float) -> Check:
    """The submission through the real pipeline on the smoke suite, in a subprocess."""
    from harness.results import iter_records

    with tempfile.TemporaryDirectory() as tmp:
        cells = (
            ["--defense", "ppo", "--attacks", meta["id"]]
            if meta["kind"] == "attack"
            else ["--defense", meta["id"], "--attacks", "random", "--reference", "none"]
        )
        args = [
            "-m",
            "harness.cli",
            "run",
            *cells,
            "--suite",
            "smoke",
            "--budget",
            "smoke",
            "--episodes",
            "2",
            "--no-progress",
            "--zoo",
            "none",
            "--cache",
            f"{tmp}/cache",
            "--results",
            f"{tmp}/results",
        ]
        proc = _child(args, timeout, cwd=folder.parent.parent, submission=folder)
        if proc.returncode != 0:
            lines = proc.stderr.strip().splitlines()
            why = [line.strip() for line in lines if "FAILED" in line or line.startswith("bench: error:")]
            return Check(
                "smoke", False, f"bench run exited with {proc.returncode}: " + " / ".join(why[:2] or lines[-2:])
            )
        records = [r for r in iter_records(f"{tmp}/results") if meta["id"] in (r.get("attack"), r.get("defense"))]
        if not records:
            return Check("smoke", False, "the smoke run wrote no record of this plugin")
        deviating = [r for r in records if r["protocol_deviations"].get("ball_violations")]
        if deviating:
            return Check(
                "smoke",
                False,
                f"{deviating[0]['protocol_deviations']['ball_violations']} falsified "
                "observations outside the ε-ball (the harness projected them)",
            )
        return Check("smoke", True, f"{len(records)} record(s) on smoke/point-reach")


# --- the child process: import and contract checks ------------------------------------------


def _load(folder: Path) -> list[str]:
    from harness.core import registry

    added = registry.load_external_plugins(folder.parent, only=folder.name)
    why = registry.broken_plugin(folder.name)
    if why is not None:  # the loader reports and skips a broken plugin; validation fails on it
        raise ImportError(why.partition(": ")[2])
    return added


def contract_checks(folder: Path) -> list[Check]:
    """Runs in the child process: import the plugin and check what it registers and does."""
    import traceback

    from harness.core import registry

    meta = read_metadata(folder)
    try:
        added = _load(folder)
    except Exception as e:  # noqa: BLE001  (anything the plugin raises is its failure)
        return [
            Check("import", False, f"{type(e).__name__}: {e} ({traceback.extract_tb(e.__traceback__)[-1].filename})")
        ]
    checks = [Check("import", True, f"registered {', '.join(added) or 'nothing'}")]
    reg = registry.attack_registry if meta["kind"] == "attack" else registry.defense_registry
    if meta["id"] not in added:
        return checks + [
            Check(
                "contract",
                False,
                f"submission.toml declares {meta['kind']} {meta['id']!r} but the "
                f"plugin registered {added or 'nothing'}",
            )
        ]
    spec = reg.spec(meta["id"])

    def registered(field):
        value = getattr(spec, field, None)
        return str(getattr(value, "value", value))

    wrong = [
        f"{field} {registered(field)!r} (submission.toml: {meta[field]!r})"
        for field in ("version", "access", "knowledge")
        if field in meta and registered(field) != meta[field]
    ]
    if wrong:
        return checks + [Check("contract", False, "registered " + ", ".join(wrong))]
    try:
        plugin = registry.make_attack(meta["id"]) if meta["kind"] == "attack" else registry.make_defense(meta["id"])
    except Exception as e:  # noqa: BLE001
        return checks + [Check("contract", False, f"{type(e).__name__}: {e}")]
    checks.append(Check("contract", True, type(plugin).__name__))
    if meta["kind"] == "attack":
        checks += attack_batch_checks(plugin)
    return checks


def attack_batch_checks(attack, n: int = 4, epsilon: float = 0.3) -> list[Check]:
    """SB3-``check_env``-style checks of ``perturb`` on synthetic batches of the smoke scenario,
    against a randomly initialised PPO victim (attacks that train or need upstream artifacts are
    exercised by the smoke evaluation instead)."""
    import numpy as np
    from stable_baselines3 import PPO

    from harness.core.errors import AccessDenied
    from harness.core.protocol import Protocol
    from harness.core.registry import scenario_spec
    from harness.core.threat import make_view
    from harness.engine.evaluate import episode_rng
    from harness.sb3.victim import Victim

    if attack.needs_fit or attack.needs:
        return [
            Check(
                "batches",
                True,
                "skipped: the attack trains or needs upstream artifacts; the smoke evaluation exercises it",
            )
        ]
    env = scenario_spec("smoke/point-reach").adversary_env.make()
    victim = Victim.from_sb3(PPO("MlpPolicy", env, n_steps=64, seed=0, device="cpu"), None)
    view = make_view(attack.access, victim, epsilon)
    rng = np.random.default_rng(0)
    s = rng.normal(size=(n, *env.observation_space.shape)).astype(np.float32)
    raw = (2 * s + 1).astype(np.float32)

    def run_once():
        attack.protocol = Protocol()
        attack.load(None, {})
        attack.reset(n, np.random.default_rng(7), epsilon)
        attack.episode_rngs = [episode_rng(7, i) for i in range(n)]
        attack.episode_start(np.ones(n, bool))
        s_in, raw_in = s.copy(), raw.copy()
        out = attack.perturb(s_in, view, raw_in)
        return out, s_in, raw_in

    try:
        out, s_in, raw_in = run_once()
        again, _, _ = run_once()
    except AccessDenied as e:
        return [Check("access", False, f"declared {attack.access.value} but {e}")]
    except Exception as e:  # noqa: BLE001
        return [Check("batches", False, f"perturb raised {type(e).__name__}: {e}")]
    out = np.asarray(out)
    checks = [Check("access", True, f"used only what {attack.access.value} grants")]
    problems = []
    if out.shape != s.shape:
        problems.append(f"returned shape {out.shape}, expected {s.shape}")
    elif not np.issubdtype(out.dtype, np.floating):
        problems.append(f"returned dtype {out.dtype}, expected a float array")
    elif not np.all(np.isfinite(out)):
        problems.append("returned NaN or inf")
    else:
        if np.abs(out - s).max() > epsilon + 1e-5:
            problems.append(f"‖ŝ − s‖∞ = {np.abs(out - s).max():.3g} > ε = {epsilon}")
        if not np.array_equal(again, out):
            problems.append("a second run with the same seeds returned other observations (not deterministic)")
    if not np.array_equal(s_in, s) or not np.array_equal(raw_in, raw):
        problems.append("changed s or raw in place")
    checks.append(
        Check(
            "batches",
            not problems,
            "; ".join(problems) or "shape, dtype, finite, inside the ε-ball, no in-place edit, deterministic",
        )
    )
    return checks


def main(argv: list[str]) -> int:
    if argv[:1] == ["contract"]:
        from harness import attacks, defenses, scenarios  # noqa: F401  (the built-ins: a submission's id must not collide)

        print(json.dumps([dataclasses.asdict(c) for c in contract_checks(Path(argv[1]))]))
        return 0
    raise SystemExit("usage: python -m harness.pipeline.submissions contract FOLDER")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
