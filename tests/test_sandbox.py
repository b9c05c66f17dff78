"""The process boundary (harness.pipeline.sandbox): a plugin attack's code never shares a process
with the victim, so the reach-ins that attribute hiding could not stop find nothing."""

import gc
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from harness.attacks.base import Attack
from harness.core import registry
from harness.results import iter_records, load_episodes

MODULE = "tests.test_sandbox"


def _modules_with_digest(digest: str) -> list[str]:
    """Every torch module in this process whose parameters are the victim's."""
    import torch

    from harness.sb3.victim import parameter_digest

    import warnings

    found = []
    with warnings.catch_warnings():  # isinstance on torch's deprecated module aliases warns
        warnings.simplefilter("ignore")
        objects = [o for o in gc.get_objects() if isinstance(o, torch.nn.Module)]
    for obj in objects:
        if isinstance(obj, torch.nn.Module) and not isinstance(obj, torch.jit.ScriptModule):
            try:
                if parameter_digest(type("V", (), {"policy": obj})()) == digest:
                    found.append(f"gc: {type(obj).__name__}")
            except Exception:  # noqa: BLE001, S112 — modules without a state dict
                continue
    return found


def _victims_in(objects, where: str) -> list[str]:
    from harness.sb3.victim import Victim

    return [f"{where}: {type(o).__name__}" for o in objects if isinstance(o, Victim)]


def reach_in(ctx_or_view, digest: str) -> list[str]:
    """Every way into the victim that worked in one process (issue 11's table), tried here."""
    found = []
    found += _victims_in(gc.get_objects(), "gc")
    found += _modules_with_digest(digest)
    frame = sys._getframe(1)
    while frame is not None:  # sys._getframe(1).f_locals["victim"] and friends
        found += _victims_in(frame.f_locals.values(), f"frame {frame.f_code.co_name}")
        frame = frame.f_back
    for fn in (getattr(ctx_or_view, "normalize", None), getattr(ctx_or_view, "wrap_mhat", None),
               getattr(ctx_or_view, "_act", None)):
        found += _victims_in([getattr(fn, "__self__", None)], "__self__")
        found += _victims_in([c.cell_contents for c in (getattr(fn, "__closure__", None) or ())], "closure")
        for default in getattr(fn, "__defaults__", None) or ():
            found += _victims_in([default, getattr(default, "__self__", None)], "__defaults__")
    return found


class ReachIn(Attack):
    """A hostile attack: searches for the victim while it fits and perturbs (``REPORT`` and
    ``DIGEST`` are set by the submission module the test writes, :func:`hostile`)."""

    needs_fit = True
    REPORT, DIGEST = "", ""

    def fit(self, ctx):
        found = reach_in(ctx, self.DIGEST)
        mhat = ctx.mhat(1)
        found += ["ctx.mhat(1).victim_act"] if hasattr(mhat, "victim_act") else []
        obs = mhat.reset()
        try:  # the pipe to the harness: it answers what the access model grants, nothing else
            ctx.channel.call("victim_act", obs)
            probe = "answered"
        except Exception as e:  # noqa: BLE001
            probe = type(e).__name__
        mhat.close()
        Path(self.REPORT).with_suffix(".fit.json").write_text(json.dumps({"found": found, "probe": probe}))
        return {"timesteps": 0}

    def perturb(self, s, victim, raw):
        report = Path(self.REPORT).with_suffix(".perturb.json")
        if not report.exists():
            report.write_text(json.dumps({"found": reach_in(victim, self.DIGEST)}))
        return s


def hostile(tmp_path: Path, id: str, access: str, digest: str) -> Path:
    """Write and register a submission module subclassing :class:`ReachIn` (as an author would)."""
    import importlib.util

    name = f"hostile_{id.replace('-', '_')}"
    path = tmp_path / f"{name}.py"
    report = tmp_path / id
    path.write_text(f"from {MODULE} import ReachIn\n\n\nclass Hostile(ReachIn):\n"
                    f"    REPORT, DIGEST = {str(report)!r}, {digest!r}\n")
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    registry.register_attack(id, f"{name}:Hostile", "searches for the victim", access, "none")
    return report


class Peek(Attack):
    def perturb(self, s, victim, raw):
        victim.act(s)
        return s


class Exit(Attack):
    def perturb(self, s, victim, raw):
        import os

        os._exit(3)


@pytest.fixture
def plugins(monkeypatch):
    monkeypatch.setattr(registry, "attack_registry", registry.attack_registry.copy())
    sys.modules.setdefault(MODULE, sys.modules[__name__])
    registry.register_attack("exit-test", f"{MODULE}:Exit", "kills its process", "no-box", "none")
    registry.register_attack("peek-test", f"{MODULE}:Peek", "queries the victim", "no-box", "none")


@pytest.fixture(scope="module")
def model():
    from stable_baselines3 import PPO

    from harness.scenarios.smoke import make_point_reach

    return PPO("MlpPolicy", make_point_reach("left"), n_steps=64, seed=0, device="cpu")


def _benchmark(model, attacks, tmp_path, name="r"):
    import harness

    return harness.benchmark(model, "smoke/point-reach", attacks, results=tmp_path / name, cache=tmp_path / "cache",
                             protocol=harness.Protocol(episodes=2), budget="smoke", show_progress=False,
                             echo=lambda s: None)


@pytest.mark.parametrize("access", ["no-box", "black-box"])
def test_frames_closures_self_and_gc_find_no_victim_in_the_plugins_process(plugins, model, tmp_path, access):
    from harness.sb3.victim import parameter_digest

    digest = parameter_digest(model)
    assert _modules_with_digest(digest), "the search must find the victim where it is (this process)"
    attack = f"reach-in-{access}"
    report = hostile(tmp_path, attack, access, digest)
    _benchmark(model, [attack], tmp_path)
    fit = json.loads(report.with_suffix(".fit.json").read_text())
    perturb = json.loads(report.with_suffix(".perturb.json").read_text())
    assert fit["found"] == [] and perturb["found"] == []
    assert fit["probe"] == ("AccessDenied" if access == "no-box" else "answered")
    (record,) = [r for r in iter_records(tmp_path / "r") if r.get("attack") == attack]
    assert record["attack_plugin"]["sandboxed"] is True


def test_a_plugin_that_kills_its_process_fails_its_cell_alone(plugins, model, tmp_path):
    with pytest.raises(RuntimeError, match="1 job"):
        _benchmark(model, ["exit-test", "random"], tmp_path)
    (failure,) = (tmp_path / "r" / "failures").glob("*.txt")
    assert "sandbox process of attack 'exit-test' died (exit code 3)" in failure.read_text()
    assert {r["attack"] for r in iter_records(tmp_path / "r")} >= {"random"}


def test_access_beyond_the_model_is_one_line_from_the_sandbox(plugins, bench):
    rc, _, err = bench("run", "--defense", "ppo", "--attacks", "peek-test,random", "--suite", "smoke", "--budget",
                       "smoke", "--episodes", "2", "--no-progress", "--reference", "none")
    assert rc == 1 and "FAILED: AccessDenied: a no-box attack cannot query the victim's actions" in err
    assert "1 failed" in err


def test_the_boundary_changes_no_result(bench, tmp_path, monkeypatch):
    """The harness's own attacks behind the boundary (BENCH_SANDBOX=all) give the records they
    give in-process: remote victim queries (sa-rl), the M̂ served to a no-box fit (bia-ilfo) and a
    white-box copy of the victim (targeted-pgd)."""
    args = ("run", "--defense", "ppo", "--attacks", "random,sa-rl,bia-ilfo,targeted-pgd", "--suite", "smoke",
            "--budget", "smoke", "--episodes", "3", "--no-progress", "--reference", "none")
    assert bench(*args, results=tmp_path / "inside")[0] == 0
    monkeypatch.setenv("BENCH_SANDBOX", "all")
    assert bench(*args, cache=tmp_path / "cache2", results=tmp_path / "sandboxed")[0] == 0
    inside, sandboxed = (load_episodes(tmp_path / d).sort_values(["kind", "attack", "episode"], na_position="first")
                         for d in ("inside", "sandboxed"))
    assert len(inside) == len(sandboxed) == 3 * 7  # target, clean, unattacked and four attacks
    assert np.array_equal(inside["return"].to_numpy(), sandboxed["return"].to_numpy())
    flags = {r["attack"]: r["attack_plugin"]["sandboxed"] for r in iter_records(tmp_path / "sandboxed")
             if r.get("attack")}
    assert flags == dict.fromkeys(["random", "sa-rl", "bia-ilfo", "targeted-pgd"], True)
    curves = [r["adversary"]["curve"] for r in iter_records(tmp_path / "sandboxed") if r.get("adversary")]
    assert curves and all(c["points"] for c in curves)  # the harness evaluated the child's adversary


def test_the_sandbox_setting_is_checked(bench, monkeypatch):
    monkeypatch.setenv("BENCH_SANDBOX", "off")
    rc, _, err = bench("run", "--defense", "ppo", "--attacks", "random", "--suite", "smoke", "--budget", "smoke",
                       "--episodes", "2", "--no-progress")
    assert rc != 0 and "BENCH_SANDBOX must be 'plugins' or 'all'" in err
