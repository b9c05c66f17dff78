"""Fuzz the CLI as a new user would: run ``bench`` on bad (or odd but legitimate) inputs, each in a
fresh empty folder, and count how many are handled as docs/refusals.md promises.

A bad input is handled when bench exits non-zero with exactly one ``error:`` line, no traceback,
and leaves nothing in the folder; a legitimate one when it exits 0 without a traceback; a bad
record among those a report reads when the report is written and the record named in one
``warning:`` line; a bad submission when ``validate`` reports it with ``FAIL`` and exits 1. Prints a
line per case that is not handled, then ``tried N, clean M``; exit 1 if any is not handled.

    python benchmarks/cli_fuzz.py            # every case
    python benchmarks/cli_fuzz.py epsilon    # the cases whose name contains "epsilon"
"""

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

BENCH = str(Path(sys.executable).with_name("bench"))
DRY = ("--suite", "smoke", "--budget", "smoke", "--dry-run")
REFUSE, OK, WARN, REPORT = "refuse", "ok", "warn", "report"


def _record_garbage(folder: Path) -> None:
    (folder / "r" / "records").mkdir(parents=True)
    (folder / "r" / "records" / "bad.json").write_text("{not json")


def _record_wrong_shape(folder: Path) -> None:
    (folder / "r" / "records").mkdir(parents=True)
    (folder / "r" / "records" / "bad.json").write_text('{"scenario": 3, "episodes": "x"}')


def _record_list(folder: Path) -> None:
    (folder / "r" / "records").mkdir(parents=True)
    (folder / "r" / "records" / "bad.json").write_text("[1, 2]")


def _a_file(name: str):
    def make(folder: Path) -> None:
        (folder / name).write_text("x")

    return make


def _submission(toml: str, plugin: str):
    def make(folder: Path) -> None:
        sub = folder / "sub"
        sub.mkdir()
        (sub / "submission.toml").write_text(toml)
        (sub / "plugin.py").write_text(plugin)

    return make


_GOOD_TOML = 'id = "x"\nkind = "attack"\nname = "X"\nauthors = ["A"]\n'

# (name, argv, expected, setup, environment)
CASES = [
    ("no subcommand", (), REFUSE, None, {}),
    ("unknown subcommand", ("frobnicate",), REFUSE, None, {}),
    ("unknown scenario", ("run", "--scenarios", "nosuch/x", "--budget", "smoke", "--dry-run"), REFUSE, None, {}),
    ("one unknown scenario of two", ("run", "--scenarios", "smoke/point-reach,nosuch", "--dry-run"), REFUSE, None, {}),
    ("empty scenarios", ("run", "--scenarios", "", "--dry-run"), REFUSE, None, {}),
    ("empty attacks (victims only)", ("run", "--attacks", "", *DRY), OK, None, {}),
    ("attacks of commas (victims only)", ("run", "--attacks", ",,", *DRY), OK, None, {}),
    ("empty defense", ("run", "--defense", "", *DRY), REFUSE, None, {}),
    ("unknown reference", ("run", "--reference", "nosuch", *DRY), REFUSE, None, {}),
    (
        "suite and scenarios",
        ("run", "--suite", "smoke", "--scenarios", "smoke/point-reach", "--dry-run"),
        REFUSE,
        None,
        {},
    ),
    ("seed not a number", ("run", "--seeds", "0,abc", *DRY), REFUSE, None, {}),
    ("seed huge", ("run", "--seeds", "99999999999999999999", *DRY), REFUSE, None, {}),
    ("seed float", ("run", "--seeds", "1.5", *DRY), REFUSE, None, {}),
    ("epsilon negative", ("run", "--epsilon", "-0.1", *DRY), REFUSE, None, {}),
    ("epsilon zero", ("run", "--epsilon", "0", *DRY), REFUSE, None, {}),
    ("epsilon nan", ("run", "--epsilon", "nan", *DRY), REFUSE, None, {}),
    ("epsilon word", ("run", "--epsilon", "big", *DRY), REFUSE, None, {}),
    ("epsilon hex float", ("run", "--epsilon", "0x1p-2", *DRY), REFUSE, None, {}),
    ("workers zero", ("run", "--workers", "0", *DRY), REFUSE, None, {}),
    ("workers negative", ("run", "--workers", "-3", *DRY), REFUSE, None, {}),
    ("workers word", ("run", "--workers", "many", *DRY), REFUSE, None, {}),
    ("episodes zero", ("run", "--episodes", "0", *DRY), REFUSE, None, {}),
    ("episodes negative", ("run", "--episodes", "-5", *DRY), REFUSE, None, {}),
    ("episodes float", ("run", "--episodes", "2.5", *DRY), REFUSE, None, {}),
    ("empty budget", ("run", "--budget", "", "--suite", "smoke", "--dry-run"), REFUSE, None, {}),
    ("setting without =", ("run", "--defense-set", "lam", *DRY), REFUSE, None, {}),
    ("setting without key", ("run", "--defense-set", "=1", *DRY), REFUSE, None, {}),
    ("setting bad json", ("run", "--defense-set", "ppo={bad", *DRY), REFUSE, None, {}),
    ("attack setting of no attack", ("run", "--attacks", "random", "--attack-set", "nosuch=1", *DRY), REFUSE, None, {}),
    ("generator unknown", ("run", "--attacks", "bia-ilfd", "--attack-set", "generator=nosuch", *DRY), REFUSE, None, {}),
    ("plugin memory word", ("run", "--plugin-memory", "lots", *DRY), REFUSE, None, {}),
    ("plugin memory zero", ("run", "--plugin-memory", "0", *DRY), REFUSE, None, {}),
    ("plugin memory negative", ("run", "--plugin-memory", "-1", *DRY), REFUSE, None, {}),
    ("plugin memory inf", ("run", "--plugin-memory", "inf", *DRY), REFUSE, None, {}),
    ("plugin timeout zero", ("run", "--plugin-timeout", "0", *DRY), REFUSE, None, {}),
    ("plugin timeout nan", ("run", "--plugin-timeout", "nan", *DRY), REFUSE, None, {}),
    ("env plugin memory", ("run", *DRY), REFUSE, None, {"BENCH_PLUGIN_MEMORY": "abc"}),
    ("env plugin timeout", ("run", *DRY), REFUSE, None, {"BENCH_PLUGIN_TIMEOUT": "-1"}),
    ("env jail", ("run", *DRY), REFUSE, None, {"BENCH_JAIL": "maybe"}),
    ("env sandbox", ("run", *DRY), REFUSE, None, {"BENCH_SANDBOX": "sometimes"}),
    ("env cache empty", ("run", *DRY), REFUSE, None, {"BENCH_CACHE": ""}),
    ("env progress every inf", ("list",), REFUSE, None, {"BENCH_PROGRESS_EVERY_S": "inf"}),
    ("results is a file", ("run", "--results", "f", "--attacks", "random", *DRY[:-1]), REFUSE, _a_file("f"), {}),
    ("cache is a file", ("run", "--cache", "f", "--attacks", "random", *DRY[:-1]), REFUSE, _a_file("f"), {}),
    ("zoo empty", ("run", "--zoo", "", *DRY), REFUSE, None, {}),
    ("ray address garbage, serial", ("run", "--executor", "serial", "--ray-address", "x:y", *DRY), REFUSE, None, {}),
    ("attacks very long", ("run", "--attacks", "a" * 20000, *DRY), REFUSE, None, {}),
    ("attacks not utf-8", ("run", "--attacks", os.fsdecode(b"\xff\xfe"), *DRY), REFUSE, None, {}),
    ("tables of no folder", ("tables", "--results", "nosuch"), REFUSE, None, {}),
    ("tables unknown budget", ("tables", "--budget", "nosuch"), REFUSE, None, {}),
    ("tables of garbage record", ("tables", "--results", "r", "--out", "t"), WARN, _record_garbage, {}),
    ("report of wrong-shaped record", ("report", "--results", "r", "--out", "x.md"), WARN, _record_wrong_shape, {}),
    ("leaderboard of a list record", ("leaderboard", "--results", "r", "--out", "l"), WARN, _record_list, {}),
    (
        "leaderboard of an empty folder",
        ("leaderboard", "--results", "e", "--out", "l"),
        REFUSE,
        lambda f: (f / "e").mkdir(),
        {},
    ),
    ("export unknown format", ("export", "--format", "xml"), REFUSE, None, {}),
    ("export of no folder", ("export", "--results", "nosuch", "--out", "x.csv"), REFUSE, None, {}),
    ("publish check of no folder", ("publish", "--check", "--results", "nosuch"), REFUSE, None, {}),
    ("compare without folders", ("compare",), REFUSE, None, {}),
    ("compare of no folders", ("compare", "nosuch", "nosuch2"), REFUSE, None, {}),
    ("compare rtol negative", ("compare", "--rtol", "-1", "a", "b"), REFUSE, None, {}),
    ("compare rtol word", ("compare", "--rtol", "tight", "a", "b"), REFUSE, None, {}),
    (
        "evaluate missing victim",
        ("evaluate", "--victim", "nosuch.zip", "--scenario", "smoke/point-reach"),
        REFUSE,
        None,
        {},
    ),
    (
        "evaluate unknown scenario",
        ("evaluate", "--victim", "v.zip", "--scenario", "nosuch/x"),
        REFUSE,
        _a_file("v.zip"),
        {},
    ),
    (
        "evaluate unknown algo",
        ("evaluate", "--victim", "v.zip", "--scenario", "smoke/point-reach", "--algo", "nosuch"),
        REFUSE,
        _a_file("v.zip"),
        {},
    ),
    ("evaluate victim is a folder", ("evaluate", "--victim", ".", "--scenario", "smoke/point-reach"), REFUSE, None, {}),
    ("sweep values words", ("sweep", "epsilon", "--values", "a,b", *DRY), REFUSE, None, {}),
    ("sweep epsilon negative", ("sweep", "epsilon", "--values", "0.1,-1", *DRY), REFUSE, None, {}),
    ("sweep demos zero", ("sweep", "demos", "--values", "0", *DRY), REFUSE, None, {}),
    ("sweep demos fraction", ("sweep", "demos", "--values", "2.5", *DRY), REFUSE, None, {}),
    ("sweep lambda nan", ("sweep", "lambda", "--values", "nan", *DRY), REFUSE, None, {}),
    ("sweep unknown kind", ("sweep", "gamma", *DRY), REFUSE, None, {}),
    ("defense setting out of range", ("run", "--defense", "tdrt", "--defense-set", "lam=-1", *DRY), REFUSE, None, {}),
    (
        "ppo setting zero steps",
        ("run", "--attacks", "sa-rl", "--attack-set", 'ppo={"n_steps": 0}', *DRY),
        REFUSE,
        None,
        {},
    ),
    ("tables unknown show", ("tables", "--show", "nosuch"), REFUSE, None, {}),
    ("zoo pack negative limit", ("zoo", "pack", "--limit-mb", "-5", "--dry-run"), REFUSE, None, {}),
    ("zoo pack word limit", ("zoo", "pack", "--limit-mb", "big", "--dry-run"), REFUSE, None, {}),
    ("zoo list of a file", ("zoo", "list", "--zoo-dir", "f"), REFUSE, _a_file("f"), {}),
    (
        "evaluate missing normalizer",
        ("evaluate", "--victim", "v.zip", "--normalizer", "n.pkl", "--scenario", "smoke/point-reach"),
        REFUSE,
        _a_file("v.zip"),
        {},
    ),
    ("submissions folder of nothing", ("list", "attacks"), OK, None, {"BENCH_SUBMISSIONS": "/nonexistent"}),
    ("zoo build into /proc", ("zoo", "build", "--zoo-dir", "/proc/nosuch"), REFUSE, None, {}),
    ("zoo add of an uncached run", ("zoo", "add"), OK, None, {}),
    ("submission evaluate of nothing", ("submission", "evaluate", "nosuch", "--dry-run"), REFUSE, None, {}),
    ("submission toml broken", ("submission", "validate", "sub"), REPORT, _submission("id = [", "x = 1\n"), {}),
    (
        "submission plugin syntax error",
        ("submission", "validate", "sub"),
        REPORT,
        _submission(_GOOD_TOML, "def (:\n"),
        {},
    ),
    ("submission of a file", ("submission", "validate", "f"), REFUSE, _a_file("f"), {}),
    ("list unknown kind", ("list", "nosuch"), REFUSE, None, {}),
    # legitimate, if odd: these must work
    ("trailing comma in attacks", ("run", "--attacks", "random,", *DRY), OK, None, {}),
    ("repeated option, last wins", ("run", "--seeds", "0", "--seeds", "1", *DRY), OK, None, {}),
    ("list into a closed pipe", ("list",), OK, "pipe", {}),
    ("help of run", ("run", "--help"), OK, None, {}),
    ("seeds with spaces", ("run", "--seeds", " 0, 1", *DRY), OK, None, {}),
    ("attacks missing, no records", ("run", "--attacks", "missing", *DRY), REFUSE, None, {}),
    ("paper budget planned", ("run", "--budget", "paper", "--suite", "smoke", "--dry-run"), OK, None, {}),
    ("every artifact planned", ("run", "--artifacts", "--all-rows", *DRY), OK, None, {}),
]


def _files(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def run_case(argv, expected, setup, env) -> str | None:
    """None when handled, else what went wrong."""
    folder = Path(tempfile.mkdtemp(prefix="fuzz"))
    try:
        if callable(setup):
            setup(folder)
        before = _files(folder)
        environment = {**os.environ, "BENCH_PROGRESS": "0", **env}
        if setup == "pipe":  # a reader that stops after one line: bench must not print a traceback
            proc = subprocess.run(
                f"{BENCH} {' '.join(argv)} | head -1", shell=True, cwd=folder, env=environment,
                capture_output=True, text=True, timeout=300,
            )  # fmt: skip
        else:
            proc = subprocess.run(
                [BENCH, *argv], cwd=folder, env=environment, capture_output=True, text=True, timeout=300
            )
        err = proc.stderr
        if "Traceback" in err:
            return "traceback: " + err.strip().splitlines()[-1][:160]
        if expected in (OK, WARN):
            if proc.returncode != 0:
                return f"exit {proc.returncode}: {err.strip()[-160:]}"
            warnings = [line for line in err.splitlines() if line.startswith("warning:")]
            return None if expected == OK or len(warnings) == 1 else f"{len(warnings)} warning lines"
        if expected == REPORT:
            fails = [line for line in proc.stdout.splitlines() if "FAIL" in line]
            return None if proc.returncode == 1 and fails else f"exit {proc.returncode}, {len(fails)} FAIL lines"
        if proc.returncode == 0:
            return "exit 0 on bad input"
        errors = [line for line in err.splitlines() if "error:" in line]
        if len(errors) != 1:
            return f"{len(errors)} error lines: {err.strip()[-200:]!r}"
        left = _files(folder) - before
        if left:
            return f"refused but wrote {sorted(left)[:3]}"
        return None
    except subprocess.TimeoutExpired:
        return "no answer within 300 s"
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def main(argv: list[str]) -> int:
    chosen = [c for c in CASES if not argv or any(a in c[0] for a in argv)]
    clean = 0
    for name, args, expected, setup, env in chosen:
        problem = run_case(args, expected, setup, env)
        if problem is None:
            clean += 1
        else:
            print(f"NOT HANDLED  {name}: {problem}", flush=True)
    print(f"tried {len(chosen)}, clean {clean}")
    return 0 if clean == len(chosen) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
