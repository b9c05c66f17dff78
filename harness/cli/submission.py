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
    e.add_argument("--dry-run", action="store_true", help="print the job graph and its estimated cost, and exit")
    e.add_argument(
        "--publish",
        action="store_true",
        help="write the records into published/ and regenerate the committed pages (bench publish)",
    )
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
    """The submission (a folder anywhere) against every registered counterpart, through ``bench run``:
    its cells and the target and unattacked cells its normalised score needs."""
    import os

    from harness.cli import main as bench
    from harness.core.errors import MissingInputError
    from harness.core.registry import SUBMISSIONS_ENV
    from harness.pipeline.submissions import read_metadata

    folder = Path(args.path).resolve()
    if not (folder / "plugin.py").is_file():
        raise MissingInputError(f"{args.path}: not a submission folder (a folder with submission.toml and plugin.py)")
    meta = read_metadata(folder)
    if args.publish:
        from harness.cli.reports import PUBLISHED_DIR

        args.results = PUBLISHED_DIR
    cells = (
        ["--defense", "all", "--attacks", meta["id"]]
        if meta["kind"] == "attack"
        else ["--defense", meta["id"], "--attacks", "all"]
    )
    argv = (
        [
            "run",
            *cells,
            "--scored",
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
        + (["--dry-run"] if args.dry_run else [])
    )
    print(f"{SUBMISSIONS_ENV}={folder} bench {' '.join(argv)}", file=sys.stderr)
    saved = os.environ.get(SUBMISSIONS_ENV)
    os.environ[SUBMISSIONS_ENV] = os.pathsep.join(filter(None, [str(folder), saved]))
    try:
        rc = bench(argv)
    finally:
        if saved is None:
            os.environ.pop(SUBMISSIONS_ENV, None)
        else:
            os.environ[SUBMISSIONS_ENV] = saved
    if rc == 0 and args.publish and not args.dry_run:
        rc = bench(["publish"])
    return rc
