"""``bench list``: the registered attacks, defenses, scenarios, suites and budgets."""

from __future__ import annotations

import argparse


KINDS = ["attacks", "defenses", "scenarios", "suites", "budgets"]


def add_parser(sub) -> None:
    p = sub.add_parser("list", help="list registered plugins")
    p.add_argument("what", nargs="?", choices=KINDS, help="one kind (default: every kind, each under its name)")
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    if args.what:
        show(args.what)
        if args.what in ("attacks", "defenses"):
            show_broken()
        return 0
    for i, what in enumerate(KINDS):
        print(("\n" if i else "") + f"{what}:")
        show(what)
    show_broken()
    return 0


def show_broken() -> None:
    """Plugins that failed to load (import or registration error): named, with the error's last line."""
    from harness.core import registry

    if registry.BROKEN:
        print("\nbroken plugins (not loaded; everything else works):")
        for where, (name, last) in registry.BROKEN.items():
            print(f"{name:<14} BROKEN  {where}: {last}")


def show(what: str) -> None:
    from harness.configs import budget_description, budget_names
    from harness.core import registry

    if what == "attacks":
        for s in registry.attack_registry.values():
            print(f"{s.id:<14} {s.access.value:<10} knowledge: {s.knowledge:<17} {s.description}")
    elif what == "defenses":
        for s in registry.defense_registry.values():
            print(f"{s.id:<14} {s.description}")
    elif what == "scenarios":
        for s in registry.scenario_registry.values():
            print(f"{s.id:<32} {s.description}")
    elif what == "suites":
        for suite in registry.suites():
            print(f"{suite.name:<10} {len(suite.scenarios):>2} scenarios  {suite.description}")
    else:
        for name in budget_names():
            print(f"{name:<8} {budget_description(name)}")
