"""``bench``: a thin command line over the library (parse, build a config, call it)."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import shlex
import sys
from pathlib import Path

EXIT_USAGE = 2


def _csv_ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="bench", description="Benchmark behavior-targeted attacks and "
                                "defenses on deep RL agents under one fixed protocol.")
    sub = p.add_subparsers(dest="command", required=True)

    ls = sub.add_parser("list", help="list registered plugins")
    ls.add_argument("what", choices=["attacks", "defenses", "scenarios", "suites", "budgets"])

    def protocol_flags(q):
        q.add_argument("--episodes", type=int, help="override the protocol's 50 episodes (record is then not protocol v1)")
        q.add_argument("--epsilon", type=float, help="override the protocol's ε = 0.3 (record is then not protocol v1)")
        q.add_argument("--results", default="results", help="results folder (default: ./results)")
        q.add_argument("--no-progress", action="store_true", help="no progress bars")
        q.add_argument("--force", action="store_true", help="recompute even what is cached")

    run = sub.add_parser("run", help="train what is needed, evaluate every cell, write records")
    run.add_argument("--defense", "--defenses", dest="defenses", default="ppo",
                     help="comma-separated defense ids, or 'all' (default: ppo)")
    run.add_argument("--attacks", default="all", help="comma-separated attack ids, or 'all' (default)")
    group = run.add_mutually_exclusive_group()
    group.add_argument("--suite", default=None, help="scenario suite (default: 'default')")
    group.add_argument("--scenarios", default=None, help="comma-separated scenario ids")
    run.add_argument("--budget", default=None, help="budget profile: smoke, quick, paper (default: quick)")
    run.add_argument("--seeds", type=_csv_ints, default=(0,), help="comma-separated training seeds (default: 0)")
    run.add_argument("--cache", default=None, help="artifact cache (default: $BENCH_CACHE or ./.bench-cache)")
    run.add_argument("--executor", default="serial", help="serial (default)")
    run.add_argument("--defense-set", action="append", default=[], metavar="KEY=VALUE",
                     help="a defense setting for every chosen defense, e.g. solver=ibp or lam=0.1 (repeatable)")
    run.add_argument("--attack-set", action="append", default=[], metavar="KEY=VALUE",
                     help="an attack setting for every chosen attack, e.g. generator=sac (repeatable)")
    run.add_argument("--dry-run", action="store_true", help="print the job graph and exit")
    protocol_flags(run)

    sw = sub.add_parser("sweep", help="run a paper sweep as one command (records for its table/figure)")
    sw.add_argument("parameter", choices=["lambda", "demos", "epsilon"],
                    help="lambda: the λ-ablation of tdrt and sa-ppo (attacks: all); demos: number of "
                         "demonstration episodes of BIA; epsilon: the attack budget ε of BIA (or of "
                         "targeted-pgd with --attacks targeted-pgd)")
    sw.add_argument("--defense", "--defenses", dest="defenses", default=None,
                    help="default: tdrt,sa-ppo for lambda, ppo otherwise (the paper's settings)")
    sw.add_argument("--attacks", default=None, help="default: all for lambda, bia-ilfd,bia-ilfo otherwise")
    sw.add_argument("--values", default=None, help="comma-separated values (default: the paper's)")
    for action in run._actions:
        if action.dest in ("suite", "scenarios", "budget", "seeds", "cache", "executor",
                           "dry_run", "episodes", "results", "no_progress", "force"):
            sw._add_action(action)
    sw.set_defaults(epsilon=None)

    ev = sub.add_parser("evaluate", help="evaluate your own SB3 victim under the protocol")
    ev.add_argument("--victim", required=True, help="SB3 model file (.zip)")
    ev.add_argument("--normalizer", help="its VecNormalize pickle, or a bench normalizer.json")
    ev.add_argument("--algo", default="ppo", help="SB3 algorithm of the model (default: ppo)")
    ev.add_argument("--name", default=None, help="name shown in results (default: the file name)")
    ev.add_argument("--scenario", required=True, help="scenario id")
    ev.add_argument("--attacks", default="random", help="comma-separated attack ids, or 'all'")
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--budget", default="quick", help="for the target policy and adversaries the attacks need")
    ev.add_argument("--cache", default=None, help="artifact cache (default: $BENCH_CACHE or ./.bench-cache)")
    protocol_flags(ev)
    tb = sub.add_parser("tables", help="render the paper's tables (LaTeX) and figures from records")
    tb.add_argument("--results", default="results")
    tb.add_argument("--out", default="tables/generated", help="output folder (default: tables/generated)")
    tb.add_argument("--show", choices=["reproduced", "reported", "both"], default="both")
    tb.add_argument("--any-protocol", action="store_true", help="also use records not under protocol v1")

    lb = sub.add_parser("leaderboard", help="build the static leaderboard site from records")
    lb.add_argument("--results", default="results")
    lb.add_argument("--out", default="leaderboard", help="output folder (default: leaderboard)")
    lb.add_argument("--any-protocol", action="store_true", help="also show records not under protocol v1")

    ex = sub.add_parser("export", help="write records as CSV or Parquet (cells and episodes)")
    ex.add_argument("--results", default="results")
    ex.add_argument("--out", default="export")
    ex.add_argument("--format", default="csv", choices=["csv", "parquet"])
    return p


def _existing_results(path: str) -> Path:
    from harness.results import results_folder

    folder = results_folder(path)
    if not (folder / "records").is_dir():
        raise FileNotFoundError(f"no records in {folder} (run `bench run` first, or pass --results DIR)")
    return folder


def cmd_tables(args) -> int:
    from harness.reports.plots import write_plots
    from harness.reports.tables import write_tables

    results = _existing_results(args.results)
    tables = write_tables(results, args.out, args.show, standard_only=not args.any_protocol)
    figures = write_plots(results, Path(args.out) / "figures")
    for path in tables + figures:
        print(path)
    return 0


def cmd_leaderboard(args) -> int:
    from harness.reports.leaderboard import write_leaderboard

    print(write_leaderboard(_existing_results(args.results), args.out, args.any_protocol))
    return 0


def cmd_export(args) -> int:
    from harness.reports.export import export

    for path in export(_existing_results(args.results), args.out, args.format):
        print(path)
    return 0


def _protocol(args):
    from harness.protocol import Protocol

    overrides = {}
    if args.episodes is not None:
        overrides["episodes"] = args.episodes
    if args.epsilon is not None:
        overrides["epsilon"] = args.epsilon
        overrides["epsilon_image"] = args.epsilon
    return dataclasses.replace(Protocol(), **overrides) if overrides else Protocol()


def cmd_list(args) -> int:
    from harness import registry
    from harness.configs import budget_description, budget_names

    if args.what == "attacks":
        for s in registry.attack_registry.values():
            print(f"{s.id:<14} {s.access.value:<10} knowledge: {s.knowledge:<17} {s.description}")
    elif args.what == "defenses":
        for s in registry.defense_registry.values():
            print(f"{s.id:<14} {s.description}")
    elif args.what == "scenarios":
        for s in registry.scenario_registry.values():
            print(f"{s.id:<32} {s.description}")
    elif args.what == "suites":
        for name, ids in registry.suite_registry.items():
            print(f"{name:<10} {len(ids):>2} scenarios  {registry.suite_descriptions[name]}")
    else:
        for name in budget_names():
            print(f"{name:<8} {budget_description(name)}")
    return 0


def _setting(text: str) -> tuple[str, object]:
    import json

    key, sep, value = text.partition("=")
    if not sep or not key:
        raise ValueError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def cmd_sweep(args) -> int:
    """The paper's sweeps as one command each; every point is an ordinary run (cached, resumable)."""
    from harness import registry
    from harness.configs import bia_sweep, lambda_ablation

    lam = args.parameter == "lambda"
    args.defenses = args.defenses or ("tdrt,sa-ppo" if lam else "ppo")
    args.attacks = args.attacks or ("all" if lam else "bia-ilfd,bia-ilfo")
    pgd_only = args.attacks == "targeted-pgd"
    default = {"lambda": lambda_ablation, "demos": lambda: bia_sweep("demo_episodes"),
               "epsilon": lambda: bia_sweep("targeted_pgd_epsilon" if pgd_only else "epsilon")}[args.parameter]()
    values = [float(v) for v in args.values.split(",")] if args.values else default
    if lam:
        ids = registry.resolve_ids("defense", args.defenses, registry.defense_registry)
        return cmd_run(args, variants=[(d, {"lam": v}) for d in ids for v in values])
    if args.parameter == "demos":
        ids = registry.resolve_ids("attack", args.attacks, registry.attack_registry)
        return cmd_run(args, attack_variants=[(a, {"demo_episodes": int(v)}) for a in ids for v in values])
    for v in values:
        args.epsilon = v
        if cmd_run(args) != 0:
            return 1
    return 0


def cmd_run(args, variants: list[tuple[str, dict]] | None = None,
            attack_variants: list[tuple[str, dict]] | None = None) -> int:
    from harness import registry
    from harness.configs import load_budget
    from harness.pipeline.executor import describe, run
    from harness.pipeline.jobs import JobContext
    from harness.pipeline.plan import RunRequest, plan
    from harness.reports.summary import summary_table
    from harness.results import load_records, results_folder

    protocol = _protocol(args)
    if variants is None:
        settings = dict(_setting(t) for t in getattr(args, "defense_set", []))
        defenses = registry.resolve_ids("defense", args.defenses, registry.defense_registry)
        variants = [(d, dict(settings)) for d in defenses]
    if attack_variants is None:
        settings = dict(_setting(t) for t in getattr(args, "attack_set", []))
        attacks = registry.resolve_ids("attack", args.attacks, registry.attack_registry)
        attack_variants = [(a, dict(settings)) for a in attacks]
    if args.scenarios:
        scenarios = registry.resolve_ids("scenario", args.scenarios, registry.scenario_registry)
    else:
        scenarios = list(registry.suite(args.suite or "default"))
    budget = args.budget or "quick"
    for s in scenarios:
        load_budget(budget, registry.scenario_spec(s).family)  # validates the name early
    results_folder(args.results)
    cache = args.cache or os.environ.get("BENCH_CACHE", ".bench-cache")
    if Path(cache).exists() and not Path(cache).is_dir():
        raise NotADirectoryError(f"cache folder {cache} exists and is not a folder")
    request = RunRequest(tuple(variants), tuple(attack_variants), tuple(scenarios), budget, tuple(args.seeds), protocol)
    ctx = JobContext(store_root=cache, results_dir=args.results, force=args.force,
                     show_progress=not args.no_progress, command=shlex.join(["bench", *sys.argv[1:]]))
    if not protocol.is_standard():
        print(f"note: protocol overridden ({protocol.deviations()}); records will say they are not protocol v1",
              file=sys.stderr)
    if args.dry_run:
        print(describe(plan(request), ctx))
        return 0
    run(request, ctx, executor=args.executor)
    keys = {j.key for j in plan(request) if j.kind == "evaluate"}
    df = load_records(args.results)
    print(summary_table(df[df["key"].isin(keys)]))
    print(f"records in {Path(args.results) / 'records'}", file=sys.stderr)
    return 0


def cmd_evaluate(args) -> int:
    from harness.api import benchmark
    from harness.reports.summary import summary_table

    df = benchmark(args.victim, scenario=args.scenario, attacks=args.attacks, normalizer=args.normalizer,
                   results=args.results, protocol=_protocol(args), seed=args.seed, algo=args.algo,
                   name=args.name or Path(args.victim).stem, budget=args.budget, cache=args.cache,
                   show_progress=not args.no_progress,
                   force=args.force, echo=lambda s: print(s, file=sys.stderr))
    print(summary_table(df))
    return 0


class _StderrHandler(logging.Handler):
    """Writes to whatever ``sys.stderr`` is now (not the stream at set-up time)."""

    def emit(self, record: logging.LogRecord) -> None:
        print(self.format(record), file=sys.stderr)


def _log_to_stderr() -> None:
    log = logging.getLogger("harness")
    if not any(isinstance(h, _StderrHandler) for h in log.handlers):
        log.addHandler(_StderrHandler())
        log.setLevel(logging.INFO)
        log.propagate = False


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    _log_to_stderr()
    import harness  # noqa: F401  (registers our plugins)
    from harness.registry import PluginContractError, UnknownPluginError, load_external_plugins

    try:
        load_external_plugins()
        commands = {"list": cmd_list, "run": cmd_run, "sweep": cmd_sweep, "evaluate": cmd_evaluate,
                    "tables": cmd_tables, "leaderboard": cmd_leaderboard, "export": cmd_export}
        return commands[args.command](args)
    except (UnknownPluginError, PluginContractError, ValueError, NotADirectoryError,
            FileNotFoundError, TypeError, NotImplementedError, ImportError) as e:
        print(f"bench: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("bench: interrupted; finished jobs are cached, re-run the command to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
