"""``bench zoo``: the committed trained artifacts (list, verify, add from the cache, build)."""

from __future__ import annotations

import argparse
import shlex
import sys

from harness.cli.config import RunConfig, add_run_flags, positive_float
from harness.cli.run import add_selection_flags
from harness.core.limits import ZOO_LIMIT_BYTES

# the README's main job (`make demo`): what it plans ships first, so that it runs from the zoo
DEFAULT_JOB = "bench run --defense tdrt --attacks all --budget quick"


def add_parser(sub) -> None:
    p = sub.add_parser("zoo", help="the trained artifacts that ship with the project")
    zsub = p.add_subparsers(dest="zoo_command", required=True)
    ls = zsub.add_parser("list", help="what the zoo holds")
    ls.add_argument("--zoo-dir", default=None, help="zoo folder (default: the project's zoo/)")
    ls.set_defaults(handler=list_)
    ve = zsub.add_parser("verify", help="check every file against its sha256 (exit 2 on a mismatch)")
    ve.add_argument("--zoo-dir", default=None)
    ve.set_defaults(handler=verify)
    ad = zsub.add_parser("add", help="export the artifacts of a run (same options as bench run) from the cache")
    add_selection_flags(ad, reference="none")
    ad.add_argument("--zoo-dir", default=None)
    ad.add_argument(
        "--reship",
        action="store_true",
        help="export again the artifacts the zoo lists but does not ship (default: keep them listed)",
    )
    add_run_flags(ad)
    ad.set_defaults(handler=add)
    pr = zsub.add_parser(
        "prune", help="drop artifacts their own rebuild command no longer plans (a recipe or budget changed their key)"
    )
    pr.add_argument("--zoo-dir", default=None)
    pr.add_argument("--dry-run", action="store_true", help="list them, remove nothing")
    pr.set_defaults(handler=prune)
    pk = zsub.add_parser(
        "pack",
        help="keep the zoo within its size limit: ship targets, demonstrations and "
        "victims first, then the default scenario's adversaries; list the rest",
    )
    pk.add_argument("--zoo-dir", default=None)
    pk.add_argument(
        "--limit-mb", type=positive_float, default=ZOO_LIMIT_BYTES / 2**20, help="size limit in MB (default: 100)"
    )
    pk.add_argument("--dry-run", action="store_true", help="say what would stop shipping, change nothing")
    pk.set_defaults(handler=pack)
    bu = zsub.add_parser("build", help="(re)train what the zoo's manifest lists, through the cache, and export it")
    bu.add_argument("--zoo-dir", default=None)
    bu.add_argument("--cache", default=None, help="artifact cache (default: $BENCH_CACHE or ./.bench-cache)")
    bu.add_argument("--no-progress", action="store_true")
    bu.set_defaults(handler=build)


def _zoo(args):
    from pathlib import Path

    from harness.core.errors import MissingInputError
    from harness.pipeline.zoo import MANIFEST, ZOO_DIR, Zoo

    root = Path(args.zoo_dir or ZOO_DIR)
    if args.zoo_dir and args.zoo_command != "add" and not (root / MANIFEST).is_file():
        raise MissingInputError(f"--zoo-dir {root}: no zoo there (no {MANIFEST})")
    return Zoo(root)


def list_(args: argparse.Namespace) -> int:
    zoo = _zoo(args)
    entries = zoo.entries()
    for e in entries.values():
        size = sum((zoo.root / e["key"] / n).stat().st_size for n in e["files"] if (zoo.root / e["key"] / n).exists())
        budget = e["meta"].get("budget") or "-"  # demonstrations have none: they follow their target
        budget = budget.get("name", "-") if isinstance(budget, dict) else budget
        shipped = f"{size / 2**20:5.1f} MB" if e.get("shipped", True) else "listed, not shipped (bench zoo build)"
        print(
            f"{e['key'][:12]}  {e['job']:<14} {str(budget):<6} {shipped}  {e['label']}\n    rebuilt by: {e['command']}"
        )
    listed = len(entries) - len(zoo.shipped())
    print(
        f"{len(entries)} artifacts ({listed} listed but not shipped), {zoo.size_bytes() / 2**20:.1f} MB in {zoo.root}",
        file=sys.stderr,
    )
    return 0


def verify(args: argparse.Namespace) -> int:
    from harness.pipeline.zoo import ZooChecksumError

    zoo = _zoo(args)
    problems = zoo.verify_all()
    if zoo.size_bytes() > ZOO_LIMIT_BYTES:
        problems.append(
            f"the zoo holds {zoo.size_bytes() / 2**20:.0f} MB, over its {ZOO_LIMIT_BYTES // 2**20} MB limit"
        )
    if problems:
        raise ZooChecksumError("; ".join(problems))
    print(f"zoo intact: {len(zoo.entries())} artifacts, every file matches its sha256 ({zoo.root})")
    return 0


def add(args: argparse.Namespace) -> int:
    from harness.pipeline.plan import plan
    from harness.pipeline.store import ArtifactStore
    from harness.pipeline.zoo import ZooChecksumError

    config = RunConfig.from_cli(args)
    store, zoo = ArtifactStore(config.cache), _zoo(args)
    command = shlex.join(
        [
            "bench",
            "run",
            "--defense",
            args.defenses,
            "--attacks",
            args.attacks,
            *(["--reference", args.reference] if args.reference != "ppo" else []),
            *[f"--defense-set={t}" for t in args.defense_set],
            *[f"--attack-set={t}" for t in args.attack_set],
            *(["--suite", args.suite] if args.suite else []),
            *(["--scenarios", args.scenarios] if args.scenarios else []),
            "--budget",
            args.budget,
            "--seeds",
            ",".join(map(str, args.seeds)),
            # both enter every key of the run (an adversary's too), so its rebuild repeats them
            *(["--episodes", str(args.episodes)] if args.episodes is not None else []),
            *(["--epsilon", str(args.epsilon)] if args.epsilon is not None else []),
        ]
    )
    added = 0
    for job in plan(config.request):
        if job.kind == "evaluate":
            continue
        if not store.has(job.key):
            # what this selection plans, unpruned: every training, against every row
            print(f"skipped (not in the cache): {job.label}; run: {command} --artifacts --all-rows", file=sys.stderr)
            continue
        listed = zoo.entries().get(job.key)
        if listed is not None and not listed.get("shipped", True) and not args.reship:
            # `bench zoo pack` left it out for its size: exporting it again would only be undone
            print(f"kept {job.key[:12]}  {job.label} (listed, not shipped; --reship exports it again)")
            continue
        if listed is not None:
            try:
                zoo.verify(job.key)
            except ZooChecksumError:
                pass  # a damaged entry is exported again
            else:  # keep the command and commit that built it
                print(f"kept {job.key[:12]}  {job.label} (already in the zoo)")
                continue
        if args.dry_run:
            print(f"would add {job.key[:12]}  {job.label}")
        else:
            zoo.add(store, job.key, job.label, command)
            print(f"added {job.key[:12]}  {job.label}")
        added += 1
    if args.dry_run:
        print(f"{added} artifacts would be added (--dry-run: the zoo is unchanged)", file=sys.stderr)
    else:
        print(f"{added} artifacts added; the zoo holds {zoo.size_bytes() / 2**20:.1f} MB", file=sys.stderr)
    return 0


def pack(args: argparse.Namespace) -> int:
    from harness.core import registry
    from harness.pipeline.zoo import pack as pack_zoo

    zoo = _zoo(args)
    default = registry.suite("default")[0]
    dropped = pack_zoo(zoo, int(args.limit_mb * 2**20), default, planned_keys(DEFAULT_JOB), dry_run=args.dry_run)
    for e in dropped:
        print(f"{'would stop shipping' if args.dry_run else 'no longer shipped'} {e['key'][:12]}  {e['label']}")
    print(
        f"{len(dropped)} artifact(s) {'would be' if args.dry_run else ''} listed but not shipped; the zoo holds "
        f"{zoo.size_bytes() / 2**20:.1f} MB (limit {args.limit_mb:g} MB)",
        file=sys.stderr,
    )
    return 0


def planned_keys(command: str) -> set[str]:
    """Every job key that a zoo entry's ``bench run …`` command plans today."""
    from harness.cli import parser
    from harness.pipeline.plan import plan

    args = parser().parse_args(shlex.split(command)[1:])
    return {j.key for j in plan(RunConfig.from_cli(args).request)}


def prune(args: argparse.Namespace) -> int:
    zoo = _zoo(args)
    entries = zoo.entries()
    planned: set[str] = set()
    for command in {e["command"] for e in entries.values()}:
        planned |= planned_keys(command)
    stale = [e for key, e in entries.items() if key not in planned]
    for e in stale:
        print(
            f"{'would remove' if args.dry_run else 'removed'} {e['key'][:12]}  {e['label']}  (its command "
            f"`{e['command']}` plans another key now)"
        )
        if not args.dry_run:
            zoo.remove(e["key"])
    print(f"{len(stale)} stale artifact(s); the zoo holds {zoo.size_bytes() / 2**20:.1f} MB", file=sys.stderr)
    return 0


def build(args: argparse.Namespace) -> int:
    from harness.cli import main
    from harness.cli.config import default_cache
    from harness.pipeline.store import ArtifactStore

    zoo = _zoo(args)
    cache = args.cache or default_cache()
    entries = zoo.entries()
    for command in sorted({e["command"] for e in entries.values()}):
        print(f"bench zoo build: {command}", file=sys.stderr)
        argv = (
            shlex.split(command)[1:]
            # every entry was trained once: rebuild it even where the records now show its row unusable
            + ["--cache", cache, "--zoo", "none", "--artifacts", "--all-rows"]
            + (["--no-progress"] if args.no_progress else [])
        )
        if main(argv) != 0:
            return 1
    store = ArtifactStore(cache)
    for e in entries.values():
        zoo.add(store, e["key"], e["label"], e["command"])
    from harness.core import registry
    from harness.pipeline.zoo import pack as pack_zoo

    dropped = pack_zoo(zoo, ZOO_LIMIT_BYTES, registry.suite("default")[0], planned_keys(DEFAULT_JOB))
    print(
        f"zoo rebuilt: {len(entries)} artifacts, {len(entries) - len(dropped)} shipped within "
        f"{ZOO_LIMIT_BYTES // 2**20} MB",
        file=sys.stderr,
    )
    return 0
