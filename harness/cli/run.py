"""``bench run``: train what is needed, evaluate every cell, write records, print the summary."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from harness.cli.config import RunConfig, add_run_flags


def add_parser(sub) -> None:
    p = sub.add_parser("run", help="train what is needed, evaluate every cell, write records")
    add_selection_flags(p)
    add_run_flags(p)
    p.set_defaults(handler=main)


def add_selection_flags(p, reference: str = "ppo") -> None:
    """Which cells: defenses, attacks, the reference row and their settings (``bench run`` and
    ``bench zoo add``, which exports what the same selection trained)."""
    p.add_argument(
        "--defense",
        "--defenses",
        dest="defenses",
        default="ppo",
        help="comma-separated defense ids, or 'all' (default: ppo)",
    )
    p.add_argument(
        "--attacks",
        default="all",
        help="comma-separated attack ids, 'all' (default), or 'missing': "
        "the attacks on the board (records in --results or published/) the defenses have not met",
    )
    p.add_argument(
        "--reference",
        default=reference,
        help=f"the undefended reference row added when --defense does not include it (default: {reference}; "
        "'none': only the chosen defenses)",
    )
    p.add_argument(
        "--defense-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a defense setting for every chosen defense, e.g. solver=ibp or lam=0.1 (repeatable)",
    )
    p.add_argument(
        "--attack-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an attack setting for every chosen attack, e.g. generator=sac (repeatable)",
    )


def execute(config: RunConfig) -> int:
    """Run one validated config (also each point of ``bench sweep``)."""
    from harness.pipeline.run import describe, run
    from harness.reports.summary import summary_table
    from harness.results import load_records

    ctx = config.context()
    protocol = config.request.protocol
    if not protocol.is_standard():
        print(
            f"note: protocol overridden ({protocol.deviations()}); records will say they are not protocol "
            f"{protocol.version}",
            file=sys.stderr,
        )
    jobs = planned_jobs(config)
    if config.dry_run:
        print(describe(jobs, ctx))
        print(dry_run_estimate(jobs, ctx, config))
        return 0
    result = run(
        config.request,
        ctx,
        executor=config.executor,
        workers=config.workers,
        address=config.ray_address,
        measured=measurements(ctx),
        jobs=jobs,
    )
    df = load_records(config.results)
    print(summary_table(df[df["key"].isin(result.cells)]))
    print(f"records in {Path(config.results) / 'records'}", file=sys.stderr)
    if result.failed:
        print(
            f"bench: {len(result.failed)} job(s) failed (the others ran; tracebacks in "
            f"{Path(config.results) / 'failures'}); fix and re-run to resume: "
            + "; ".join(j.label for j in result.failed),
            file=sys.stderr,
        )
        return 1
    return 0


def planned_jobs(config: RunConfig) -> list:
    """The job graph ``bench run`` computes for ``config``: its plan less the fits against rows no
    verdict uses (unless ``--all-rows``) and the trainings no cell left needs (unless ``--artifacts``)."""
    from harness.pipeline.plan import plan

    jobs = plan(config.request)
    if not config.all_rows:
        jobs = without_unusable_fits(jobs, config)
    if not config.artifacts:
        jobs = without_idle_jobs(jobs, config.context())
    return jobs


def without_unusable_fits(jobs, config: RunConfig) -> list:
    """``jobs`` less the adversary fits, and the cells they feed, against rows that no verdict
    uses (:meth:`harness.reports.query.CellIndex.unattacked_because`: a victim or target policy
    that does not do its task, or no room to attack), judged by the records already in the run's
    results and published/ at the run's budget; a note on stderr names each such row.  Hours of
    training that only the tables would show; ``--all-rows`` keeps them.  A budget that trains
    nothing to competence (:data:`harness.core.protocol.UNJUDGED_BUDGETS`) is never pruned."""

    from harness.cli.reports import PUBLISHED_DIR
    from harness.core.protocol import UNJUDGED_BUDGETS
    from harness.pipeline.jobs import variant_name
    from harness.reports.query import CellIndex
    from harness.results import load_folders

    fits = [j for j in jobs if j.kind == "fit_adversary"]
    if not fits or config.request.budget in UNJUDGED_BUDGETS:
        return jobs
    # episodes judge competence where there is no success flag (MuJoCo: the do-nothing floor)
    cells, episodes = load_folders((PUBLISHED_DIR, config.results))
    if cells.empty:
        return jobs
    index = CellIndex(cells[cells["budget"] == config.request.budget], episodes)
    dropped: set[str] = set()
    rows: dict[str, str] = {}
    for fit in fits:
        scenario, variant, seed = (
            fit.spec["scenario"],
            variant_name(fit.spec["defense"], fit.spec["defense_config"]),
            fit.spec["seed"],
        )
        row = f"{scenario} {variant} (seed {seed})"
        why = rows.get(row) or index.unattacked_because(scenario, variant, seed)
        if why:
            rows[row] = why
            dropped.add(fit.key)
    if not dropped:
        return jobs
    for job in jobs:  # jobs come in dependency order: a cell after the fit it needs
        if dropped.intersection(job.deps):
            dropped.add(job.key)
    n_fits = sum(j.key in dropped for j in fits)
    print(
        f"note: not fitting {n_fits} adversar{'y' if n_fits == 1 else 'ies'} (nor evaluating "
        f"{len(dropped) - n_fits} cell(s)) against rows no verdict uses: "
        + "; ".join(f"{row}: {why}" for row, why in rows.items())
        + " (--all-rows fits them too)",
        file=sys.stderr,
    )
    return [j for j in jobs if j.key not in dropped]


def without_idle_jobs(jobs, ctx) -> list:
    """``jobs`` less :func:`harness.pipeline.runners.idle_jobs` (trainings whose cells are already
    recorded), with a note on stderr naming them; ``--artifacts`` keeps them."""
    from harness.pipeline.runners import idle_jobs

    idle = idle_jobs(jobs, ctx)
    if not idle:
        return jobs
    print(
        f"note: not computing {len(idle)} job(s) that no cell left to evaluate needs: "
        + "; ".join(j.label for j in idle)
        + " (--artifacts trains them too)",
        file=sys.stderr,
    )
    dropped = {j.key for j in idle}
    return [j for j in jobs if j.key not in dropped]


def dry_run_estimate(jobs, ctx, config: RunConfig) -> str:
    """The cost of the jobs a run would compute (not cached, not in the zoo), from stored wall times."""
    from harness.core.cores import machine_cores
    from harness.pipeline.estimate import estimate
    from harness.pipeline.runners import to_compute

    todo = to_compute(jobs, ctx)
    if not todo:
        return "nothing to compute: every job is cached or in the zoo"
    cores = machine_cores()
    workers = 1 if config.executor == "serial" else (config.workers or cores)
    return estimate(todo, measurements(ctx), min(workers, len(todo)), cores).text()


def measurements(ctx):
    """The wall times stored in the run's cache, the zoo, its results and the published records."""
    from harness.cli.reports import PUBLISHED_DIR
    from harness.pipeline.run import stored_measurements

    return stored_measurements(ctx, PUBLISHED_DIR)


def main(args: argparse.Namespace) -> int:
    return execute(RunConfig.from_cli(args))
