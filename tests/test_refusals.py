"""What bench refuses (docs/refusals.md): one `bench: error:` line naming the option or
file, exit 2, before any job runs — and faults that lose nothing."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from stable_baselines3 import PPO, SAC

from harness.core.errors import InvalidRecord
from harness.pipeline.store import ArtifactStore
from harness.results import read_record, write_record
from harness.scenarios.smoke import make_point_reach

SMOKE = ("--suite", "smoke", "--budget", "smoke", "--no-progress")
ROOT = Path(__file__).resolve().parents[1]


def cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    """The real `bench` command in a subprocess (what a user sees, tracebacks included)."""
    env = {**os.environ, "BENCH_PROGRESS": "0"}
    return subprocess.run(
        [sys.executable, "-m", "harness.cli", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600
    )


def one_error_line(proc: subprocess.CompletedProcess, *needles: str) -> str:
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.startswith("bench: error:")]
    assert len(lines) == 1, proc.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


# --- --defense-set: typed and range-checked before any job runs ---------------------------------


@pytest.mark.parametrize(
    "setting, needle",
    [
        ("lam=abc", "tdrt: lam must be a number ≥ 0, got 'abc'"),
        ("eps_ramp=2", "eps_ramp must be a number in [0, 1]"),
        ("pgd_steps=1.5", "pgd_steps must be a whole number"),
        ("ppo=3", "tdrt: ppo must be a table of PPO hyperparameters"),
        ('ppo={"n_steps":-1}', "tdrt: ppo.n_steps: -1 is not a valid value"),
        ('ppo={"gamma":1.5}', "tdrt: ppo.gamma: 1.5 is not a valid value"),
        ('ppo={"stepz":1}', "unknown PPO hyperparameter(s) ['stepz']; valid:"),
    ],
)
def test_defense_settings_are_typed(bench, setting, needle):
    rc, _, err = bench("run", "--defense", "tdrt", "--attacks", "random", "--defense-set", setting, *SMOKE)
    assert rc == 2 and needle in err and "jobs in" not in err, err


def test_a_bad_defense_setting_is_one_line_from_the_real_cli(tmp_path):
    proc = cli(
        "run",
        "--defense",
        "tdrt",
        "--attacks",
        "random",
        "--defense-set",
        "lam=abc",
        *SMOKE,
        "--cache",
        str(tmp_path / "c"),
        "--results",
        str(tmp_path / "r"),
        cwd=tmp_path,
    )
    one_error_line(proc, "lam")
    assert not (tmp_path / "r" / "records").exists()


# --- external victims: spaces, normalizers, attacks they cannot take ---------------------------


@pytest.fixture(scope="module")
def foreign_models(tmp_path_factory):
    """Models whose action spaces do not fit the 2-d smoke scenario, a SAC victim that does."""
    import gymnasium as gym

    folder = tmp_path_factory.mktemp("foreign")
    for name, env_id in (("discrete", "MountainCar-v0"), ("box1", "MountainCarContinuous-v0")):
        PPO(
            "MlpPolicy",
            gym.make(env_id),
            n_steps=32,
            batch_size=32,
            policy_kwargs={"net_arch": [8]},
            device="cpu",
            seed=0,
        ).learn(32).save(folder / f"{name}.zip")
    SAC(
        "MlpPolicy", make_point_reach("left"), learning_starts=10, policy_kwargs={"net_arch": [8]}, device="cpu", seed=0
    ).learn(20).save(folder / "sac.zip")
    return folder


@pytest.mark.parametrize(
    "model, needle",
    [
        ("discrete", "victim acts in Discrete(3) but scenario smoke/point-reach needs actions in Box(2,)"),
        ("box1", "victim acts in Box(1,) but scenario smoke/point-reach needs actions in Box(2,)"),
    ],
)
def test_external_victims_must_act_in_the_scenarios_space(bench, tmp_path, foreign_models, model, needle):
    rc, _, err = bench(
        "evaluate",
        "--victim",
        str(foreign_models / f"{model}.zip"),
        "--scenario",
        "smoke/point-reach",
        "--episodes",
        "2",
        "--no-progress",
    )
    assert rc == 2 and needle in err, err
    assert not (tmp_path / "results" / "records").exists()


def test_attacks_refuse_victims_they_cannot_differentiate(tmp_path, foreign_models):
    proc = cli(
        "evaluate",
        "--victim",
        str(foreign_models / "sac.zip"),
        "--scenario",
        "smoke/point-reach",
        "--attacks",
        "targeted-pgd",
        "--episodes",
        "2",
        "--no-progress",
        "--cache",
        str(tmp_path / "c"),
        "--results",
        str(tmp_path / "r"),
        cwd=tmp_path,
    )
    one_error_line(proc, "targeted-pgd needs a victim with an SB3 actor-critic policy", "SACPolicy")


@pytest.mark.parametrize(
    "content, needle",
    [
        ({"mean": [0.0] * 5, "var": [1.0] * 5, "std_floor": 0.05, "clip": 10.0}, "normalizer has 5 entries"),
        ({"mean": [0.0, 0.0], "std_floor": 0.05, "clip": 10.0}, "needs numbers under 'mean', 'var'"),
        ({"mean": [0.0, 0.0], "var": [1.0], "std_floor": 0.05, "clip": 10.0}, "must be lists of the same length"),
        ({"mean": [0.0, 0.0], "var": [-1.0, 1.0], "std_floor": 0.05, "clip": 10.0}, "'var' finite and ≥ 0"),
        ("not json", "is not valid JSON"),
    ],
)
def test_bad_normalizer_json(tmp_path, foreign_models, content, needle):
    path = tmp_path / "normalizer.json"
    path.write_text(content if isinstance(content, str) else json.dumps(content))
    proc = cli(
        "evaluate",
        "--victim",
        str(foreign_models / "sac.zip"),
        "--normalizer",
        str(path),
        "--scenario",
        "smoke/point-reach",
        "--episodes",
        "2",
        "--no-progress",
        "--cache",
        str(tmp_path / "c"),
        "--results",
        str(tmp_path / "r"),
        cwd=tmp_path,
    )
    one_error_line(proc, needle)


def test_a_text_file_is_not_a_vecnormalize_pickle(bench, tmp_path, foreign_models):
    path = tmp_path / "vecnormalize.pkl"
    path.write_text("hello\n")
    rc, _, err = bench(
        "evaluate",
        "--victim",
        str(foreign_models / "sac.zip"),
        "--normalizer",
        str(path),
        "--scenario",
        "smoke/point-reach",
        "--episodes",
        "2",
        "--no-progress",
    )
    assert rc == 2 and "neither a normalizer.json nor a readable pickled SB3 VecNormalize" in err, err


# --- the artifact store: corrupted manifests, missing files, dry runs, dead temporaries ---------


def _entry(store: ArtifactStore, key: str = "ab" * 32) -> str:
    store.build(key, lambda d: (d / "model.bin").write_bytes(b"weights"), {"kind": "test"})
    return key


@pytest.mark.parametrize("manifest", ["{}", '{"files": []}', '{"files": {"model.bin": 3}}', "[]", "\xff"])
def test_an_unreadable_manifest_is_a_corrupted_entry(tmp_path, caplog, manifest):
    store = ArtifactStore(tmp_path)
    key = _entry(store)
    (store.path(key) / "manifest.json").write_text(manifest, encoding="latin-1")
    assert not store.has(key)
    assert "manifest" in caplog.text and "recomputed" in caplog.text
    assert not store.path(key).exists()  # removed, so the next run rebuilds it
    _entry(store)
    assert store.has(key)


def test_a_missing_file_is_called_missing(tmp_path, caplog):
    store = ArtifactStore(tmp_path)
    key = _entry(store)
    (store.path(key) / "model.bin").unlink()
    assert not store.has(key)
    assert "model.bin is missing" in caplog.text and "does not match" not in caplog.text


def test_a_dry_run_changes_nothing_on_a_damaged_cache(bench, tmp_path):
    rc, _, err = bench("run", "--defense", "ppo", "--attacks", "random", "--episodes", "2", *SMOKE)
    assert rc == 0, err
    entries = [p.parent for p in (tmp_path / "cache").glob("*/*/manifest.json")]
    assert entries
    for entry in entries:
        (entry / "manifest.json").write_text("{}")
    before = sorted(p.relative_to(tmp_path) for p in (tmp_path / "cache").rglob("*"))
    dry = ("run", "--defense", "ppo", "--attacks", "random", "--episodes", "2", "--dry-run", "--artifacts", *SMOKE)
    rc, out, err = bench(*dry)  # --artifacts: the victim is planned although its cells are recorded
    assert rc == 0 and "[to run]" in out and "a run would recompute it" in err, err
    assert sorted(p.relative_to(tmp_path) for p in (tmp_path / "cache").rglob("*")) == before


def test_temporaries_of_dead_processes_are_cleaned_when_a_run_starts(bench, tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    shard = tmp_path / "cache" / "ab"
    stale = shard / f".tmp-{'ab' * 6}-{dead.pid}-x1y2"
    live = shard / f".tmp-{'ab' * 6}-{os.getpid()}-z3w4"  # a build in progress in a live process
    for folder in (stale, live):
        folder.mkdir(parents=True)
        (folder / "model.zip").write_bytes(b"half")
    rc, _, err = bench("run", "--defense", "ppo", "--attacks", "random", "--episodes", "2", *SMOKE)
    assert rc == 0, err
    assert not stale.exists() and live.exists()
    assert f"removed {stale}" in err


def test_a_lost_rename_race_keeps_the_winners_entry(tmp_path):
    store, key = ArtifactStore(tmp_path), "cd" * 32

    def slow_build(folder):  # another process commits the same key while this one is building
        ArtifactStore(tmp_path).build(key, lambda d: (d / "model.bin").write_bytes(b"winner"), {})
        (folder / "model.bin").write_bytes(b"loser")

    final = store.path(key)
    original = Path.rename

    def rename_after_winner(self, target):
        if Path(target) == final and final.exists():
            raise OSError(39, "Directory not empty")
        return original(self, target)

    pytest.MonkeyPatch().setattr(Path, "rename", rename_after_winner)
    try:
        # discard() runs before the rename; re-create the winner in between, as a racing process would
        original_discard = store.discard

        def discard_then_lose(k):
            original_discard(k)
            ArtifactStore(tmp_path).build(key, lambda d: (d / "model.bin").write_bytes(b"winner"), {})

        store.discard = discard_then_lose
        store.build(key, slow_build, {})
    finally:
        pytest.MonkeyPatch().undo()
        Path.rename = original
    assert store.has(key) and (final / "model.bin").read_bytes() == b"winner"
    assert not list(final.parent.glob(".tmp-*"))


# --- records: non-finite or inconsistent results are never written ------------------------------


def _a_record(bench, tmp_path) -> dict:
    rc, _, err = bench("run", "--defense", "ppo", "--attacks", "random", "--episodes", "2", *SMOKE)
    assert rc == 0, err
    return read_record(next((tmp_path / "results" / "records").glob("*.json")))


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_returns_are_refused_at_write_time(bench, tmp_path, value):
    record = _a_record(bench, tmp_path)
    record["episodes"][0]["return"] = value
    record["metrics"]["reward_mean"] = sum(e["return"] for e in record["episodes"]) / len(record["episodes"])
    with pytest.raises(InvalidRecord, match="non-finite"):
        write_record(tmp_path / "other", record)
    assert not (tmp_path / "other").exists()


def test_metrics_that_disagree_with_episodes_are_refused_at_write_time(bench, tmp_path):
    record = _a_record(bench, tmp_path)
    record["metrics"]["reward_mean"] = -999.0
    with pytest.raises(InvalidRecord, match="do not match its episodes"):
        write_record(tmp_path / "other", record)


def test_a_record_read_before_is_checked_again_once_its_file_changes(bench, tmp_path):
    _a_record(bench, tmp_path)  # read once: its contents are validated in this process
    path = next((tmp_path / "results" / "records").glob("*.json"))
    record = json.loads(path.read_text())
    record["episodes"][0]["return"] = "high"  # same metrics, a schema violation
    path.write_text(json.dumps(record))
    with pytest.raises(InvalidRecord, match="does not match schema"):
        read_record(path)


# --- unwritable folders: one line saying which folder and why -----------------------------------


def _mount_tmpfs(path: Path, options: str) -> bool:
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        return False
    return (
        subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True).returncode == 0
    )


def test_a_read_only_results_folder_is_one_line(tmp_path):
    results = tmp_path / "results"
    mounted = _mount_tmpfs(results, "ro,size=1m")
    if not mounted:
        if os.geteuid() == 0:
            pytest.skip("root without mount: a chmod cannot make a folder read-only for root")
        results.chmod(0o555)
    try:
        proc = cli(
            "run",
            "--defense",
            "ppo",
            "--attacks",
            "random",
            "--episodes",
            "2",
            *SMOKE,
            "--cache",
            str(tmp_path / "cache"),
            "--results",
            str(results),
            cwd=tmp_path,
        )
        one_error_line(proc, f"cannot write to {results}")
        assert not (tmp_path / "cache").exists() or not list((tmp_path / "cache").glob("*/*/manifest.json"))
    finally:
        if mounted:
            subprocess.run(["umount", str(results)], check=False)
        else:
            results.chmod(0o755)


def test_a_full_cache_disk_is_one_line_and_loses_nothing(tmp_path):
    cache = tmp_path / "cache"
    if not _mount_tmpfs(cache, "size=16k"):
        pytest.skip("needs root and mount to make a small filesystem")
    try:
        proc = cli(
            "run",
            "--defense",
            "ppo",
            "--attacks",
            "random",
            "--episodes",
            "2",
            *SMOKE,
            "--cache",
            str(cache),
            "--results",
            str(tmp_path / "results"),
            cwd=tmp_path,
        )
        line = one_error_line(proc, "cannot write", "No space left on device", "re-run the command to resume")
        assert str(cache) in line
        assert not list(cache.glob("*/.tmp-*"))  # the failed build left nothing behind
    finally:
        subprocess.run(["umount", str(cache)], check=False)


@pytest.mark.parametrize("values", ["0", "-3", "1.5"])
def test_a_demonstration_sweep_refuses_counts_that_are_not_whole(bench, values):
    rc, _, err = bench("sweep", "demos", f"--values={values}", *SMOKE, "--dry-run")
    assert rc == 2 and "demo_episodes must be a whole number ≥ 1" in err, err


def test_bench_exits_with_its_status_after_its_exit_handlers_and_flushes_everything(tmp_path):
    """`bench` skips the interpreter's teardown (harness.cli.entry), nothing else: the exit handlers
    run, what it printed arrives whole through a pipe, the status is main's, and a thread still
    running is waited for."""
    script = tmp_path / "entry.py"
    script.write_text(
        textwrap.dedent("""
        import atexit, sys, threading, time
        from harness import cli

        atexit.register(lambda: print("exit handler ran", flush=True))
        if sys.argv[1] == "thread":
            threading.Thread(target=lambda: (time.sleep(0.5), print("thread finished", flush=True))).start()
        sys.argv = ["bench", *sys.argv[2:]]
        cli.entry()
        print("after entry")
    """)
    )

    def entry(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, timeout=120)

    listed = cli("list", "attacks", cwd=tmp_path)
    plain = subprocess.run(
        [sys.executable, "-c", "import sys; from harness.cli import main; sys.exit(main(['list', 'attacks']))"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert listed.returncode == plain.returncode == 0 and listed.stdout == plain.stdout  # the interpreter's exit
    done = entry("-", "list", "defenses")
    assert done.returncode == 0 and "tdrt" in done.stdout and "exit handler ran" in done.stdout
    assert "after entry" not in done.stdout
    failed = entry("-", "run", "--defense", "nope", *SMOKE)
    assert failed.returncode == 2 and "bench: error:" in failed.stderr and "exit handler ran" in failed.stdout
    waited = entry("thread", "list", "suites")
    assert waited.returncode == 0 and "thread finished" in waited.stdout and "exit handler ran" in waited.stdout
    profile = tmp_path / "bench.prof"
    profiled = subprocess.run(
        [sys.executable, "-m", "cProfile", "-o", str(profile), "-m", "harness.cli", "list", "suites"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert profiled.returncode == 0 and profile.stat().st_size > 0  # a profiler writes after bench returns


# --- inputs a CLI fuzz found unhandled: each refused with one line, before anything is written ------


@pytest.mark.parametrize(
    "args, needle",
    [
        (("run", "--results", ""), "--results must name a folder"),
        (("run", "--cache", ""), "--cache must name a folder"),
        (("run", "--epsilon", "1e308"), "ε must be a finite number in (0, 20]"),
        (("run", "--epsilon", "inf"), "ε must be a finite number"),
        (("run", "--episodes", "1000000000"), "at most 10000 episodes per cell"),
        (("evaluate", "--victim", "v.zip", "--scenario", "smoke/point-reach", "--seed", "-1"), "seeds must lie in"),
    ],
)
def test_bad_option_values_are_refused_by_the_parser(args, needle, capsys):
    from harness.cli import parser

    with pytest.raises(SystemExit) as e:
        parser().parse_args(list(args))
    assert e.value.code == 2 and needle in capsys.readouterr().err


@pytest.mark.parametrize(
    "extra, needle",
    [
        (("--attack-set", "x=1e999"), "x: '1e999' is not a finite number"),
        (("--zoo", "nowhere"), "--zoo nowhere: no zoo there"),
    ],
)
def test_bad_run_inputs_are_one_line_and_write_nothing(bench, tmp_path, extra, needle):
    rc, _, err = bench("run", "--attacks", "random", *SMOKE, *extra)
    assert rc == 2 and needle in err and "Traceback" not in err, err
    assert not (tmp_path / "results").exists() and not (tmp_path / "cache").exists()


def test_an_empty_scenario_list_is_refused_not_the_default_suite(bench, tmp_path):
    rc, _, err = bench("run", "--attacks", "random", "--scenarios", "", "--budget", "smoke", "--no-progress")
    assert rc == 2 and "--scenarios: no scenario id given; valid: " in err and "Traceback" not in err, err
    assert not (tmp_path / "results").exists() and not (tmp_path / "cache").exists()


def test_an_empty_cache_variable_is_refused(tmp_path, monkeypatch):
    monkeypatch.setenv("BENCH_CACHE", "")
    one_error_line(cli("run", "--attacks", "random", *SMOKE, "--dry-run", cwd=tmp_path), "BENCH_CACHE is set but empty")
    assert list(tmp_path.iterdir()) == []


def test_a_zoo_size_limit_must_be_positive(tmp_path):
    proc = cli("zoo", "pack", "--limit-mb", "-5", "--dry-run", cwd=tmp_path)
    assert proc.returncode == 2 and "expected a positive number, got '-5'" in proc.stderr, proc.stderr


def test_a_bad_record_is_named_once_per_command(tmp_path):
    (tmp_path / "r" / "records").mkdir(parents=True)
    (tmp_path / "r" / "records" / "bad.json").write_text("{not json")
    proc = cli("tables", "--results", "r", "--out", "t", cwd=tmp_path)  # reads the folder several times
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    assert [line for line in proc.stderr.splitlines() if "bad.json" in line] == [
        "warning: skipping r/records/bad.json: Expecting property name enclosed in double quotes: line 1 column 2 (char 1)"
    ]


def test_the_protocols_own_epsilon_is_no_override(bench, tmp_path):
    rc, _, err = bench("run", "--attacks", "random", *SMOKE, "--epsilon", "0.3", "--episodes", "50")
    assert rc == 0 and "protocol overridden" not in err, err
    from harness.results import load_records

    assert load_records(tmp_path / "results")["is_standard_protocol"].all()


def test_too_many_workers_are_capped_at_the_cores(bench):
    from harness.core.cores import machine_cores

    rc, _, err = bench("run", "--attacks", "random", *SMOKE, "--workers", "100000", "--dry-run")
    assert rc == 0 and f"--workers 100000 capped at {machine_cores()}" in err


def test_files_that_are_not_what_they_claim(tmp_path):
    (tmp_path / "notazip.zip").write_text("not a zip")
    (tmp_path / "empty.zip").write_bytes(b"")
    for name in ("notazip.zip", "empty.zip"):
        proc = cli(
            "evaluate",
            "--victim",
            str(tmp_path / name),
            "--scenario",
            "smoke/point-reach",
            "--attacks",
            "random",
            "--episodes",
            "2",
            "--results",
            str(tmp_path / "r"),
            "--cache",
            str(tmp_path / "c"),
            cwd=tmp_path,
        )
        one_error_line(proc, name, "is not a readable SB3 model file")
    (tmp_path / "zoo").mkdir()
    (tmp_path / "zoo" / "manifest.json").write_text("{not json")
    for command in ("list", "verify"):
        proc = cli("zoo", command, "--zoo-dir", str(tmp_path / "zoo"), cwd=tmp_path)
        one_error_line(proc, "is not a bench zoo manifest")


def test_paths_that_do_not_exist_or_cannot_be_written(tmp_path, monkeypatch):
    monkeypatch.setenv("BENCH_PROGRESS_EVERY_S", "abc")
    one_error_line(cli("list", cwd=tmp_path), "BENCH_PROGRESS_EVERY_S='abc'")
    monkeypatch.delenv("BENCH_PROGRESS_EVERY_S")
    one_error_line(cli("zoo", "verify", "--zoo-dir", str(tmp_path / "nothing"), cwd=tmp_path), "no zoo there")
    one_error_line(cli("submission", "validate", str(tmp_path / "typo"), cwd=tmp_path), "no submission folder at")
    one_error_line(
        cli("tables", "--results", str(ROOT / "published"), "--out", "/proc/bench-tables", cwd=tmp_path),
        "cannot use /proc/bench-tables",
    )
    (tmp_path / "a-file").write_text("")
    one_error_line(
        cli("leaderboard", "--results", str(ROOT / "published"), "--out", str(tmp_path / "a-file"), cwd=tmp_path),
        "a-file",
    )


def test_a_refused_ray_address_leaves_no_run_log(tmp_path):
    pytest.importorskip("ray")
    proc = cli(
        "run",
        "--attacks",
        "random",
        *SMOKE,
        "--executor",
        "ray",
        "--ray-address",
        "127.0.0.1:1",
        "--results",
        str(tmp_path / "r"),
        "--cache",
        str(tmp_path / "c"),
        cwd=tmp_path,
    )
    assert proc.returncode == 2, proc.stderr
    assert not (tmp_path / "r").exists() and not (tmp_path / "c").exists()


def test_a_named_submission_folder_without_a_plugin_is_reported_and_bench_goes_on(bench, monkeypatch, tmp_path):
    from harness.core import registry

    monkeypatch.setattr(registry, "BROKEN", {})
    monkeypatch.setenv("BENCH_SUBMISSIONS", str(tmp_path / "nowhere"))
    rc, out, err = bench("list", "attacks")
    assert rc == 0 and "random" in out
    assert f"BENCH_SUBMISSIONS names {tmp_path / 'nowhere'}, which holds no plugin.py" in err


@pytest.mark.parametrize("value", ["-1", "0", "abc", "inf"])
def test_bench_compare_refuses_a_tolerance_that_is_not_positive(bench, value):
    rc, _, err = bench("compare", "published", "published", "--rtol", value)
    assert rc == 2 and err.strip().startswith("bench: error: argument --rtol") and len(err.strip().splitlines()) == 1
