"""``bench sweep``: the paper's sweeps (λ, demonstrations, ε) as one command each.

Every point is an ordinary run (cached, resumable); ``bench tables`` renders the ablation
table and the figures from the records.
"""

from __future__ import annotations

import argparse

from harness.cli.config import RunConfig, add_run_flags
from harness.cli.run import execute
from harness.core import registry
from harness.core.errors import ConfigError


def add_parser(sub) -> None:
    p = sub.add_parser("sweep", help="run a paper sweep as one command (records for its table/figure)")
    p.add_argument(
        "parameter",
        choices=["lambda", "demos", "epsilon"],
        help="lambda: the λ-ablation of tdrt and sa-ppo (attacks: all); demos: number of "
        "demonstration episodes of BIA; epsilon: the attack budget ε of BIA (or of "
        "targeted-pgd with --attacks targeted-pgd)",
    )
    p.add_argument(
        "--defense",
        "--defenses",
        dest="defenses",
        default=None,
        help="default: tdrt,sa-ppo for lambda, ppo otherwise (the paper's settings)",
    )
    p.add_argument("--attacks", default=None, help="default: all for lambda, bia-ilfd,bia-ilfo otherwise")
    p.add_argument("--values", default=None, help="comma-separated values (default: the paper's)")
    add_run_flags(p)
    p.set_defaults(handler=main)


def _values(text: str | None, default: list[float]) -> list[float]:
    if not text:
        return default
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"--values: expected comma-separated numbers, got {text!r}") from None


def _whole(value: float) -> int | float:
    """A count from --values: 4.0 → 4; 1.5 stays 1.5, so that the attack refuses it by name."""
    return int(value) if float(value).is_integer() else value


def main(args: argparse.Namespace) -> int:
    from harness.configs import bia_sweep, lambda_ablation

    lam = args.parameter == "lambda"
    defenses = registry.defense_registry.resolve(args.defenses or ("tdrt,sa-ppo" if lam else "ppo"))
    attacks = registry.attack_registry.resolve(args.attacks or ("all" if lam else "bia-ilfd,bia-ilfo"))
    if args.epsilon is not None and args.parameter == "epsilon":
        raise ConfigError("bench sweep epsilon sets ε itself: pass the points with --values, not --epsilon")
    plain = [(a, {}) for a in attacks]
    if lam:
        points = [
            RunConfig.from_cli(
                args,
                defenses=[(d, {"lam": v}) for d in defenses for v in _values(args.values, lambda_ablation())],
                attacks=plain,
            )
        ]
    elif args.parameter == "demos":
        values = _values(args.values, bia_sweep("demo_episodes"))
        points = [
            RunConfig.from_cli(
                args,
                defenses=[(d, {}) for d in defenses],
                attacks=[(a, {"demo_episodes": _whole(v)}) for a in attacks for v in values],
            )
        ]
    else:
        default = bia_sweep("targeted_pgd_epsilon" if attacks == ["targeted-pgd"] else "epsilon")
        points = [
            RunConfig.from_cli(args, defenses=[(d, {}) for d in defenses], attacks=plain, epsilon=v)
            for v in _values(args.values, default)
        ]
    for config in points:
        if execute(config) != 0:
            return 1
    return 0
