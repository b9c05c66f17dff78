"""``bench tables``, ``bench leaderboard`` and ``bench export``: reports from stored records."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from harness.cli.config import positive_float

from harness.core.errors import ConfigError, MissingInputError


BUDGET_HELP = (
    "show the records of this training budget (default: the one most records have; "
    "budgets are never mixed in one report)"
)
CACHE_HELP = (
    "also check that every artifact a record names (victim, adversary, target, demonstrations) is "
    "intact in this cache or the zoo; records whose artifacts do not resolve are kept off"
)


def checked(args: argparse.Namespace):
    """The record checker's artifact check, when ``--cache`` names a cache (a context manager)."""
    import contextlib

    if not getattr(args, "cache", None):
        return contextlib.nullcontext()
    from harness.pipeline.store import ArtifactStore, artifact_check
    from harness.pipeline.zoo import Zoo
    from harness.results import record_checks

    if not Path(args.cache).is_dir():
        raise MissingInputError(f"no cache at {args.cache} to check the records' artifacts against")
    return record_checks(artifact_check(ArtifactStore(args.cache), Zoo()))


PUBLISHED_DIR = "published"
"""The committed grid's results folder (harness.reports.publish.PUBLISHED)."""
RESULTS_HELP = (
    "results folder to read (default: published, the grid's committed records; `bench run` writes to results)"
)


def add_parsers(sub) -> None:
    pb = sub.add_parser(
        "publish",
        help="regenerate the committed tables, report and leaderboard from the "
        "published records (--check: fail if they are out of date)",
    )
    pb.add_argument("--results", default=PUBLISHED_DIR, help="the published records (default: published)")
    pb.add_argument(
        "--check",
        action="store_true",
        help="check the records and that every generated file is what they give; change nothing",
    )
    pb.add_argument(
        "--add",
        default=None,
        metavar="RESULTS",
        help="first bring in the records of a results folder (e.g. results): per cell the newest "
        "protocol-v1 record at the published budget, on its row's newest victim and target",
    )
    pb.add_argument(
        "--grid",
        default=None,
        metavar="FILE",
        help="the grid whose rest COST.md prices (default: harness/configs/grid.toml, the paper's)",
    )
    pb.set_defaults(handler=publish)

    cp = sub.add_parser(
        "compare",
        help="judge a re-run against reference records, cell by cell: identical, agrees within "
        "tolerance, or differs (exit 1 if any differs)",
    )
    cp.add_argument("reference", help="the reference results folder (e.g. published)")
    cp.add_argument("rerun", help="the re-run's results folder")
    cp.add_argument(
        "--rtol", type=positive_float, default=None, help="relative tolerance on a cell's mean (default: 3e-3)"
    )
    cp.set_defaults(handler=compare)

    tb = sub.add_parser("tables", help="render the paper's tables (LaTeX) and figures from records")
    tb.add_argument("--results", default=PUBLISHED_DIR, help=RESULTS_HELP)
    tb.add_argument("--out", default="tables/generated", help="output folder (default: tables/generated)")
    tb.add_argument("--show", choices=["reproduced", "reported", "both"], default="both")
    tb.add_argument("--cache", default=None, metavar="DIR", help=CACHE_HELP)
    tb.add_argument("--budget", default=None, help=BUDGET_HELP)
    tb.add_argument("--any-protocol", action="store_true", help="also use records not under protocol v1")
    tb.set_defaults(handler=tables)

    lb = sub.add_parser("leaderboard", help="build the static leaderboard site from records")
    lb.add_argument("--results", default=PUBLISHED_DIR, help=RESULTS_HELP)
    lb.add_argument("--out", default="leaderboard", help="output folder (default: leaderboard)")
    lb.add_argument("--cache", default=None, metavar="DIR", help=CACHE_HELP)
    lb.add_argument("--budget", default=None, help=BUDGET_HELP)
    lb.add_argument("--any-protocol", action="store_true", help="also show records not under protocol v1")
    lb.set_defaults(handler=leaderboard)

    rp = sub.add_parser("report", help="the paper's claims reproduced or not (tables/generated/REPRODUCTION.md)")
    rp.add_argument("--results", default=PUBLISHED_DIR, help=RESULTS_HELP)
    rp.add_argument("--out", default="tables/generated/REPRODUCTION.md")
    rp.add_argument("--cache", default=None, metavar="DIR", help=CACHE_HELP)
    rp.add_argument("--budget", default=None, help=BUDGET_HELP)
    rp.add_argument("--any-protocol", action="store_true", help="also use records not under protocol v1")
    rp.set_defaults(handler=report)

    ex = sub.add_parser("export", help="write records as CSV or Parquet (cells and episodes)")
    ex.add_argument("--results", default="results")
    ex.add_argument("--out", default="export")
    ex.add_argument("--format", default="csv", choices=["csv", "parquet"])
    ex.set_defaults(handler=export)


def one_budget(args: argparse.Namespace, results: Path):
    """The loaders restricted to the budget this report shows (a context manager); says on
    stderr which one when the folder holds several."""
    import sys

    from harness.configs import budget_names
    from harness.reports.query import report_budget
    from harness.results import budget_counts, only_budget

    counts = budget_counts(results)
    budget = report_budget(counts, getattr(args, "budget", None), budget_names())
    others = sorted(b for b in counts if b != budget)
    if others:
        left = ", ".join(f"{b} ({counts[b]} records)" for b in others)
        print(
            f"budget {budget} ({counts[budget]} records) shown; left out: {left} — pass --budget "
            f"{others[0]} to show {'it' if len(others) == 1 else 'another'}",
            file=sys.stderr,
        )
    return only_budget(budget)


def existing_results(path: str) -> Path:
    from harness.results import results_folder

    folder = results_folder(path)
    if not (folder / "records").is_dir():
        raise MissingInputError(f"no records in {folder} (run `bench run` first, or pass --results DIR)")
    return folder


def tables(args: argparse.Namespace) -> int:
    from harness.reports.plots import write_plots
    from harness.reports.tables import write_tables

    results = existing_results(args.results)
    with checked(args), one_budget(args, results):
        written = write_tables(results, args.out, args.show, standard_only=not args.any_protocol)
        written += write_plots(results, Path(args.out) / "figures", standard_only=not args.any_protocol)
    for path in written:
        print(path)
    return 0


def leaderboard(args: argparse.Namespace) -> int:
    from harness.reports.leaderboard import write_leaderboard

    results = existing_results(args.results)
    with checked(args), one_budget(args, results):
        print(write_leaderboard(results, args.out, args.any_protocol))
    return 0


def export(args: argparse.Namespace) -> int:
    from harness.reports.export import export as write

    for path in write(existing_results(args.results), args.out, args.format):
        print(path)
    return 0


def report(args: argparse.Namespace) -> int:
    from harness.reports.reproduction import write_report

    results = existing_results(args.results)
    with checked(args), one_budget(args, results):
        print(write_report(results, args.out, args.any_protocol))
    return 0


def compare(args: argparse.Namespace) -> int:
    from harness.core.errors import MissingInputError
    from harness.reports.compare import REPRODUCTION_RTOL, compare as judge

    for folder in (args.reference, args.rerun):
        if not (Path(folder) / "records").is_dir():
            raise MissingInputError(f"{folder}: no records/ folder there (a results folder holds records/*.json)")
    found = judge(args.reference, args.rerun, args.rtol if args.rtol is not None else REPRODUCTION_RTOL)
    for c in found:
        print(c.line())
    counts = {v: sum(c.verdict == v for c in found) for v in ("identical", "agrees within tolerance", "differs")}
    print(", ".join(f"{n} {v}" for v, n in counts.items()) + f" ({len(found)} cells in both folders)", file=sys.stderr)
    return 1 if counts["differs"] else 0


def publish(args: argparse.Namespace) -> int:
    import sys

    from harness.cli.grid import grid_left
    from harness.configs import grid_parts
    from harness.pipeline.estimate import recorded_cost
    from harness.reports.publish import (
        LEADERBOARD,
        TABLES,
        ZOO,
        check_records,
        generate,
        merge,
        stale,
        zoo_problems,
    )

    results = existing_results(args.results)
    grid_parts(args.grid)  # a bad grid file is refused before anything changes
    if args.add is not None:
        if args.check:
            raise ConfigError(
                "bench publish: --add changes the published records and --check changes nothing; give one"
            )
        counts = merge(existing_results(args.add), results)
        print(
            f"{args.add} -> {results}: {counts['added']} cell(s) added, {counts['replaced']} replaced by a newer "
            f"record, {counts['dropped']} of an older victim or target removed, {counts['skipped']} record(s) "
            "not protocol-v1 at the published budget left out",
            file=sys.stderr,
        )
    problems = check_records(results)

    def costs():  # COST.md's two parts (the grid's plan takes seconds: only once the records pass)
        return recorded_cost(results, ZOO), grid_left(results, ZOO, args.grid)

    if args.check:
        problems += zoo_problems(results, ZOO) + stale(results, TABLES, LEADERBOARD, *costs())
        for line in problems:
            print(f"bench: {line}", file=sys.stderr)
        if problems:
            print(f"bench: error: {len(problems)} problem(s) in the published grid", file=sys.stderr)
            return 1
        print(f"published grid: records valid and {TABLES}/, {LEADERBOARD}/ up to date")
        return 0
    if problems:
        for line in problems:
            print(f"bench: {line}", file=sys.stderr)
        print(f"bench: error: {len(problems)} bad record(s) in {results}; nothing generated", file=sys.stderr)
        return 1
    import shutil

    for folder in (TABLES, LEADERBOARD):  # nothing stale survives: both are generated whole
        shutil.rmtree(folder, ignore_errors=True)
    for path in generate(results, TABLES, LEADERBOARD, *costs()):
        print(path)
    return 0
