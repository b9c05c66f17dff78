"""What the jail of third-party plugin code costs, measured in one run.

Runs the same cells three ways on the smoke scenario, with the harness's own attacks treated as
plugins (``BENCH_SANDBOX=all``): behind the process boundary only (``BENCH_JAIL=off``: children
fork from the harness's server), and in the jail (a fresh interpreter in bubblewrap per cell).
Prints the start-up of one sandboxed attack (open + init + close) each way, and the wall time of a
run of ``--attacks`` cells each way, so the difference per cell is read off one run.

    python benchmarks/jail_start.py [--attacks random,targeted-pgd] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time


def open_close(attack_id: str, victim, jailed: bool) -> float:
    """Seconds to start a sandboxed attack's child, initialise it and close it."""
    from harness.pipeline import sandbox

    os.environ["BENCH_JAIL"] = "auto" if jailed else "off"
    attack = sandbox.SandboxedAttack(sandbox.registry.make_attack(attack_id))
    start = time.perf_counter()
    with attack:
        attack.open(victim, 0.3, 0)
    return time.perf_counter() - start


def run_cells(attacks: str, jailed: bool, folder: str) -> float:
    from harness.cli import main

    os.environ["BENCH_JAIL"] = "auto" if jailed else "off"
    args = [
        "run",
        "--defense",
        "ppo",
        "--attacks",
        attacks,
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "5",
        "--no-progress",
        "--reference",
        "none",
        "--executor",
        "serial",
        "--cache",
        f"{folder}/cache",
        "--results",
        f"{folder}/results-{'jail' if jailed else 'process'}",
    ]
    main([*args, "--attacks", "random"])  # the victim, trained once, outside the timing
    start = time.perf_counter()
    assert main([*args, "--force"]) == 0
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--attacks", default="random,targeted-pgd")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    os.environ["BENCH_SANDBOX"], os.environ["BENCH_PROGRESS"] = "all", "0"
    import harness  # noqa: F401
    from stable_baselines3 import PPO

    from harness.pipeline import jail
    from harness.scenarios.smoke import make_point_reach
    from harness.sb3.victim import Victim

    if jail.unavailable():
        raise SystemExit(f"no jail here: {jail.unavailable()}")
    victim = Victim.from_sb3(PPO("MlpPolicy", make_point_reach("left"), n_steps=64, seed=0, device="cpu"), None)
    for jailed in (False, True):
        open_close("targeted-pgd", victim, jailed)  # warm: the server's imports, the page cache
    starts = {j: [open_close("targeted-pgd", victim, j) for _ in range(args.repeats)] for j in (False, True)}
    print(
        f"start of one sandboxed white-box attack (open, init with its victim copy, close), median of {args.repeats}:"
    )
    for jailed, label in ((False, "process boundary only"), (True, f"jail ({jail.bwrap_version()})")):
        print(f"  {label:<28} {statistics.median(starts[jailed]):6.2f} s")
    with tempfile.TemporaryDirectory() as folder:
        cells = len(args.attacks.split(","))
        walls = {j: run_cells(args.attacks, j, folder) for j in (False, True)}
    print(f"bench run of {cells} attack cell(s) plus clean, unattacked and target (smoke, 5 episodes, --force):")
    print(f"  process boundary only        {walls[False]:6.2f} s")
    print(f"  jail                         {walls[True]:6.2f} s")
    print(f"  jail cost per attack cell    {(walls[True] - walls[False]) / cells:6.2f} s")


if __name__ == "__main__":
    main()
