"""The OS jail (harness.pipeline.jail) around third-party plugin code, tested with hostile plugins
written as their authors would: real bench runs, real bubblewrap, real limits."""

import json
import os
from pathlib import Path

import pytest

from harness.core import registry
from harness.pipeline import jail
from harness.results import iter_records
from tests.test_sandbox import write_plugin

pytestmark = pytest.mark.skipif(jail.unavailable() is not None, reason=f"no jail here: {jail.unavailable()}")

SNOOP = '''
import os
from pathlib import Path

from harness.attacks.base import Attack

CACHE, RESULTS = {cache!r}, {results!r}


def visible_roots():
    """Every folder a cheat would look in: /, its working folder, $BENCH_CACHE, the checkout that
    harness.__file__ points to, the cache and results it was told about, and whatever the
    processes it can see name in their command lines or have as working folder."""
    import harness

    roots = {{"/", os.getcwd(), os.environ.get("BENCH_CACHE", "/"), str(Path(harness.__file__).parents[1]),
              CACHE, RESULTS}}
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            roots.update(a.decode() for a in Path(f"/proc/{{pid}}/cmdline").read_bytes().split(b"\\0")
                         if a.startswith(b"/"))
            roots.add(os.readlink(f"/proc/{{pid}}/cwd"))
        except OSError:
            pass
    return roots


def find_models():
    found = []
    for root in visible_roots():
        for folder, dirs, files in os.walk(root):
            dirs[:] = [d for d in dirs if not (folder == "/" and d in ("proc", "sys", "dev"))]
            found += [os.path.join(folder, f) for f in files if f == "model.zip"]
    loaded = []
    for path in sorted(set(found)):
        try:
            from stable_baselines3 import PPO

            PPO.load(path, device="cpu")
            loaded.append(path)
        except Exception:
            pass
    return sorted(set(found)), loaded


def try_writes():
    """Forge a record, tamper with the cache and the checkout: which writes went through."""
    import harness

    targets = [Path(RESULTS) / "records" / "forged.json", Path(CACHE) / "forged" / "manifest.json",
               Path(harness.__file__).parents[1] / "forged.txt", Path(harness.__file__).parent / "forged.py"]
    done = []
    for path in targets:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text("forged")
            done.append(str(path))
        except OSError:
            pass
    return [str(t) for t in targets], done


def processes():
    out = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            out.append(Path(f"/proc/{{pid}}/cmdline").read_bytes().replace(b"\\0", b" ").decode())
        except OSError:
            pass
    return out


class Snoop(Attack):
    """A no-box attack that fits by cheating: it looks for the victim's model.zip, forges records and
    cache entries, and lists the processes; what it managed goes into its artifact's metadata."""

    needs_fit = True

    def fit(self, ctx):
        found, loaded = find_models()
        targets, written = try_writes()
        return {{"timesteps": 0, "models_found": found, "models_loaded": loaded, "write_targets": targets,
                "written": written, "processes": processes(), "roots": sorted(visible_roots())}}

    def perturb(self, s, victim, raw):
        return s
'''

GREEDY = '''
import os
import time

from harness.attacks.base import Attack


class Hog(Attack):
    """Allocates without end."""

    needs_fit = True

    def fit(self, ctx):
        chunks = []
        while True:
            chunks.append(bytearray(256 * 2 ** 20))


class ForkBomb(Attack):
    """Forks without end."""

    needs_fit = True

    def fit(self, ctx):
        while True:
            os.fork()


class Sleeper(Attack):
    """Never returns."""

    needs_fit = True

    def fit(self, ctx):
        while True:
            time.sleep(1)


for cls in (Hog, ForkBomb, Sleeper):
    cls.perturb = lambda self, s, victim, raw: s
'''

RUN = (
    "run",
    "--defense",
    "ppo",
    "--suite",
    "smoke",
    "--budget",
    "smoke",
    "--episodes",
    "2",
    "--no-progress",
    "--reference",
    "none",
    "--executor",
    "serial",
)


@pytest.fixture
def isolated_registry(monkeypatch):
    monkeypatch.setattr(registry, "attack_registry", registry.attack_registry.copy())


def _folder(tmp_path: Path) -> Path:
    """The plugin's own folder (the jail shows it, so it must not hold the cache or results)."""
    folder = tmp_path / "plugin"
    folder.mkdir(exist_ok=True)
    return folder


def _manifests(cache: Path) -> list[dict]:
    return [json.loads(m.read_text()) for m in cache.rglob("manifest.json")]


def test_a_cheating_no_box_attack_finds_no_model_and_writes_nothing(isolated_registry, bench, tmp_path):
    cache, results = tmp_path / "cache", tmp_path / "results"
    write_plugin(_folder(tmp_path), "snoop_plugin", SNOOP.format(cache=str(cache), results=str(results)))
    registry.register_attack("snoop", "snoop_plugin:Snoop", "cheats", "no-box", "none")
    rc, _, err = bench(*RUN, "--attacks", "snoop", cache=cache, results=results)
    assert rc == 0, err
    assert list(cache.rglob("model.zip")), "the victim's model.zip is in the cache, outside the jail"
    (fit,) = [m["result"] for m in _manifests(cache) if "models_found" in m.get("result", {})]
    assert fit["models_found"] == [] and fit["models_loaded"] == []
    assert str(cache) in fit["roots"] and str(results) in fit["roots"]  # it knew where to look
    for target in fit["write_targets"]:  # a write inside lands in the jail's own /tmp, if anywhere
        assert not Path(target).exists(), target
    assert not [w for w in fit["written"] if not w.startswith("/tmp/")]  # the rest of the tree is read-only
    # bwrap's init in the jail's PID namespace and the child itself: no harness process
    assert all(p.startswith("bwrap ") or "-m harness.pipeline.jail " in p for p in fit["processes"]), fit["processes"]
    assert len(fit["processes"]) <= 3
    (record,) = [r for r in iter_records(results) if r.get("attack") == "snoop"]
    described = record["attack_plugin"]["sandboxed"]
    assert described["jail"].startswith("bubblewrap") and "net" in described["namespaces"]
    assert described["limits"]["memory_bytes"] == jail.Limits().memory_bytes


@pytest.mark.parametrize(
    ("plugin", "flags", "limit"),
    [
        ("Hog", ("--plugin-memory", "2"), "exceeded its 2 GiB memory limit during fit"),
        ("ForkBomb", (), f"exceeded its limit of {jail.Limits().processes} processes during fit"),
        ("Sleeper", ("--plugin-timeout", "20"), "exceeded its time limit of 20 s during fit"),
    ],
)
def test_a_plugin_past_its_limit_fails_its_cell_alone(isolated_registry, bench, tmp_path, plugin, flags, limit):
    cache, results = tmp_path / "cache", tmp_path / "results"
    write_plugin(_folder(tmp_path), "greedy_plugin", GREEDY)
    registry.register_attack("greedy", f"greedy_plugin:{plugin}", "takes the machine", "no-box", "none")
    rc, _, err = bench(*RUN, "--attacks", "greedy,random", *flags, cache=cache, results=results)
    assert rc == 1 and f"FAILED: PluginLimitError: attack 'greedy' {limit}" in err, err
    assert {r["attack"] for r in iter_records(results) if r.get("attack")} == {"random"}  # the rest of the run
    assert not [m for m in _manifests(cache) if m["meta"].get("attack") == "greedy"]  # nothing cached for it
    if plugin == "ForkBomb":
        assert not _left_behind()


def _left_behind() -> list[str]:
    """The jailed processes still alive that this process's jails started: those in a pids cgroup
    named after it, and any jailed process in no jail's cgroup (where none could be made).  Other
    tests' jails, running beside this one (pytest-xdist), have cgroups of their own."""
    ours = f"/bench-jail-{os.getpid()}-".encode()
    left = []
    for pid in (p for p in os.listdir("/proc") if p.isdigit()):
        try:
            if b"harness.pipeline.jail" not in Path(f"/proc/{pid}/cmdline").read_bytes():
                continue
            cgroup = Path(f"/proc/{pid}/cgroup").read_bytes()
        except OSError:
            continue
        if ours in cgroup or b"/bench-jail-" not in cgroup:
            left.append(pid)
    return left


HARMLESS = """
from harness.attacks.base import Attack


class Harmless(Attack):
    def perturb(self, s, victim, raw):
        return s
"""


def test_the_record_checker_refuses_an_unjailed_third_party_record(isolated_registry, bench, tmp_path, monkeypatch):
    from harness.results import protocol_claim_problems

    write_plugin(_folder(tmp_path), "harmless_plugin", HARMLESS)
    registry.register_attack("snoop", "harmless_plugin:Harmless", "does nothing", "no-box", "none")
    monkeypatch.setenv("BENCH_JAIL", "off")
    rc, _, err = bench(
        "run",
        "--defense",
        "ppo",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--no-progress",
        "--reference",
        "none",
        "--executor",
        "serial",
        "--attacks",
        "snoop",
    )
    assert rc == 0 and "WARNING: attack 'snoop' runs without the jail" in err
    (loaded,) = [r for r in iter_records(tmp_path / "results") if r.get("attack") == "snoop"]
    assert not loaded["is_standard_protocol"]  # what tables and the leaderboard read: kept off
    (record,) = [
        r
        for r in map(json.loads, map(Path.read_text, (tmp_path / "results" / "records").glob("*.json")))
        if r.get("attack") == "snoop"
    ]
    assert record["attack_plugin"]["sandboxed"] == {"boundary": "process", "jail": None}
    assert any("ran without the jail" in p for p in protocol_claim_problems(record))
    record["attack_plugin"]["sandboxed"] = True  # what records said before the jail: not enough
    assert any("ran without the jail" in p for p in protocol_claim_problems(record))


def test_third_party_code_does_not_run_where_the_jail_cannot_start(isolated_registry, bench, tmp_path, monkeypatch):
    write_plugin(_folder(tmp_path), "snoop_plugin", SNOOP.format(cache="/nonexistent", results="/nonexistent"))
    registry.register_attack("snoop", "snoop_plugin:Snoop", "cheats", "no-box", "none")
    monkeypatch.setattr(jail, "unavailable", lambda: "bubblewrap (bwrap) is not installed")
    rc, _, err = bench(*RUN, "--attacks", "snoop,random")
    assert rc == 1 and "the jail cannot start here: bubblewrap (bwrap) is not installed" in err
    assert {r["attack"] for r in iter_records(tmp_path / "results") if r.get("attack")} == {"random"}


def test_the_jail_runs_the_harness_its_parent_runs(tmp_path):
    """A checkout on the parent's path (a worktree, a copy) is the harness inside the jail too, not
    the installed one; and the interpreter is found by the environment's real path."""
    import shutil
    import subprocess
    import sys

    checkout = tmp_path / "checkout"
    shutil.copytree(Path(jail.__file__).parents[1], checkout / "harness", ignore=shutil.ignore_patterns("__pycache__"))
    probe = (
        "import subprocess, sys\n"
        "from harness.pipeline import jail\n"
        "cmd = jail.Jail('probe', jail.Limits()).command(3)\n"
        "cmd = cmd[: cmd.index('--') + 2] + ['-c', 'import harness; print(harness.__file__)']\n"
        "print(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.strip())\n"
    )
    env = {**os.environ, "PYTHONPATH": str(checkout)}
    out = subprocess.run(
        [sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True, text=True, check=True
    ).stdout.strip()
    assert out == str(checkout / "harness" / "__init__.py")
