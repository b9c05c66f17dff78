"""Resumable trainings (harness/sb3/checkpoint.py): snapshots leave an uninterrupted training
unchanged, and a job killed mid-training goes on from its snapshot."""

from __future__ import annotations

import json
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from harness.configs import load_budget
from harness.core import registry
from harness.core.protocol import Protocol
from harness.defenses.base import TrainContext
from harness.engine.curves import CurveRecorder
from harness.pipeline.store import ArtifactStore
from harness.sb3 import checkpoint as ckpt
from harness.sb3.build import make_train_venv, ppo_hyperparameters, ppo_kwargs

SCENARIO = "smoke/point-reach"


def _train(out: Path, checkpoint: Path | None) -> dict:
    scenario = registry.scenario_spec(SCENARIO)
    ctx = TrainContext(
        scenario, Protocol(), load_budget("smoke", scenario.family), 0, out, False, checkpoint=checkpoint
    )
    return registry.make_defense("ppo").train(ctx)


def _params(folder: Path) -> dict[str, th.Tensor]:
    from stable_baselines3 import PPO

    return PPO.load(folder / "model.zip", device="cpu").policy.state_dict()


def test_snapshots_leave_an_uninterrupted_training_unchanged(tmp_path, monkeypatch):
    monkeypatch.setattr(ckpt, "EVERY_S", 0.0)  # a snapshot after every update
    (tmp_path / "a").mkdir(), (tmp_path / "b").mkdir()
    plain = _train(tmp_path / "a", None)
    snap = tmp_path / "snap.pt"
    snapped = _train(tmp_path / "b", snap)
    a, b = _params(tmp_path / "a"), _params(tmp_path / "b")
    assert a.keys() == b.keys() and all(th.equal(a[k], b[k]) for k in a)
    assert plain["timesteps"] == snapped["timesteps"] and "resumed_at_steps" not in snapped
    state = pickle.loads(snap.read_bytes())  # the last snapshot: after the last-but-one update
    assert 0 < state["steps"] < snapped["timesteps"] and state["normalization"] is not None


class _StopAt(BaseCallback):
    """Ends ``learn`` early, as a killed process would (the snapshot is what survives)."""

    def __init__(self, steps: int):
        super().__init__()
        self.steps = steps

    def _on_step(self) -> bool:
        return self.num_timesteps < self.steps


def test_a_stopped_training_resumes_its_steps_normalisation_and_curve(tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    scenario = registry.scenario_spec(SCENARIO)
    hp = ppo_hyperparameters(scenario.family)
    curve = CurveRecorder(
        victim=None, env_ref=scenario.victim_env, access=None, epsilon=0.3, episodes=1, every=512, eval_seed=0
    )
    curve.points = [{"steps": 512, "wall_time_s": 1.0, "attack_reward": -3.0}]
    curve._next = 1024
    box = ckpt.Checkpoint(tmp_path / "snap.pt", every_s=0)

    def model():
        venv = VecNormalize(make_train_venv(scenario, hp["n_envs"], 0), gamma=hp["gamma"])
        return PPO(**ppo_kwargs(hp, venv, 0))

    first = model()
    out = box.learn(first, 4096, _StopAt(2000), curve)
    assert out == ckpt.Resumed([], 0.0)
    saved = pickle.loads((tmp_path / "snap.pt").read_bytes())
    assert saved["steps"] == 1536  # after the third update (3 rollouts of 4 envs × 128 steps)
    mean = first.get_vec_normalize_env().obs_rms.mean.copy()
    first.env.close()

    fresh = CurveRecorder(
        victim=None, env_ref=scenario.victim_env, access=None, epsilon=0.3, episodes=1, every=512, eval_seed=0
    )
    second = model()
    out = box.learn(second, 4096, None, fresh)
    assert out.at_steps == [1536] and out.wall_before_s > 0
    assert second.num_timesteps == 4096
    assert fresh.points == curve.points and fresh._next == 1024
    second.env.close()

    third = model()  # what a resume restores, before it trains on
    ckpt.restore_model(third, saved)
    assert np.array_equal(third.get_vec_normalize_env().obs_rms.mean, saved["normalization"]["obs_rms"].mean)
    assert not np.array_equal(saved["normalization"]["obs_rms"].mean, mean)  # 1536 steps, not 2000
    assert third.num_timesteps == 1536
    third.env.close()


def _children(pid: int) -> list[int]:
    """The live processes whose parent is ``pid`` (from /proc)."""
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            kids.append(int(stat.parent.name))
    return kids


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_a_killed_run_stops_its_workers_and_resumes_their_training(tmp_path):
    """A real ``bench run`` on the local executor, its own process killed with SIGKILL mid-training:
    the pool worker that was training stops too (it used to train on and then idle forever), and
    the same command goes on from the snapshot, says so, and records where it resumed."""
    cache, results = tmp_path / "cache", tmp_path / "results"
    cmd = [
        sys.executable,
        "-m",
        "harness.cli",
        "run",
        "--defense",
        "ppo",
        "--attacks",
        "",
        "--suite",
        "smoke",
        "--budget",
        "quick",
        "--executor",
        "local",
        "--workers",
        "2",
        "--no-progress",
        "--cache",
        str(cache),
        "--results",
        str(results),
    ]
    env = {**os.environ, "BENCH_CHECKPOINT_EVERY_S": "0"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while not list(cache.glob("*/.ckpt-*.pt")) and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        assert proc.poll() is None, "the training finished before a snapshot was written"
        workers = _children(proc.pid)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    assert workers
    deadline = time.monotonic() + 30
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(w) for w in workers), "a pool worker outlived the killed run"
    snapshots = list(cache.glob("*/.ckpt-*.pt"))
    assert len(snapshots) == 1
    key = snapshots[0].name[len(".ckpt-") : -len(".pt")]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "resumed from a snapshot at step" in done.stdout + done.stderr
    store = ArtifactStore(cache)
    result = store.manifest(key)["result"]
    assert result["resumed_at_steps"] and result["timesteps"] >= 30000
    assert not store.checkpoint_path(key).exists()  # committed: the snapshot is gone
    assert json.loads(next((results / "records").rglob("*.json")).read_text())


class _Interrupted(Exception):
    pass


def _stop_after_first_snapshot(bench, monkeypatch, tmp_path, module, args):
    """Run ``bench *args`` with ``module``'s snapshots raising right after the first is written
    (as a killed process would stop there); return that snapshot's path and content."""

    class StopAfterOne(ckpt.Checkpoint):
        def write(self, *args, **kwargs):
            super().write(*args, **kwargs)
            raise _Interrupted

    monkeypatch.setattr(ckpt, "EVERY_S", 0.0)
    monkeypatch.setattr(module, "Checkpoint", StopAfterOne)
    rc, out, err = bench(*args)
    assert rc != 0 and "FAILED" in out + err
    snapshots = list((tmp_path / "cache").glob("*/.ckpt-*.pt"))
    assert len(snapshots) == 1
    return snapshots[0], pickle.loads(snapshots[0].read_bytes())


def _resume(bench, monkeypatch, tmp_path, module, args, snapshot, state):
    """Run the same command with snapshots as usual: it resumes from ``state``, says so, records
    where, and removes the snapshot once the artifact is committed.  Returns (store, key, result)."""
    monkeypatch.setattr(module, "Checkpoint", ckpt.Checkpoint)
    rc, out, err = bench(*args)
    assert rc == 0, out + err
    assert "resumed from a snapshot at step" in out + err
    key = snapshot.name[len(".ckpt-") : -len(".pt")]
    store = ArtifactStore(tmp_path / "cache")
    result = store.manifest(key)["result"]
    assert result["resumed_at_steps"] == [state["steps"]] and not snapshot.exists()
    return store, key, result


@pytest.mark.parametrize("attack", ["bia-ilfd", "sa-rl"])
def test_an_interrupted_fit_resumes_from_its_snapshot(attack, bench, monkeypatch, tmp_path):
    """A learned attack's fit stopped after its first snapshot goes on from there: BIA from its
    round with its discriminator and accuracy history, SA-RL from its PPO update; both keep the
    curve recorded before the stop."""
    from harness.attacks import bia, learned

    module = bia if attack.startswith("bia") else learned

    args = (
        "run",
        "--defense",
        "ppo",
        "--attacks",
        attack,
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "2",
        "--executor",
        "serial",
        "--no-progress",
    )
    snapshot, state = _stop_after_first_snapshot(bench, monkeypatch, tmp_path, module, args)
    assert state["steps"] > 0 and state["curve"]["points"]
    if attack.startswith("bia"):
        assert state["round"] == 1 and len(state["accuracy"]) == 1

    store, key, result = _resume(bench, monkeypatch, tmp_path, module, args, snapshot, state)
    curve = json.loads((store.path(key) / "curve.json").read_text())
    assert curve["points"][: len(state["curve"]["points"])] == state["curve"]["points"]
    assert curve["points"][-1]["steps"] == result["timesteps"]
    if attack.startswith("bia"):
        assert len(result["disc_accuracy"]) == result["rounds"] and result["disc_accuracy"][0] == state["accuracy"][0]


@pytest.mark.parametrize("defense", ["atla-ppo", "wocar-ppo"])
def test_an_interrupted_victim_training_resumes_with_its_own_state(defense, bench, monkeypatch, tmp_path):
    """ATLA's alternating training resumes at its iteration with both policies; WocaR's PPO
    resumes with the critics SB3's save leaves out (``checkpoint_state``)."""
    from harness.defenses import atla, ppo

    module = atla if defense == "atla-ppo" else ppo

    args = (
        "run",
        "--defense",
        defense,
        "--reference",
        "none",
        "--attacks",
        "",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "2",
        "--executor",
        "serial",
        "--no-progress",
    )
    snapshot, state = _stop_after_first_snapshot(bench, monkeypatch, tmp_path, module, args)
    if defense == "atla-ppo":
        assert state["iteration"] == 1 and len(state["history"]) == 1
    else:
        assert set(state["algorithm_state"]["critics"]) >= {"q", "q_worst"} and state["algorithm_state"]["history"]

    store, key, result = _resume(bench, monkeypatch, tmp_path, module, args, snapshot, state)
    if defense == "atla-ppo":
        history = json.loads((store.path(key) / "atla_history.json").read_text())
        assert history[0] == state["history"][0] and len(history) == result["iterations"]
    else:
        history = json.loads((store.path(key) / "worst_case_history.json").read_text())
        assert history[0] == state["algorithm_state"]["history"][0]


def _start_until_snapshot(run: list[str], tmp_path: Path, env: dict[str, str], sigint) -> subprocess.Popen:
    """Start ``run`` with SIGINT set to ``sigint`` (SIG_DFL: a terminal's foreground job; SIG_IGN:
    a script's ``&`` job) and return it once its training has written a snapshot to the cache."""
    proc = subprocess.Popen(
        run,
        cwd=tmp_path,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, sigint),
    )
    deadline = time.monotonic() + 300
    while not list((tmp_path / "cache").glob("*/.ckpt-*.pt")):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.1)
    return proc


def test_ctrl_c_keeps_the_snapshot_that_the_dry_run_then_prices(tmp_path):
    """A user's Ctrl-C in a training (SIGINT to the real command): one line, exit 130, no
    traceback; the snapshot stays, and the dry run prices the training from it (nothing else of
    the smoke family is measured in a fresh cache); the same command then resumes from it."""
    run = [sys.executable, "-m", "harness.cli", "run", "--defense", "ppo", "--reference", "none", "--attacks", ""]
    run += ["--suite", "smoke", "--budget", "smoke", "--episodes", "2", "--executor", "serial", "--no-progress"]
    run += ["--cache", str(tmp_path / "cache"), "--results", str(tmp_path / "results")]
    env = {**os.environ, "BENCH_CHECKPOINT_EVERY_S": "0", "BENCH_PROGRESS": "0"}
    # SIGINT as a terminal delivers it, even where this test runs under a SIGINT-ignoring parent
    proc = _start_until_snapshot(run, tmp_path, env, sigint=signal.SIG_DFL)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "Traceback" not in err, err
    (line,) = [x for x in err.splitlines() if x.startswith("bench: interrupted")]
    assert "snapshot" in line and "re-run the command" in line
    assert len(list((tmp_path / "cache").glob("*/.ckpt-*.pt"))) == 1

    dry = subprocess.run([*run, "--dry-run"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert dry.returncode == 0, dry.stderr
    priced = next(x for x in dry.stdout.splitlines() if x.strip().startswith("train_victim"))
    assert "CPU-" in priced and "train_victim ppo smoke" not in dry.stdout

    again = subprocess.run(run, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and "resumed from a snapshot at step" in again.stdout + again.stderr


def _descendants(pid: int) -> set[int]:
    """The live processes below ``pid``, from /proc."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # it ended while we read
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    found, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.add(child)
            todo.append(child)
    return found


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_sigterm_stops_a_background_run_as_ctrl_c_does(tmp_path):
    """A run started in the background by a script ignores SIGINT (the shell masks it for `&`
    jobs), so `kill PID` (SIGTERM) is how a user stops it: one line, exit 143, no traceback, the
    snapshot kept, and the local executor's workers ended with it, not left training."""
    run = [sys.executable, "-m", "harness.cli", "run", "--defense", "ppo", "--reference", "none", "--attacks", ""]
    # the quick budget's 30k smoke steps outlast the pool's grace before it stops its workers
    run += ["--suite", "smoke", "--budget", "quick", "--episodes", "2", "--executor", "local", "--workers", "1"]
    run += ["--no-progress", "--cache", str(tmp_path / "cache"), "--results", str(tmp_path / "results")]
    env = {**os.environ, "BENCH_CHECKPOINT_EVERY_S": "0", "BENCH_PROGRESS": "0"}
    proc = _start_until_snapshot(run, tmp_path, env, sigint=signal.SIG_IGN)
    workers = _descendants(proc.pid)
    assert workers
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM and "Traceback" not in err, err
    (line,) = [x for x in err.splitlines() if x.startswith("bench: terminated")]
    assert "snapshot" in line and "re-run the command" in line
    assert len(list((tmp_path / "cache").glob("*/.ckpt-*.pt"))) == 1
    deadline = time.monotonic() + 10
    while any(_alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [p for p in workers if _alive(p)]
