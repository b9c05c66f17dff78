"""``bench list``: the registered attacks, defenses, scenarios, suites and budgets."""

from __future__ import annotations

import argparse


def add_parser(sub) -> None:
    p = sub.add_parser("list", help="list registered plugins")
    p.add_argument("what", choices=["attacks", "defenses", "scenarios", "suites", "budgets"])
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from harness.configs import budget_description, budget_names
    from harness.core import registry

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
        for suite in registry.suites():
            print(f"{suite.name:<10} {len(suite.scenarios):>2} scenarios  {suite.description}")
    else:
        for name in budget_names():
            print(f"{name:<8} {budget_description(name)}")
    return 0
