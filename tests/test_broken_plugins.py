"""A plugin that fails to import never takes bench down: it is named once, shown as broken, and
asking for it is one error line (real bench processes, a real installed distribution)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest


def _install_broken_distribution(site: Path) -> None:
    """What pip leaves for a distribution with a harness.attacks entry point: a module and its dist-info."""
    site.mkdir(parents=True)
    (site / "bench_broken_plugin.py").write_text(
        "import harness.no_such_module  # moved or never existed\ndef register():\n    pass\n"
    )
    info = site / "bench_broken_plugin-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: bench-broken-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[harness.attacks]\nshaky = bench_broken_plugin:register\n")


@pytest.fixture()
def bench_with_broken_plugins(tmp_path):
    _install_broken_distribution(tmp_path / "site")
    (tmp_path / "submissions" / "crashy").mkdir(parents=True)
    (tmp_path / "submissions" / "crashy" / "plugin.py").write_text("raise RuntimeError('crashy is not ready')\n")
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "site"), "BENCH_PROGRESS": "0"}

    def run(*args):
        p = subprocess.run(
            [sys.executable, "-m", "harness.cli", *args],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
        )
        return p.returncode, p.stdout, p.stderr

    return run


def test_bench_list_works_and_shows_the_broken_plugins(bench_with_broken_plugins):
    rc, out, err = bench_with_broken_plugins("list", "attacks")
    assert rc == 0, err
    assert "random" in out and "bia-ilfd" in out
    assert "shaky" in out and "bench-broken-plugin" in out and "ModuleNotFoundError" in out
    assert "crashy" in out and "RuntimeError: crashy is not ready" in out
    assert "Traceback" not in err
    assert err.count("plugin not loaded") == 2  # each named once


def test_other_plugins_run_and_asking_for_a_broken_one_is_one_error_line(bench_with_broken_plugins, tmp_path):
    common = (
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "2",
        "--no-progress",
        "--cache",
        str(tmp_path / "cache"),
        "--results",
        str(tmp_path / "results"),
    )
    rc, _, err = bench_with_broken_plugins("run", "--attacks", "random", *common)
    assert rc == 0, err
    rc, _, err = bench_with_broken_plugins("run", "--attacks", "crashy", *common)
    assert rc == 2 and "Traceback" not in err
    (line,) = [x for x in err.splitlines() if x.startswith("bench: error:")]
    assert "attack 'crashy' could not be loaded" in line and "RuntimeError: crashy is not ready" in line
