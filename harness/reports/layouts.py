"""The paper's table layouts, shared by its parser (:mod:`.paper`) and our tables (:mod:`.tables`).

Column orders, titles and the row order of scenarios are written here once; the parser uses
:data:`LAYOUTS` to name the cells it reads, the tables use the same ids to look up records.
"""

from __future__ import annotations

from typing import Any

from harness.configs import metaworld_pairs

ATTACK_TITLES = {
    "targeted-pgd": ("Targeted PGD", "white-box, target policy"),
    "pa-ad": ("Rew Max (PA-AD)", "white-box, reward"),
    "sa-rl": ("Rew Max (SA-RL)", "black-box, reward"),
    "bia-ilfd": ("BIA-ILfD", "black-box, demonstrations"),
    "bia-ilfo": ("BIA-ILfO", "no-box, demonstrations"),
    "random": ("Random", "no-box, no knowledge"),
    "target": ("Target Reward", ""),
    "best": ("Best Attack", ""),
    "clean": ("Clean Reward", ""),
    "avg": ("Avg.", ""),
}
DEFENSE_TITLES = {
    "ppo": "PPO",
    "atla-ppo": "ATLA-PPO",
    "pa-atla-ppo": "PA-ATLA-PPO",
    "rad-ppo": "RAD-PPO",
    "wocar-ppo": "WocaR-PPO",
    "sa-ppo": "SA-PPO",
    "tdrt": "TDRT-PPO",
}
METAWORLD = [adversary for adversary, _ in metaworld_pairs()]
"""The Meta-World adversary tasks in the paper's row order (``configs/scenarios.toml``)."""

# table label -> names of every cell position (row keys first), as the paper lays them out
LAYOUTS: dict[str, dict[str, Any]] = {
    "tab:attack_results": {
        "name": "attack",
        "keys": ["scenario"],
        "scenario": "metaworld/{}",
        "columns": ["target", "targeted-pgd", "pa-ad", "sa-rl", "bia-ilfd", "bia-ilfo", "random"],
    },
    "tab:best_attack_overview": {
        "name": "best_attack",
        "keys": ["scenario"],
        "scenario": "metaworld/{}",
        "columns": ["ppo", "atla-ppo", "pa-atla-ppo", "rad-ppo", "wocar-ppo", "sa-ppo", "tdrt"],
    },
    "tab:clean_performance_comparison": {
        "name": "clean",
        "keys": ["scenario"],
        "scenario": "metaworld/{}",
        "columns": ["sa-ppo", "tdrt"],
    },
    "tab:attack_results_ASR": {
        "name": "asr",
        "keys": ["scenario"],
        "scenario": "metaworld/{}",
        "columns": ["targeted-pgd", "pa-ad", "sa-rl", "bia-ilfd", "bia-ilfo", "random"],
    },
    "tab: complete defense results": {
        "name": "defense_complete",
        "keys": ["scenario", "defense"],
        "scenario": "metaworld/{}",
        "columns": ["clean", "random", "targeted-pgd", "sa-rl", "pa-ad", "bia-ilfd", "bia-ilfo", "best"],
    },
    "tab: various reg coefficient comparison": {
        "name": "lambda",
        "keys": ["scenario", "lam"],
        "scenario": "metaworld/{}",
        "columns": ["tdrt:clean", "tdrt:best", "sa-ppo:clean", "sa-ppo:best"],
    },
    "tab:training_time_comparison": {
        "name": "training_time",
        "keys": ["scenario"],
        "scenario": "metaworld/{}",
        "columns": ["ppo", "atla-ppo", "pa-atla-ppo", "rad-ppo", "wocar-ppo", "sa-ppo", "tdrt"],
    },
    "tab: performance on mujoco": {
        "name": "mujoco",
        "keys": ["scenario", "target", "defense"],
        "scenario": "mujoco/{}-undertrained",
        "columns": ["clean", "targeted-pgd", "sa-rl", "bia-ilfd", "avg"],
    },
    "tab:mujoco_defense_best_attack": {
        "name": "mujoco_defense",
        "keys": ["scenario", "defense"],
        "scenario": "mujoco/{}-negated",
        "columns": ["clean", "best"],
    },
    "tab: performance of coordinate on minigrid": {
        "name": "minigrid_coords",
        "keys": ["scenario", "target", "defense"],
        "scenario": "minigrid/empty-{}-coords",
        "columns": ["clean", "sa-rl", "pa-ad", "bia-ilfd", "avg"],
    },
    "tab: performance of vision on minigrid": {
        "name": "minigrid_rgb",
        "keys": ["scenario", "target", "defense"],
        "scenario": "minigrid/empty-{}-rgb",
        "columns": ["clean", "sa-rl", "pa-ad", "bia-ilfd", "avg"],
    },
    "tab:minigrid_defense_best_attack": {
        "name": "minigrid_defense",
        "keys": ["scenario", "defense"],
        "scenario": "minigrid/empty-{}-coords",
        "columns": ["clean", "best"],
    },
}

# the paper's method names -> our plugin ids
DEFENSE_NAMES = {
    "ppo": "ppo",
    "atla-ppo": "atla-ppo",
    "pa-atla-ppo": "pa-atla-ppo",
    "rad-ppo": "rad-ppo",
    "wocar-ppo": "wocar-ppo",
    "sa-ppo": "sa-ppo",
    "tdrt-ppo": "tdrt",
}


def columns(name: str) -> list[str]:
    """The column ids of the paper's table ``name`` (e.g. "attack", "defense_complete")."""
    for layout in LAYOUTS.values():
        if layout["name"] == name:
            return list(layout["columns"])
    raise KeyError(name)


PAPER_ATTACKS = columns("attack")[1:]
"""The attacks in the paper's column order (Table 1, after the target reward)."""
PAPER_DEFENSES = columns("best_attack")
"""The defenses in the paper's column order (Table 2)."""
