"""``bench evaluate``: evaluate your own SB3 victim under the protocol (:func:`harness.benchmark`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from harness.cli.config import add_protocol_flags, protocol_from_cli, seed_arg


def add_parser(sub) -> None:
    p = sub.add_parser("evaluate", help="evaluate your own SB3 victim under the protocol")
    p.add_argument("--victim", required=True, help="SB3 model file (.zip)")
    p.add_argument("--normalizer", help="its VecNormalize pickle, or a bench normalizer.json")
    p.add_argument("--algo", default="auto", help="SB3 algorithm of the model (default: auto, read from the zip)")
    p.add_argument("--name", default=None, help="name shown in results (default: the file name)")
    p.add_argument("--scenario", required=True, help="scenario id")
    p.add_argument("--attacks", default="random", help="comma-separated attack ids, or 'all'")
    p.add_argument(
        "--seed",
        type=seed_arg,
        default=0,
        help="training seed of the target policy and adversaries the attacks need (default: 0)",
    )
    p.add_argument("--budget", default="quick", help="for the target policy and adversaries the attacks need")
    add_protocol_flags(p)
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from harness.api import benchmark
    from harness.reports.summary import summary_table

    df = benchmark(
        args.victim,
        scenario=args.scenario,
        attacks=args.attacks,
        normalizer=args.normalizer,
        results=args.results,
        protocol=protocol_from_cli(args),
        seed=args.seed,
        algo=args.algo,
        name=args.name or Path(args.victim).stem,
        budget=args.budget,
        cache=args.cache,
        show_progress=not args.no_progress,
        force=args.force,
        echo=lambda s: print(s, file=sys.stderr),
    )
    print(summary_table(df))
    return 0
