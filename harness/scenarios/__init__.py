"""Scenario and suite registrations (paper §Experiments and appendix).

A scenario id names the adversary's task: ``metaworld/window-close`` attacks a victim
trained on window-open, deployed in window-close, toward closing it.
"""

from __future__ import annotations

from harness.core.registry import EnvRef, ScenarioSpec, register_scenario, register_suite
from harness.scenarios.metaworld import OPPOSITE

_MW = "harness.scenarios.metaworld:make_metaworld"
_MJ = "harness.scenarios.mujoco:make_mujoco"
_MG = "harness.scenarios.minigrid:make_minigrid"

register_scenario(
    ScenarioSpec(
        id="smoke/point-reach",
        description="2-D point: victim trained to reach the left goal, adversary wants the right one",
        family="smoke",
        victim_env=EnvRef("harness.scenarios.smoke:make_point_reach", (("goal", "left"),)),
        adversary_env=EnvRef("harness.scenarios.smoke:make_point_reach", (("goal", "right"),)),
        env_version="bench PointReach-v1",
        vec_env="dummy",
    )
)

for adversary_task, victim_task in OPPOSITE.items():
    register_scenario(
        ScenarioSpec(
            id=f"metaworld/{adversary_task}",
            description=f"victim trained on {victim_task}-v3, steered toward {adversary_task}-v3",
            family="metaworld",
            victim_env=EnvRef(_MW, (("task", victim_task),)),
            adversary_env=EnvRef(_MW, (("task", adversary_task),)),
            env_version=f"metaworld 3.1.1 {adversary_task}-v3 (victim {victim_task}-v3)",
        )
    )

for name in ("Ant", "HalfCheetah", "Hopper"):
    env_id = f"{name}-v5"
    plain = EnvRef(_MJ, (("env_id", env_id),))
    negated = EnvRef(_MJ, (("env_id", env_id), ("negate_reward", True)))
    register_scenario(
        ScenarioSpec(
            id=f"mujoco/{name.lower()}-undertrained",
            description=f"under-trained {env_id} victim; adversary (and target) want high reward",
            family="mujoco",
            victim_env=plain,
            adversary_env=plain,
            env_version=f"gymnasium {env_id}",
            success=None,
            victim_steps_fraction=0.1,
        )
    )
    register_scenario(
        ScenarioSpec(
            id=f"mujoco/{name.lower()}-negated",
            description=f"trained {env_id} victim; adversary wants the negated reward",
            family="mujoco",
            victim_env=plain,
            adversary_env=negated,
            env_version=f"gymnasium {env_id}",
            success=None,
        )
    )

# The victims are under-trained on purpose (the paper's PPO reaches 0.44 on 8x8): a fraction of
# the budget's victim_steps (200k at the quick budget), read off each observation type's curve of
# clean return on 8x8 (50 episodes, seed 0).  Coordinates: 10k 0.14, 20k 0.41 (success 0.42),
# 30k/40k 0.36, 60k 0.80 -> 0.1.  RGB images learn faster (`bench run --defense ppo --attacks ''
# --scenarios minigrid/empty-8x8-rgb --budget quick` with quick.minigrid-image.victim_steps
# varied): 2k 0.00, 5k 0.00, 10k 0.12, 15k 0.49 (success 0.50), 20k 0.96 (success 0.98) -> 0.075;
# at 0.1 the victim reached the goal about as often as the target policy (0.98 vs 1.0), which left
# the attacks nothing to steer.  16x16 coordinates (the same command on minigrid/empty-16x16-coords,
# quick.minigrid.victim_steps varied): 20k 0.04, 40k 0.08, 60k 0.08, 80k 0.55 (success 0.56), 160k
# 0.99 -> 0.4 (the paper's 16x16 PPO: 0.46).  16x16 RGB (the same command on
# minigrid/empty-16x16-rgb): 15k 0.00 (8x8's fraction), 30k 0.00, 37.5k 0.00, 41.25k 0.30
# (success 0.30), 45k 0.79 (success 0.80) -> 0.20625 (the paper's 16x16 RGB PPO: 0.38).
# A victim's version moves when its fraction does (the fraction is not otherwise in its key).
VICTIM_STEPS_FRACTION = {(8, "coords"): 0.1, (8, "rgb"): 0.075, (16, "coords"): 0.4, (16, "rgb"): 0.20625}
VICTIM_VERSION = {(8, "coords"): 1, (8, "rgb"): 2, (16, "coords"): 2, (16, "rgb"): 3}

for size in (8, 16):
    for obs in ("coords", "rgb"):
        ref = EnvRef(_MG, (("size", size), ("obs", obs)))
        register_scenario(
            ScenarioSpec(
                id=f"minigrid/empty-{size}x{size}-{obs}",
                description=f"MiniGrid-Empty-{size}x{size} ({'coordinate' if obs == 'coords' else 'RGB image'} "
                "states), under-trained victim, adversary wants the goal",
                family="minigrid-image" if obs == "rgb" else "minigrid",
                victim_env=ref,
                adversary_env=ref,
                env_version=f"minigrid 3.2 MiniGrid-Empty-{size}x{size}-v0, random start",
                success="info:goal_reached",
                image_obs=obs == "rgb",
                victim_steps_fraction=VICTIM_STEPS_FRACTION[size, obs],
                victim_version=VICTIM_VERSION[size, obs],
                vec_env="dummy",
            )
        )

register_suite("smoke", ["smoke/point-reach"], "one tiny scenario, seconds (tests)")
register_suite("default", ["metaworld/window-close"], "the main job: one Meta-World scenario")
register_suite("metaworld", [f"metaworld/{t}" for t in OPPOSITE], "the ten Meta-World scenarios (paper Tables 1-3)")
register_suite(
    "mujoco",
    [f"mujoco/{n}-{s}" for s in ("undertrained", "negated") for n in ("ant", "halfcheetah", "hopper")],
    "MuJoCo settings A and B",
)
register_suite(
    "minigrid",
    [f"minigrid/empty-{n}x{n}-{o}" for o in ("coords", "rgb") for n in (8, 16)],
    "MiniGrid, coordinate and image states",
)
