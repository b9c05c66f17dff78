"""What of the paper's grid (``harness/configs/grid.toml``) the published records and the zoo
still lack, priced by ``--dry-run``'s estimator: ``COST.md``'s "What is left".

Each part is planned as ``bench run <part> --budget <the published records'> --dry-run`` would
plan it on a fresh clone — an empty cache, the published records as results, the committed zoo —
with the same pruning (no fits against rows no verdict uses, unless the part says ``--all-rows``;
no training whose cells are all recorded), and priced from the wall times the zoo and the records
store and the fit projections ``published/`` keeps (:data:`harness.pipeline.estimate.FIT_COST_DIR`),
for two jobs at a time on two cores, so the page is the same on every machine.
"""

from __future__ import annotations

import contextlib
import io
import shlex
import tempfile
from pathlib import Path
from typing import Any

WORKERS = CORES = 2
"""The machine the page prices the grid for: this project's (the published grid's own)."""


def grid_left(published: Path, zoo: Path, grid: str | Path | None = None) -> list[dict[str, Any]]:
    """Per part of the grid: its name, the ``bench run`` command that fills it, and what that run
    would compute (jobs, job-hours, wall hours, the job classes priced approximately or not at all),
    or the ``error`` that stops it being planned in this checkout (a plugin it names is missing)."""
    from harness.cli import parser
    from harness.cli.config import RunConfig
    from harness.cli.run import planned_jobs
    from harness.configs import grid_parts
    from harness.core.errors import BenchError
    from harness.pipeline.estimate import Measurements, estimate
    from harness.pipeline.runners import to_compute
    from harness.reports.publish import published_budget

    budget = published_budget(published)
    measured = Measurements.gather(None, zoo, published)
    has_zoo = (Path(zoo) / "manifest.json").is_file()
    rows = []
    with tempfile.TemporaryDirectory() as cache:
        for part in grid_parts(grid):
            options = [*shlex.split(part["run"]), "--budget", budget]
            argv = [
                "run",
                *options,
                "--cache",
                cache,
                "--results",
                str(published),
                "--zoo",
                str(zoo) if has_zoo else "none",
            ]
            try:
                config = RunConfig.from_cli(parser().parse_args(argv))
                with contextlib.redirect_stderr(io.StringIO()):  # the pruning's notes are the dry-run's
                    todo = to_compute(planned_jobs(config), config.context())
            except BenchError as e:  # a checkout without a plugin the grid names (the example submission)
                rows.append({"name": part["name"], "command": "bench run " + " ".join(options), "error": str(e)})
                continue
            cost = estimate(todo, measured, WORKERS, CORES)
            rows.append(
                {
                    "name": part["name"],
                    "command": "bench run " + " ".join(options),
                    "jobs": len(todo),
                    "job_hours": cost.cpu_hours(sum(cost.per_kind.values())),
                    "wall_hours": cost.wall_s / 3600,
                    "approximate": sum(cost.approximate.values()),
                    "unmeasured": dict(sorted(cost.unmeasured.items())),
                }
            )
    return rows
