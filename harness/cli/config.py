"""The run config: one frozen dataclass filled from the command line, validated before any job runs.

lm-evaluation-harness's ``EvaluatorConfig.from_cli`` pattern: argparse only collects strings;
:meth:`RunConfig.from_cli` turns them into a validated config, and the subcommand forwards
it to the library (:func:`harness.pipeline.run.run`).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import shlex
import sys
from pathlib import Path
from typing import Any

from harness.configs import load_budget
from harness.core import registry
from harness.core.errors import ConfigError, MissingInputError
from harness.core.protocol import Protocol
from harness.pipeline.jail import Limits, mode
from harness.pipeline.plan import RunRequest
from harness.pipeline.runners import JobContext
from harness.results import results_folder

DEFAULT_CACHE = ".bench-cache"


def default_cache() -> str:
    return os.environ.get("BENCH_CACHE", DEFAULT_CACHE)


MAX_SEED = 2**31 - 1


def csv_ints(text: str) -> tuple[int, ...]:
    """``--seeds``: comma-separated whole numbers in [0, 2^31 − 1], at least one."""
    try:
        seeds = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated whole numbers, got {text!r}") from None
    if not seeds:
        raise argparse.ArgumentTypeError("no seed given (e.g. --seeds 0,1,2)")
    bad = [s for s in seeds if not 0 <= s <= MAX_SEED]
    if bad:
        raise argparse.ArgumentTypeError(f"seeds must lie in [0, {MAX_SEED}], got {bad}")
    return seeds


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number ≥ 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number ≥ 1, got {value}")
    return value


def parse_setting(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` with a JSON value (a bare word is a string); an infinite or NaN number, however
    written (``1e999`` parses as infinity), is refused."""
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise ConfigError(f"expected KEY=VALUE, got {text!r}")
    try:
        parsed = json.loads(value)
    except json.JSONDecodeError:
        return key, value
    if not _finite(parsed):
        raise ConfigError(f"{key}: {value!r} is not a finite number")
    return key, parsed


def _finite(value: Any) -> bool:
    import math

    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, list):
        return all(_finite(v) for v in value)
    if isinstance(value, dict):
        return all(_finite(v) for v in value.values())
    return True


PUBLISHED = "published"
"""The committed grid's results folder (harness.reports.publish.PUBLISHED)."""


def missing_attacks(results: list[str], defenses: list[str], scenarios: list[str]) -> list[str]:
    """``--attacks missing``: the attacks on the board (with a record in any of ``results``) that some
    requested defense has not met on some requested scenario (the others' cells are then cached)."""
    from harness.reports.query import CellIndex
    from harness.results import load_folders

    cells, episodes = load_folders(r for r in results if (Path(r) / "records").is_dir())
    if cells.empty:
        raise MissingInputError(f"--attacks missing: no records in {' or '.join(results)} to compare against")
    index = CellIndex(cells, episodes)
    wanted = {a for s in scenarios for d in defenses for a in index.missing_attacks(s, d)}
    known = [a for a in index.attacks() if a in wanted and a in registry.attack_registry]
    print(
        f"note: --attacks missing: {', '.join(known) or 'none (every attack on the board has met them)'}",
        file=sys.stderr,
    )
    return known


MAX_EPISODES = 10_000
"""Most episodes per cell ``--episodes`` accepts: the protocol's 50 give intervals of a few percent
already; a larger request is almost always a typo, and its cells would run for days."""


def folder_arg(name: str):
    """An argparse type for a folder path: a non-empty string."""

    def parse(text: str) -> str:
        if not text.strip():
            raise argparse.ArgumentTypeError(f"{name} must name a folder, got an empty string")
        return text

    return parse


def epsilon_arg(text: str) -> float:
    """``--epsilon``: a finite number in (0, 20] (the normalised observation is clipped to ±10, so a
    larger ball covers every observation)."""
    import math

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and 0 < value <= 2 * Protocol().obs_clip):
        raise argparse.ArgumentTypeError(
            f"ε must be a finite number in (0, {2 * Protocol().obs_clip:g}] "
            f"(the observation clip is ±{Protocol().obs_clip:g}), got {text}"
        )
    return value


def episodes_arg(text: str) -> int:
    value = positive_int(text)
    if value > MAX_EPISODES:
        raise argparse.ArgumentTypeError(
            f"at most {MAX_EPISODES} episodes per cell (the protocol's is {Protocol().episodes}), got {value}"
        )
    return value


def seed_arg(text: str) -> int:
    (seed,) = csv_ints(text) if "," not in text else (None,)
    if seed is None:
        raise argparse.ArgumentTypeError(f"expected one seed, got {text!r}")
    return seed


def add_protocol_flags(p: argparse.ArgumentParser) -> None:
    """Options shared by every command that evaluates cells; help texts name protocol v1's values."""
    v1 = Protocol()
    p.add_argument(
        "--episodes",
        type=episodes_arg,
        help=f"override the protocol's {v1.episodes} episodes (the records are then not protocol {v1.version})",
    )
    p.add_argument(
        "--epsilon",
        type=epsilon_arg,
        help=f"override the protocol's ε = {v1.epsilon} (the records are then not protocol {v1.version})",
    )
    p.add_argument(
        "--results", default="results", type=folder_arg("--results"), help="results folder (default: ./results)"
    )
    p.add_argument(
        "--cache",
        default=None,
        type=folder_arg("--cache"),
        help=f"artifact cache (default: $BENCH_CACHE or ./{DEFAULT_CACHE})",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--force", action="store_true", help="recompute even what is cached")
    limits = Limits()
    p.add_argument(
        "--plugin-memory",
        type=positive_float,
        default=None,
        metavar="GIB",
        help=f"address space of each jailed third-party plugin job, GiB (default: "
        f"{limits.memory_bytes / 2**30:g}; $BENCH_PLUGIN_MEMORY)",
    )
    p.add_argument(
        "--plugin-timeout",
        type=positive_float,
        default=None,
        metavar="SECONDS",
        help=f"wall time (and CPU time) of each jailed plugin job (default: {limits.timeout_s:g}; "
        "$BENCH_PLUGIN_TIMEOUT)",
    )


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


@contextlib.contextmanager
def plugin_limits(args: argparse.Namespace):
    """The jailed plugins' limits for one command: ``--plugin-memory``/``--plugin-timeout`` over the
    ``BENCH_PLUGIN_*`` variables (validated here, before any job), exported for the workers the
    command starts and restored after it."""
    from harness.pipeline.sandbox import sandbox_mode  # imports torch: not at the CLI's start

    saved = dict(os.environ)
    try:
        if getattr(args, "plugin_memory", None) is not None:
            os.environ["BENCH_PLUGIN_MEMORY"] = f"{args.plugin_memory:g}"
        if getattr(args, "plugin_timeout", None) is not None:
            os.environ["BENCH_PLUGIN_TIMEOUT"] = f"{args.plugin_timeout:g}"
        Limits.from_environment()
        mode()
        sandbox_mode()
        yield
    finally:
        for name in ("BENCH_PLUGIN_MEMORY", "BENCH_PLUGIN_TIMEOUT"):
            if name in saved:
                os.environ[name] = saved[name]
            else:
                os.environ.pop(name, None)


def add_run_flags(p: argparse.ArgumentParser) -> None:
    """Where and how a run executes (shared by ``run`` and ``sweep``)."""
    group = p.add_mutually_exclusive_group()
    group.add_argument("--suite", default=None, help="scenario suite (default: 'default'; see bench list suites)")
    group.add_argument("--scenarios", default=None, help="comma-separated scenario ids")
    p.add_argument("--budget", default="quick", help="budget profile: smoke, quick, paper (default: quick)")
    p.add_argument("--seeds", type=csv_ints, default=(0,), help="comma-separated training seeds (default: 0)")
    p.add_argument(
        "--executor",
        default="auto",
        help="auto (default: local when there are several cores and jobs to compute, else serial), "
        "serial (this process), local (a process pool on this machine) or ray "
        "(Ray tasks; pip install -e '.[ray]')",
    )
    p.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        help="jobs at a time for local / ray (default: the cores this process may use, or the Ray cluster's CPUs)",
    )
    p.add_argument(
        "--ray-address",
        default=None,
        help="join a running Ray cluster (e.g. auto, ray://head:10001); default: $RAY_ADDRESS, "
        "else start a local one for this run",
    )
    p.add_argument("--dry-run", action="store_true", help="print the job graph and exit")
    p.add_argument(
        "--scored",
        action="store_true",
        help="also train the target policy and evaluate the unattacked cells when no attack needs them "
        "(the T and U of the target-normalised score)",
    )
    p.add_argument(
        "--all-rows",
        action="store_true",
        help="also fit adversaries against rows that no verdict uses (a victim or target policy that does "
        "not do its task, or no room to attack, by the records already in --results or published/)",
    )
    p.add_argument(
        "--artifacts",
        action="store_true",
        help="also train the artifacts that only cells already recorded need (by default a victim, "
        "target or adversary is trained only for a cell still to evaluate; bench zoo build sets this)",
    )
    p.add_argument(
        "--zoo",
        default="default",
        help="seed missing artifacts from this zoo folder ('none': never; default: the project's zoo/)",
    )
    add_protocol_flags(p)


def protocol_from_cli(args: argparse.Namespace, epsilon: float | None = None) -> Protocol:
    overrides: dict[str, Any] = {}
    v1 = Protocol()
    if args.episodes is not None and args.episodes != v1.episodes:
        overrides["episodes"] = args.episodes
    eps = epsilon if epsilon is not None else args.epsilon
    if eps is not None and eps != v1.epsilon:  # the protocol's own ε is no override
        overrides["epsilon"] = eps
        overrides["epsilon_image"] = eps
    return dataclasses.replace(Protocol(), **overrides) if overrides else Protocol()


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Everything one ``bench run`` (or one point of a sweep) does, validated."""

    request: RunRequest
    cache: str
    results: str
    executor: str = "auto"
    force: bool = False
    show_progress: bool = True
    dry_run: bool = False
    command: str = ""
    zoo: str | None = "default"
    workers: int | None = None
    ray_address: str | None = None
    all_rows: bool = False
    artifacts: bool = False

    @classmethod
    def from_cli(
        cls,
        args: argparse.Namespace,
        *,
        defenses: list[tuple[str, dict]] | None = None,
        attacks: list[tuple[str, dict]] | None = None,
        epsilon: float | None = None,
    ) -> "RunConfig":
        """Validate the command line; ``defenses`` / ``attacks`` / ``epsilon`` replace the options
        of the same name (a sweep's points)."""
        if defenses is None:
            settings = dict(parse_setting(t) for t in getattr(args, "defense_set", []))
            defenses = [(d, dict(settings)) for d in registry.defense_registry.resolve(args.defenses)]
            if not defenses:
                raise ConfigError(f"--defense: no defense id given; valid: {', '.join(registry.defense_registry)}, all")
            reference = getattr(args, "reference", "none")
            if reference != "none" and reference not in {d for d, _ in defenses}:
                registry.defense_spec(reference)  # an unknown id lists the valid ones
                defenses.append((reference, {}))  # the undefended row every defense is read against
        if args.scenarios is not None:
            scenarios = registry.scenario_registry.resolve(args.scenarios)
            if not scenarios:
                raise ConfigError(
                    f"--scenarios: no scenario id given; valid: {', '.join(registry.scenario_registry)}, all"
                )
        else:
            scenarios = list(registry.suite(args.suite or "default"))
        if attacks is None:
            settings = dict(parse_setting(t) for t in getattr(args, "attack_set", []))
            ids = (
                missing_attacks([args.results, PUBLISHED], [d for d, _ in defenses], scenarios)
                if args.attacks == "missing"
                else registry.attack_registry.resolve(args.attacks)
            )
            attacks = [(a, dict(settings)) for a in ids]
        for s in scenarios:
            load_budget(args.budget, registry.scenario_spec(s).family)  # validates the name early
        results_folder(args.results)
        cache = args.cache or default_cache()
        if not cache:
            raise ConfigError("BENCH_CACHE is set but empty: name a folder, or unset it for ./.bench-cache")
        if Path(cache).exists() and not Path(cache).is_dir():
            raise MissingInputError(f"cache folder {cache} exists and is not a folder")
        request = RunRequest(
            tuple(defenses),
            tuple(attacks),
            tuple(scenarios),
            args.budget,
            tuple(args.seeds),
            protocol_from_cli(args, epsilon),
            scored=bool(getattr(args, "scored", False)),
        )
        zoo = None if args.zoo == "none" else args.zoo
        from harness.pipeline.run import check_executor

        check_executor(args.executor)
        if args.executor == "serial" and args.workers not in (None, 1):
            raise ConfigError("--workers needs --executor local or ray (serial runs one job at a time)")
        if args.ray_address and args.executor != "ray":
            raise ConfigError("--ray-address needs --executor ray")
        if zoo not in (None, "default") and not (Path(zoo) / "manifest.json").is_file():
            raise MissingInputError(
                f"--zoo {zoo}: no zoo there (a zoo is a folder with a manifest.json; 'none' for no zoo)"
            )
        workers = args.workers
        if workers is not None and args.executor in ("local", "auto"):
            from harness.core.cores import machine_cores

            if workers > machine_cores():  # each worker holds torch and its simulators: more only swap
                print(
                    f"note: --workers {workers} capped at {machine_cores()}, the cores this process may use",
                    file=sys.stderr,
                )
                workers = machine_cores()
        return cls(
            request,
            cache,
            args.results,
            args.executor,
            args.force,
            not args.no_progress,
            args.dry_run,
            shlex.join(["bench", *sys.argv[1:]]),
            zoo,
            workers,
            args.ray_address,
            bool(getattr(args, "all_rows", False)),
            bool(getattr(args, "artifacts", False)),
        )

    def context(self) -> JobContext:
        return JobContext(
            store_root=self.cache,
            results_dir=self.results,
            force=self.force,
            show_progress=self.show_progress,
            command=self.command,
            zoo=self.zoo,
            plugin_limits=Limits.from_environment().to_dict(),
        )
