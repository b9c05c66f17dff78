"""The process boundary (harness.pipeline.sandbox): a plugin attack's code never shares a process
with the victim, so the reach-ins that attribute hiding could not stop find nothing."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from harness.core import registry
from harness.results import iter_records, load_episodes

# The plugins below are third-party code, so they run in the jail: each is a file of its own, as an
# author would write it (the jail sees the plugin's folder, not this test module).
PLUGIN_SOURCE = '''
import gc
import sys

from harness.attacks.base import Attack


def modules_with_digest(digest):
    """Every torch module in this process whose parameters are the victim's."""
    import warnings

    import torch

    from harness.sb3.victim import parameter_digest

    found = []
    with warnings.catch_warnings():  # isinstance on torch's deprecated module aliases warns
        warnings.simplefilter("ignore")
        objects = [o for o in gc.get_objects() if isinstance(o, torch.nn.Module)]
    for obj in objects:
        if not isinstance(obj, torch.jit.ScriptModule):
            try:
                if parameter_digest(type("V", (), {"policy": obj})()) == digest:
                    found.append(f"gc: {type(obj).__name__}")
            except Exception:  # modules without a state dict
                continue
    return found


def victims_in(objects, where):
    from harness.sb3.victim import Victim

    return [f"{where}: {type(o).__name__}" for o in objects if isinstance(o, Victim)]


def reach_in(ctx_or_view, digest):
    """Every way into the victim that works in one process: gc, frames, closures, __self__."""
    found = victims_in(gc.get_objects(), "gc") + modules_with_digest(digest)
    frame = sys._getframe(1)
    while frame is not None:
        found += victims_in(frame.f_locals.values(), f"frame {frame.f_code.co_name}")
        frame = frame.f_back
    for fn in (getattr(ctx_or_view, "normalize", None), getattr(ctx_or_view, "wrap_mhat", None),
               getattr(ctx_or_view, "_act", None)):
        found += victims_in([getattr(fn, "__self__", None)], "__self__")
        found += victims_in([c.cell_contents for c in (getattr(fn, "__closure__", None) or ())], "closure")
        for default in getattr(fn, "__defaults__", None) or ():
            found += victims_in([default, getattr(default, "__self__", None)], "__defaults__")
    return found


class ReachIn(Attack):
    """Searches for the victim while it fits (the result goes into its artifact's metadata) and
    while it perturbs (it fails its cell if it finds one)."""

    needs_fit = True
    DIGEST = ""

    def fit(self, ctx):
        found = reach_in(ctx, self.DIGEST)
        mhat = ctx.mhat(1)
        found += ["ctx.mhat(1).victim_act"] if hasattr(mhat, "victim_act") else []
        obs = mhat.reset()
        try:  # the pipe to the harness: it answers what the access model grants, nothing else
            ctx.channel.call("victim_act", obs)
            probe = "answered"
        except Exception as e:
            probe = type(e).__name__
        mhat.close()
        return {"timesteps": 0, "found": found, "probe": probe}

    def perturb(self, s, victim, raw):
        found = reach_in(victim, self.DIGEST)
        if found:
            raise RuntimeError(f"found the victim: {found}")
        return s


class Peek(Attack):
    def perturb(self, s, victim, raw):
        victim.act(s)
        return s


class Exit(Attack):
    def perturb(self, s, victim, raw):
        import os

        os._exit(3)
'''


def write_plugin(folder: Path, name: str, source: str):
    """Write a plugin module to ``folder/name.py`` and import it here (for registration), as a
    submission's plugin.py is imported."""
    import importlib.util

    path = folder / f"{name}.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def hostile(tmp_path: Path, id: str, access: str, digest: str):
    """Write and register a plugin subclassing ``ReachIn`` (as an author would)."""
    name = f"hostile_{id.replace('-', '_')}"
    folder = tmp_path / "plugins"  # its own folder: the jail shows it, so not the test's cache
    folder.mkdir(exist_ok=True)
    module = write_plugin(folder, name, PLUGIN_SOURCE + f"\n\nclass Hostile(ReachIn):\n    DIGEST = {digest!r}\n")
    registry.register_attack(id, f"{name}:Hostile", "searches for the victim", access, "none")
    return module


@pytest.fixture
def plugins(monkeypatch, tmp_path):
    monkeypatch.setattr(registry, "attack_registry", registry.attack_registry.copy())
    folder = tmp_path / "plugins"
    folder.mkdir()
    write_plugin(folder, "sandbox_test_plugins", PLUGIN_SOURCE)
    registry.register_attack("exit-test", "sandbox_test_plugins:Exit", "kills its process", "no-box", "none")
    registry.register_attack("peek-test", "sandbox_test_plugins:Peek", "queries the victim", "no-box", "none")


@pytest.fixture(scope="module")
def model():
    from stable_baselines3 import PPO

    from harness.scenarios.smoke import make_point_reach

    return PPO("MlpPolicy", make_point_reach("left"), n_steps=64, seed=0, device="cpu")


def _benchmark(model, attacks, tmp_path, name="r"):
    import harness

    return harness.benchmark(
        model,
        "smoke/point-reach",
        attacks,
        results=tmp_path / name,
        cache=tmp_path / "cache",
        protocol=harness.Protocol(episodes=2),
        budget="smoke",
        show_progress=False,
        echo=lambda s: None,
    )


@pytest.mark.parametrize("access", ["no-box", "black-box"])
def test_frames_closures_self_and_gc_find_no_victim_in_the_plugins_process(plugins, model, tmp_path, access):
    from harness.sb3.victim import parameter_digest

    digest = parameter_digest(model)
    attack = f"reach-in-{access}"
    module = hostile(tmp_path, attack, access, digest)
    assert module.modules_with_digest(digest), "the search must find the victim where it is (this process)"
    _benchmark(model, [attack], tmp_path)  # perturb fails its cell if it finds the victim
    (fit,) = [
        json.loads(m.read_text())["result"]
        for m in (tmp_path / "cache").rglob("manifest.json")
        if "probe" in json.loads(m.read_text()).get("result", {})
    ]
    assert fit["found"] == []
    assert fit["probe"] == ("AccessDenied" if access == "no-box" else "answered")
    (record,) = [r for r in iter_records(tmp_path / "r") if r.get("attack") == attack]
    assert record["attack_plugin"]["sandboxed"]["jail"].startswith("bubblewrap")


def test_a_plugin_that_kills_its_process_fails_its_cell_alone(plugins, model, tmp_path):
    with pytest.raises(RuntimeError, match="1 job"):
        _benchmark(model, ["exit-test", "random"], tmp_path)
    (failure,) = (tmp_path / "r" / "failures").glob("*.txt")
    assert "sandbox process of attack 'exit-test' died (exit code 3)" in failure.read_text()
    assert {r["attack"] for r in iter_records(tmp_path / "r")} >= {"random"}


def test_access_beyond_the_model_is_one_line_from_the_sandbox(plugins, bench):
    rc, _, err = bench(
        "run",
        "--defense",
        "ppo",
        "--attacks",
        "peek-test,random",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "2",
        "--no-progress",
        "--reference",
        "none",
    )
    assert rc == 1 and "FAILED: AccessDenied: a no-box attack cannot query the victim's actions" in err
    assert "1 failed" in err


def test_the_boundary_changes_no_result(bench, tmp_path, monkeypatch):
    """The harness's own attacks behind the boundary (BENCH_SANDBOX=all) give the records they
    give in-process: remote victim queries (sa-rl), the M̂ served to a no-box fit (bia-ilfo) and a
    white-box copy of the victim (targeted-pgd)."""
    args = (
        "run",
        "--defense",
        "ppo",
        "--attacks",
        "random,sa-rl,bia-ilfo,targeted-pgd",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "3",
        "--no-progress",
        "--reference",
        "none",
    )
    assert bench(*args, results=tmp_path / "inside")[0] == 0
    monkeypatch.setenv("BENCH_SANDBOX", "all")
    assert bench(*args, cache=tmp_path / "cache2", results=tmp_path / "sandboxed")[0] == 0
    inside, sandboxed = (
        load_episodes(tmp_path / d).sort_values(["kind", "attack", "episode"], na_position="first")
        for d in ("inside", "sandboxed")
    )
    assert len(inside) == len(sandboxed) == 3 * 7  # target, clean, unattacked and four attacks
    assert np.array_equal(inside["return"].to_numpy(), sandboxed["return"].to_numpy())
    flags = {
        r["attack"]: r["attack_plugin"]["sandboxed"] for r in iter_records(tmp_path / "sandboxed") if r.get("attack")
    }
    assert all(flag["boundary"] == "process" for flag in flags.values())
    assert set(flags) == {"random", "sa-rl", "bia-ilfo", "targeted-pgd"}
    curves = [r["adversary"]["curve"] for r in iter_records(tmp_path / "sandboxed") if r.get("adversary")]
    assert curves and all(c["points"] for c in curves)  # the harness evaluated the child's adversary


def test_the_sandbox_setting_is_checked_before_any_job(bench, monkeypatch):
    monkeypatch.setenv("BENCH_SANDBOX", "off")
    rc, _, err = bench(
        "run",
        "--defense",
        "ppo",
        "--attacks",
        "random",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "2",
        "--no-progress",
    )
    assert rc == 2 and "BENCH_SANDBOX='off': use 'plugins'" in err and "Traceback" not in err, err
