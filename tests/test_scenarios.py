"""Every registered scenario builds its real environments and steps them."""

import numpy as np
import pytest

from harness.core.registry import scenario_registry


@pytest.mark.parametrize("scenario_id", sorted(scenario_registry))
def test_scenario_envs_build_and_step(scenario_id):
    spec = scenario_registry[scenario_id]
    for ref in (spec.victim_env, spec.adversary_env):
        env = ref.make()
        obs, _ = env.reset(seed=0)
        assert env.observation_space.shape == np.asarray(obs).shape
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert np.isfinite(reward)
        if spec.success is not None:
            assert spec.success.split(":")[1] in info
        env.close()
    if spec.image_obs:
        assert obs.min() >= 0.0 and obs.max() <= 1.0


def test_metaworld_task_variant_follows_reset_seed():
    env = scenario_registry["metaworld/window-close"].adversary_env.make()
    a, _ = env.reset(seed=3)
    b, _ = env.reset(seed=4)
    c, _ = env.reset(seed=3)
    assert np.array_equal(a, c) and not np.array_equal(a, b)


def test_negated_reward_scenario():
    spec = scenario_registry["mujoco/hopper-negated"]
    v, a = spec.victim_env.make(), spec.adversary_env.make()
    v.reset(seed=0), a.reset(seed=0)
    action = np.zeros(v.action_space.shape)
    assert np.isclose(v.step(action)[1], -a.step(action)[1])


def test_minigrid_starts_at_a_seeded_random_cell():
    """MiniGrid-Empty's fixed start made every protocol episode the same one (a victim scored 0 or
    0.961 in all 50); the scenarios draw the start from the episode's seed."""
    from harness.scenarios.minigrid import make_minigrid

    env = make_minigrid(8, "coords")
    starts = [tuple(env.reset(seed=s)[0]) for s in range(10)]
    assert len(set(starts)) > 5
    assert tuple(env.reset(seed=3)[0]) == starts[3]
