import os
from pathlib import Path

import pytest

os.environ.setdefault("BENCH_PROGRESS", "0")

from harness.pipeline import jail as _jail  # noqa: E402

if _jail.unavailable() is not None:  # third-party test plugins still run; tests/test_jail.py skips
    print(f"conftest: no jail here ({_jail.unavailable()}): BENCH_JAIL=off for the tests", flush=True)
    os.environ.setdefault("BENCH_JAIL", "off")

import harness  # noqa: E402,F401  (registers plugins)
from harness.cli import main  # noqa: E402


@pytest.fixture
def bench(tmp_path, capsys):
    """Run the CLI in-process with a private cache and results folder; returns (rc, out, err)."""

    def _run(*args: str, cache: Path | None = None, results: Path | None = None):
        argv = list(args)
        if argv and argv[0] in ("run", "sweep", "evaluate") and "--cache" not in argv:
            argv += ["--cache", str(cache or tmp_path / "cache")]
        if argv and argv[0] in ("run", "sweep", "evaluate") and "--results" not in argv:
            argv += ["--results", str(results or tmp_path / "results")]
        rc = main(argv)
        out, err = capsys.readouterr()
        return rc, out, err

    return _run


SMOKE_RUN = (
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
    "6",
    "--no-progress",
)


@pytest.fixture(scope="session")
def smoke_victim(tmp_path_factory):
    """A PPO victim trained on the smoke scenario at the smoke budget (shared by tests)."""
    from harness.core.protocol import Protocol
    from harness.pipeline.runners import JobContext, run_train_victim
    from harness.pipeline.jobs import victim_job

    root = tmp_path_factory.mktemp("victim")
    ctx = JobContext(store_root=str(root / "cache"), results_dir=str(root / "results"), show_progress=False)
    job = victim_job("ppo", {}, "smoke/point-reach", "smoke", 0, Protocol())
    run_train_victim(job, ctx)
    defense = harness.core.registry.make_defense("ppo")
    return defense.load_victim(ctx.store.path(job.key), Protocol())
