"""A plugin package written exactly against the API that the README documented before the layering
(``harness.registry``, ``harness.attacks.base.Attack``, ``harness.defenses.ppo.PPODefense``,
``harness.victim``) keeps loading and running, with one deprecation line per moved path."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

OLD_PLUGIN = """
from harness.attacks.base import Attack
from harness.defenses.ppo import PPODefense
from harness.registry import register_attack, register_defense
from harness.victim import Victim  # noqa: F401  (the old victim helpers' path)


class MyAttack(Attack):
    def perturb(self, s, victim, raw):
        return s + self.epsilon * self.rng.choice([-1.0, 1.0], size=s.shape)


class MyPPO(PPODefense):
    pass


def register():
    register_attack("old-corners", f"{__name__}:MyAttack", "random sign corners", "no-box", "none",
                    source="bench-old-plugin")
    register_defense("old-ppo", f"{__name__}:MyPPO", "PPO, subclassed as the old docs showed",
                     source="bench-old-plugin")
"""


def _install(site: Path) -> None:
    site.mkdir(parents=True)
    (site / "bench_old_plugin.py").write_text(OLD_PLUGIN)
    info = site / "bench_old_plugin-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: bench-old-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[harness.attacks]\nold-corners = bench_old_plugin:register\n")


def test_moved_paths_are_the_same_modules_with_a_deprecation_warning(monkeypatch):
    for old in ("harness.registry", "harness.victim"):  # as in a fresh process
        monkeypatch.delitem(sys.modules, old, raising=False)
    import harness.core.registry
    import harness.sb3.victim

    with pytest.warns(DeprecationWarning, match="harness.registry moved to harness.core.registry"):
        import harness.registry as old_registry  # noqa: F401
    assert sys.modules["harness.registry"] is harness.core.registry
    with pytest.warns(DeprecationWarning, match="harness.sb3.victim"):
        from harness.victim import Victim
    assert Victim is harness.sb3.victim.Victim


def test_a_package_written_against_the_old_docs_runs_in_the_smoke_suite(tmp_path):
    _install(tmp_path / "site")
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "site"), "BENCH_PROGRESS": "0"}
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "harness.cli",
            "run",
            "--defense",
            "old-ppo",
            "--reference",
            "none",
            "--attacks",
            "old-corners",
            "--suite",
            "smoke",
            "--budget",
            "smoke",
            "--episodes",
            "2",
            "--no-progress",
            "--zoo",
            "none",
            "--executor",
            "serial",
            "--cache",
            str(tmp_path / "cache"),
            "--results",
            str(tmp_path / "results"),
        ],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr
    assert "harness.registry moved to harness.core.registry" in p.stderr
    assert "harness.victim moved to harness.sb3.victim" in p.stderr
    from harness.results import load_records

    records = load_records(tmp_path / "results")
    assert set(records["defense"]) == {"old-ppo"} and set(records["attack"].dropna()) == {"old-corners"}
