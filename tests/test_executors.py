"""One run graph, three executors (serial, local, ray); concurrency on one cache; resume after
SIGKILL; a failing job's dependents are skipped and independent jobs finish."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from harness.results import load_episodes

GRID = (
    "--defense",
    "ppo,tdrt",
    "--attacks",
    "random,sa-rl",
    "--suite",
    "smoke",
    "--budget",
    "smoke",
    "--episodes",
    "4",
    "--no-progress",
)


def bench_process(*args: str, cwd: Path, **kwargs) -> subprocess.Popen:
    env = {**os.environ, "BENCH_PROGRESS": "0"}
    return subprocess.Popen(
        [sys.executable, "-m", "harness.cli", *args],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kwargs,
    )


def bench_cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    proc = bench_process(*args, cwd=cwd)
    out, err = proc.communicate(timeout=900)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def write_plugin(tmp_path: Path, folder: str, code: str) -> None:
    """A third-party plugin in ``tmp_path/submissions/<folder>/``, where a ``bench`` run there loads it."""
    plugin = tmp_path / "submissions" / folder / "plugin.py"
    plugin.parent.mkdir(parents=True)
    plugin.write_text(code)


def skip_without(executor: str) -> None:
    if executor == "ray":
        pytest.importorskip("ray", reason="the Ray executor is the optional extra .[ray] (CI installs it)")


def returns(results: Path) -> list[tuple[str, int, float]]:
    episodes = load_episodes(results).sort_values(["key", "episode"])
    return list(zip(episodes["key"], episodes["episode"], episodes["return"]))


def test_serial_local_and_ray_give_identical_records(tmp_path):
    skip_without("ray")
    runs = {}
    for executor in ("serial", "local", "ray"):
        folder = tmp_path / executor
        extra = () if executor == "serial" else ("--workers", "2")
        proc = bench_cli(
            "run",
            *GRID,
            "--executor",
            executor,
            *extra,
            "--cache",
            str(folder / "cache"),
            "--results",
            str(folder / "results"),
            cwd=tmp_path,
        )
        assert proc.returncode == 0, proc.stderr
        if executor != "serial":
            assert f"{executor} executor: 2 job(s) at a time" in proc.stderr
        runs[executor] = returns(folder / "results")
    assert len(runs["serial"]) == 6 * 4  # (clean, random, sa-rl) × 2 victims × 4 episodes
    assert runs["local"] == runs["serial"] and runs["ray"] == runs["serial"]  # the same keys and returns


def test_the_executor_options_are_checked(bench):
    rc, _, err = bench("run", *GRID, "--executor", "dask")
    assert rc == 2 and "Valid executor ids: auto, serial, local, ray" in err
    rc, _, err = bench("run", *GRID, "--executor", "serial", "--workers", "4")
    assert rc == 2 and "--workers needs --executor local or ray" in err
    rc, _, err = bench("run", *GRID, "--ray-address", "auto")
    assert rc == 2 and "--ray-address needs --executor ray" in err


@pytest.mark.timeout(120)  # ray.init alone retried such an address for minutes
def test_a_ray_address_where_no_cluster_answers_is_a_clear_error(bench, monkeypatch):
    skip_without("ray")
    import socket

    with socket.socket() as s:  # a port that was free a moment ago: nothing listens there
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rc, _, err = bench("run", *GRID, "--executor", "ray", "--ray-address", f"127.0.0.1:{port}")
    assert rc == 2 and f"--ray-address 127.0.0.1:{port}: no Ray cluster answers there" in err
    assert "ray start --head" in err
    monkeypatch.setenv("RAY_ADDRESS", f"ray://127.0.0.1:{port}")  # read as Ray reads it, when no option names one
    rc, _, err = bench("run", *GRID, "--executor", "ray")
    assert rc == 2 and f"RAY_ADDRESS=ray://127.0.0.1:{port}: no Ray cluster answers there" in err


def test_two_processes_on_one_cache_build_each_artifact_once(tmp_path):
    args = (
        "run",
        "--defense",
        "ppo",
        "--attacks",
        "sa-rl",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "2",
        "--no-progress",
        "--cache",
        str(tmp_path / "cache"),
    )
    procs = [bench_process(*args, "--results", str(tmp_path / f"results{i}"), cwd=tmp_path) for i in range(2)]
    errs = [p.communicate(timeout=900)[1] for p in procs]
    assert all(p.returncode == 0 for p in procs), errs

    def outcome(err: str, label: str) -> str:
        lines = err.split(label, 1)[1].splitlines()[1:]
        return next(line for line in lines if "done in" in line or "reused from cache" in line)

    trained = [outcome(err, "train ppo victim") for err in errs]
    assert sum("done in" in line for line in trained) == 1, trained  # one trained it ...
    assert sum("reused from cache" in line for line in trained) == 1, trained  # ... the other reused it
    fits = [outcome(err, "fit sa-rl adversary") for err in errs]
    assert sum("done in" in line for line in fits) == 1, fits
    assert returns(tmp_path / "results0") == returns(tmp_path / "results1")
    assert not list((tmp_path / "cache").glob("*/.tmp-*"))


def test_three_processes_executing_one_job_leave_one_intact_entry(tmp_path):
    code = textwrap.dedent(f"""
        import harness
        from harness.core.protocol import Protocol
        from harness.pipeline.runners import JobContext, execute
        from harness.pipeline.jobs import victim_job
        job = victim_job("ppo", {{}}, "smoke/point-reach", "smoke", 0, Protocol())
        ctx = JobContext(store_root={str(tmp_path / "cache")!r}, results_dir={str(tmp_path / "r")!r},
                         show_progress=False, zoo=None)
        state, _ = execute(job, ctx)
        print(state, ctx.store.has(job.key))
    """)
    procs = [
        subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for _ in range(3)
    ]
    outs = [p.communicate(timeout=600) for p in procs]
    assert all(p.returncode == 0 for p in procs), [e for _, e in outs]
    states = sorted(out.split()[0] for out, _ in outs)
    assert states == ["cached", "cached", "done"] and all(out.split()[1] == "True" for out, _ in outs)
    assert "does not match" not in "".join(e for _, e in outs)


def test_a_killed_run_resumes_recomputing_only_unfinished_jobs(tmp_path):
    args = ("run", *GRID, "--cache", str(tmp_path / "cache"), "--results", str(tmp_path / "results"))
    proc = bench_process(*args, cwd=tmp_path)
    finished = 0
    for line in proc.stderr:  # kill it (SIGKILL: no cleanup) once two jobs have finished
        finished += "done in" in line
        if finished == 2:
            break
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    again = bench_cli(*args, cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert again.stderr.count("reused from cache") >= 2
    assert again.stderr.count("done in") == 10 - again.stderr.count("reused from cache")
    assert not list((tmp_path / "cache").glob("*/.tmp-*"))
    reference = bench_cli(
        "run", *GRID, "--cache", str(tmp_path / "fresh"), "--results", str(tmp_path / "ref"), cwd=tmp_path
    )
    assert reference.returncode == 0 and returns(tmp_path / "results") == returns(tmp_path / "ref")


CRASHING_VICTIM = """
from harness.core.registry import register_defense
from harness.defenses.ppo import PPODefense


class Crash(PPODefense):
    def train(self, ctx):
        raise RuntimeError("this defense cannot train")


register_defense("crash-test", f"{__name__}:Crash", "fails in training", source="submissions/crash")
"""


@pytest.mark.parametrize("executor", ["serial", "local"])
def test_a_failed_job_skips_its_dependents_and_the_others_finish(tmp_path, executor):
    write_plugin(tmp_path, "crash", CRASHING_VICTIM)
    extra = () if executor == "serial" else ("--workers", "2")
    proc = bench_cli(
        "run",
        "--defense",
        "crash-test,ppo",
        "--attacks",
        "random",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "2",
        "--no-progress",
        "--executor",
        executor,
        *extra,
        cwd=tmp_path,
    )
    assert proc.returncode == 1, proc.stderr
    assert "this defense cannot train" in proc.stderr and "1 failed, 2 skipped" in proc.stderr
    assert "fix and re-run to resume: train crash-test victim" in proc.stderr
    kinds = {(r[0]) for r in returns(tmp_path / "results")}
    assert len(kinds) == 2  # ppo's clean and random cells ran


KILLED_VICTIM = """
import os
import signal

from harness.core.registry import register_defense
from harness.defenses.ppo import PPODefense


class Killed(PPODefense):
    def train(self, ctx):
        os.kill(os.getpid(), signal.SIGKILL)  # as the out-of-memory killer ends a process


register_defense("killed-test", f"{__name__}:Killed", "its process is killed in training",
                 source="submissions/killed")
"""


@pytest.mark.parametrize("executor", ["local", "ray"])
def test_a_job_whose_worker_process_is_killed_fails_alone(tmp_path, executor):
    """A SIGKILLed worker (out of memory, a segfault) is its job's failure: the run goes on with a
    fresh worker, the job's dependents are skipped and the others finish, exit 1."""
    skip_without(executor)
    write_plugin(tmp_path, "killed", KILLED_VICTIM)
    proc = bench_cli(
        "run",
        "--defense",
        "killed-test,ppo,tdrt",
        "--attacks",
        "random",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "2",
        "--no-progress",
        "--executor",
        executor,
        "--workers",
        "2",
        cwd=tmp_path,
    )
    assert proc.returncode == 1, proc.stderr
    assert "1 failed, 2 skipped" in proc.stderr, proc.stderr
    expected = {
        "local": "WorkerDied: the job's worker process killed by SIGKILL",
        "ray": "WorkerCrashedError: The worker died unexpectedly",
    }[executor]  # Ray does not retry it
    assert f"FAILED: train killed-test victim on smoke/point-reach (seed 0): {expected}" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert len({r[0] for r in returns(tmp_path / "results")}) == 4  # ppo's and tdrt's clean and random cells


FULL_DISK_VICTIM = """
import errno
import time

from harness.core.registry import register_defense
from harness.defenses.ppo import PPODefense


class FullDisk(PPODefense):
    def train(self, ctx):
        raise OSError(errno.ENOSPC, "No space left on device", str(ctx.out_dir))


class Slow(PPODefense):
    def train(self, ctx):
        time.sleep(600)  # a long training, still running when the disk is found full
        return super().train(ctx)


register_defense("full-disk-test", f"{__name__}:FullDisk", "its disk is full", source="submissions/full")
register_defense("slow-test", f"{__name__}:Slow", "trains for ten minutes", source="submissions/full")
"""


@pytest.mark.timeout(300)  # waiting for the slow job would take 600 s
@pytest.mark.parametrize("executor", ["local", "ray"])
def test_a_full_disk_ends_a_run_at_once_stopping_the_jobs_still_running(tmp_path, executor):
    """Every later job would fail too, so the run stops with one line and does not wait for the
    other running job (a training that would take ten minutes), which resumes on the re-run."""
    skip_without(executor)
    write_plugin(tmp_path, "full", FULL_DISK_VICTIM)
    proc = bench_cli(
        "run",
        "--defense",
        "full-disk-test,slow-test",
        "--reference",
        "none",
        "--attacks",
        "",
        "--scenarios",
        "smoke/point-reach",
        "--budget",
        "smoke",
        "--episodes",
        "2",
        "--no-progress",
        "--executor",
        executor,
        "--workers",
        "2",
        "--zoo",
        "none",
        "--cache",
        str(tmp_path / "cache"),
        cwd=tmp_path,
    )
    assert proc.returncode == 2, proc.stderr
    assert "No space left on device" in proc.stderr.splitlines()[-1], proc.stderr
    assert "train slow-test victim on smoke/point-reach (seed 0) ... (started)" in proc.stderr
    assert not list((tmp_path / "cache").glob("**/manifest.json"))


def test_a_pool_worker_that_dies_fails_its_own_call_and_is_replaced():
    from harness.core import workers
    from harness.pipeline.backends.pool import WorkerPool

    pool = WorkerPool(2, workers.child_context())
    try:
        killed, other = pool.submit(signal.raise_signal, signal.SIGKILL), pool.submit(time.sleep, 0.5)
        done = {}
        while len(done) < 2:
            done.update({handle: (result, died) for handle, result, died in pool.wait([killed, other])})
        assert done[killed] == (None, "killed by SIGKILL (as the kernel's out-of-memory killer does)")
        assert done[other] == (None, None)  # the other worker's call finished
        exited, pid = pool.submit(os._exit, 3), pool.submit(os.getpid)  # two workers again
        done = {}
        while len(done) < 2:
            done.update({handle: (result, died) for handle, result, died in pool.wait([exited, pid])})
        assert done[exited] == (None, "exited with code 3") and isinstance(done[pid][0], int)
    finally:
        pool.close()


def test_the_progress_line_counts_jobs_and_estimates_what_is_left():
    from harness.pipeline.backends.base import progress_line

    status = {"a": "done", "b": "cached", "c": "failed", "d": "skipped"}
    line = progress_line(status, total=10, running=2, elapsed=75, ran=[30.0, 90.0], slots=2)
    assert (
        "2 of 10 done (1 in earlier runs) · 2 running · 2 failed · 4 left · 1m15s elapsed, ~3m00s left" in line
    )  # 60 s × 6 / 2
    assert "left" not in progress_line({"a": "done"}, 1, 0, 5, [5.0], 1).split("elapsed")[1]


def test_the_time_left_counts_down_the_expected_seconds_calibrated_by_the_jobs_run(monkeypatch):
    from harness.pipeline.backends import base
    from harness.pipeline.backends.base import TimeLeft, progress_line

    now = [0.0]
    monkeypatch.setattr(base.time, "perf_counter", lambda: now[0])
    clock = TimeLeft({"a": 100.0, "b": 100.0, "c": 300.0, "d": None})
    assert clock.seconds(slots=2) == 250.0  # (100 + 100 + 300) / 2; d has no measurement yet
    clock.started("a"), clock.started("b")
    now[0] = 40.0
    assert clock.seconds(slots=2) == 210.0  # a and b have had 40 s each
    clock.finished("a", 50.0)  # took half its expectation: the rest is expected to be quicker too
    ratio = (50 + TimeLeft.PRIOR_S) / (100 + TimeLeft.PRIOR_S)  # damped by the estimate's own weight
    assert clock.seconds(slots=2) == pytest.approx((100 * ratio - 40 + 300 * ratio) / 2)
    clock.finished("b", None)  # found cached after all
    clock.started("d")
    clock.finished("d", 30.0)  # no expectation: it does not calibrate, it stands in for the unmeasured
    assert clock.seconds(slots=1) == pytest.approx(300 * ratio)
    clock.finished("c", 400.0)
    assert clock.seconds(slots=1) is None
    hours = TimeLeft({"eval": 15.0, **{f"fit{i}": 420.0 for i in range(16)}})
    hours.started("eval"), hours.finished("eval", 29.0)  # one short job twice as slow as expected
    assert hours.seconds(slots=2) == pytest.approx(16 * 420 / 2, rel=0.03)  # not twice the hours
    status = {"a": "done", "b": "cached"}
    line = progress_line(status, total=4, running=1, elapsed=60, ran=[50.0], slots=2, left_s=190.0)
    assert line.endswith("1m00s elapsed, ~3m10s left")


def test_auto_runs_side_by_side_only_what_a_worker_can_make_and_is_worth_a_pool(tmp_path, monkeypatch):
    from harness.core import registry
    from harness.core.protocol import Protocol
    from harness.pipeline.run import resolve_auto
    from harness.pipeline.plan import RunRequest, plan
    from harness.pipeline.runners import JobContext

    ctx = JobContext(store_root=str(tmp_path / "cache"), results_dir=str(tmp_path / "results"), zoo=None)

    def jobs(budget, attacks=("random",), defenses=("ppo",), scenario="metaworld/window-close"):
        return plan(
            RunRequest(
                tuple((d, {}) for d in defenses), tuple((a, {}) for a in attacks), (scenario,), budget, (0,), Protocol()
            )
        )

    monkeypatch.setattr("os.cpu_count", lambda: 2)
    assert resolve_auto(jobs("quick"), ctx) == "local"  # minutes of work on two cores
    assert resolve_auto(jobs("quick", attacks=("random", "targeted-pgd")), ctx) == "local"  # a target policy too
    assert resolve_auto(jobs("smoke", scenario="smoke/point-reach"), ctx) == "serial"  # seconds: no pool
    monkeypatch.setattr(registry, "attack_registry", registry.attack_registry.copy())
    registry.register_attack("by-hand", "tests.test_threat:Crash", "registered in this process", "no-box", "none")
    assert resolve_auto(jobs("quick", attacks=("random", "by-hand")), ctx) == "serial"  # a worker could not make it
    monkeypatch.setattr("os.cpu_count", lambda: 1)
    assert resolve_auto(jobs("quick"), ctx) == "serial"


def test_long_steps_write_progress_lines_to_a_log_file(monkeypatch, capsys):
    """Not on a terminal (a log file, a cluster job), a training's progress is a line at most every
    BENCH_PROGRESS_EVERY_S seconds with its count, share, elapsed and estimated time left; a
    resumed training counts from where it stopped; --no-progress / BENCH_PROGRESS=0: nothing."""
    from harness.core import progress

    monkeypatch.delenv("BENCH_PROGRESS", raising=False)
    shown = progress.bar(1000, "fit sa-rl adversary", unit="step", initial=400)
    assert isinstance(shown, progress.LogProgress)  # pytest's stderr is not a terminal
    shown.every_s = 0
    shown.update(100)
    shown.set_postfix(disc_acc="0.97")
    shown.update(100)
    lines = capsys.readouterr().err.splitlines()
    assert lines[0].startswith("        fit sa-rl adversary: 500/1,000 steps (50%) · 0m00s elapsed · ~")
    assert lines[1].startswith("        fit sa-rl adversary: 600/1,000 steps (60%)") and lines[1].endswith(
        "disc_acc=0.97"
    )
    assert "left" in lines[1]
    assert not isinstance(progress.bar(10, "x", enabled=False), progress.LogProgress)
    monkeypatch.setenv("BENCH_PROGRESS", "0")
    quiet = progress.bar(10, "x")
    quiet.update(5)
    assert not isinstance(quiet, progress.LogProgress) and capsys.readouterr().err == ""


def test_a_run_likely_on_the_local_pool_says_so_before_it_is_planned(monkeypatch):
    """``bench run`` starts the local pool's server before it loads plugins and plans when the run
    will likely use the pool: explicit ``local``, or ``auto`` on several cores unless smoke."""
    from harness.pipeline.run import likely_local

    monkeypatch.setattr("os.cpu_count", lambda: 2)
    assert likely_local("local", None, "smoke") and likely_local("auto", None, "quick")
    assert likely_local("auto", 2, "smoke")  # several workers: auto is local
    assert not likely_local("auto", None, "smoke")  # seconds of work: serial
    assert not likely_local("serial", None, "quick") and not likely_local("ray", 2, "quick")
    monkeypatch.setattr("os.cpu_count", lambda: 1)
    assert not likely_local("auto", None, "quick") and likely_local("local", 2, "quick")


def test_the_local_pool_server_started_early_serves_the_pool_with_its_imports_done(tmp_path):
    """Started before this process imports torch, the server imports it itself (in parallel), and
    the pool's workers fork from it with torch loaded."""
    code = textwrap.dedent("""
        import sys
        from multiprocessing import forkserver
        from harness.core import workers
        from harness.pipeline.backends.local import POOL_PRELOAD, start_local_pool_server
        from harness.pipeline.backends.pool import WorkerPool

        def loaded():
            return "torch" in sys.modules

        if __name__ == "__main__":
            start_local_pool_server()
            assert forkserver._forkserver._forkserver_pid is not None  # running, this process went on
            assert "torch" not in sys.modules
            pool = WorkerPool(1, workers.child_context(*POOL_PRELOAD))
            [(_, result, _)] = pool.wait([pool.submit(loaded)])
            pool.close()
            print("worker has torch:", result)
    """)
    script = tmp_path / "early.py"
    script.write_text(code)
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "worker has torch: True" in proc.stdout
