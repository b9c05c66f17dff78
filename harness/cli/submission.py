"""``bench submission validate|evaluate PATH``: check a submission folder, then run the protocol on it."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_parser(sub) -> None:
    p = sub.add_parser("submission", help="validate or evaluate a submission folder (submissions/<id>/)")
    actions = p.add_subparsers(dest="action", required=True)
    v = actions.add_parser("validate", help="metadata, import in a separate process, contract checks, smoke run")
    v.add_argument("paths", nargs="+", help="submission folders (e.g. submissions/*)")
    v.set_defaults(handler=validate)
    e = actions.add_parser("evaluate", help="the protocol against every registered counterpart")
    e.add_argument("path", help="a submission folder")
    e.add_argument("--suite", default="default")
    e.add_argument("--budget", default="quick")
    e.add_argument("--results", default="results")
    e.add_argument("--cache", default=None)
    e.add_argument("--executor", default="serial")
    e.add_argument("--no-progress", action="store_true")
    e.set_defaults(handler=evaluate)


def validate(args: argparse.Namespace) -> int:
    from harness.pipeline.submissions import validate as run_checks

    from harness.core.errors import MissingInputError

    missing = [p for p in args.paths if not Path(p).exists()]
    if missing:
        raise MissingInputError(f"no submission folder at {', '.join(missing)}")
    if not any(Path(p).is_dir() for p in args.paths):
        raise MissingInputError(
            f"{', '.join(args.paths)}: not a submission folder (a folder with submission.toml and plugin.py)"
        )
    failed = checked = 0
    for path in args.paths:
        if not Path(path).is_dir():
            continue  # e.g. submissions/README.md from a glob
        print(f"{path}:", flush=True)
        checks = run_checks(path)
        for check in checks:
            print(f"  {check.line()}", flush=True)
        failed += not all(c.ok for c in checks)
        checked += 1
    print(f"{checked - failed} of {checked} submission(s) valid", file=sys.stderr)
    return 1 if failed else 0


def evaluate(args: argparse.Namespace) -> int:
    from harness.cli import main as bench
    from harness.pipeline.submissions import read_metadata

    meta = read_metadata(Path(args.path))
    cells = (
        ["--defense", "all", "--attacks", meta["id"]]
        if meta["kind"] == "attack"
        else ["--defense", meta["id"], "--attacks", "all"]
    )
    argv = (
        [
            "run",
            *cells,
            "--suite",
            args.suite,
            "--budget",
            args.budget,
            "--results",
            args.results,
            "--executor",
            args.executor,
        ]
        + (["--cache", args.cache] if args.cache else [])
        + (["--no-progress"] if args.no_progress else [])
    )
    print(f"bench {' '.join(argv)}", file=sys.stderr)
    return bench(argv)
