"""``bench tables``, ``bench leaderboard`` and ``bench export``: reports from stored records."""

from __future__ import annotations

import argparse
from pathlib import Path

from harness.core.errors import MissingInputError


def add_parsers(sub) -> None:
    tb = sub.add_parser("tables", help="render the paper's tables (LaTeX) and figures from records")
    tb.add_argument("--results", default="results")
    tb.add_argument("--out", default="tables/generated", help="output folder (default: tables/generated)")
    tb.add_argument("--show", choices=["reproduced", "reported", "both"], default="both")
    tb.add_argument("--any-protocol", action="store_true", help="also use records not under protocol v1")
    tb.set_defaults(handler=tables)

    lb = sub.add_parser("leaderboard", help="build the static leaderboard site from records")
    lb.add_argument("--results", default="results")
    lb.add_argument("--out", default="leaderboard", help="output folder (default: leaderboard)")
    lb.add_argument("--any-protocol", action="store_true", help="also show records not under protocol v1")
    lb.set_defaults(handler=leaderboard)

    rp = sub.add_parser("report", help="the paper's claims reproduced or not (tables/generated/REPRODUCTION.md)")
    rp.add_argument("--results", default="results")
    rp.add_argument("--out", default="tables/generated/REPRODUCTION.md")
    rp.add_argument("--any-protocol", action="store_true", help="also use records not under protocol v1")
    rp.set_defaults(handler=report)

    ex = sub.add_parser("export", help="write records as CSV or Parquet (cells and episodes)")
    ex.add_argument("--results", default="results")
    ex.add_argument("--out", default="export")
    ex.add_argument("--format", default="csv", choices=["csv", "parquet"])
    ex.set_defaults(handler=export)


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
    written = write_tables(results, args.out, args.show, standard_only=not args.any_protocol)
    for path in written + write_plots(results, Path(args.out) / "figures", standard_only=not args.any_protocol):
        print(path)
    return 0


def leaderboard(args: argparse.Namespace) -> int:
    from harness.reports.leaderboard import write_leaderboard

    print(write_leaderboard(existing_results(args.results), args.out, args.any_protocol))
    return 0


def export(args: argparse.Namespace) -> int:
    from harness.reports.export import export as write

    for path in write(existing_results(args.results), args.out, args.format):
        print(path)
    return 0


def report(args: argparse.Namespace) -> int:
    from harness.reports.reproduction import write_report

    print(write_report(existing_results(args.results), args.out, args.any_protocol))
    return 0
