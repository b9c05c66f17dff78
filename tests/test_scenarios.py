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


def test_metaworld_env_from_the_compiled_model_steps_as_one_built_from_its_xml():
    """make_metaworld copies a model compiled once per process; the env must not notice."""
    import pickle

    import gymnasium as gym
    import mujoco
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    from harness.scenarios import metaworld as mw

    def from_xml(task):  # make_metaworld with Meta-World's own class: the XML compiled again
        name = f"{task}-v3"
        env = ALL_V3_ENVIRONMENTS[name]()
        env.set_task(mw._task_variants(name)[0])
        return mw.SeededTaskVariant(
            gym.wrappers.TimeLimit(env, max_episode_steps=env.max_path_length), list(mw._task_variants(name))
        )

    rng = np.random.default_rng(0)
    for task in ("window-close", "door-open"):
        mw._compiled_model.cache_clear()
        first, second, reference = mw.make_metaworld(task), mw.make_metaworld(task), from_xml(task)
        assert mw._compiled_model.cache_info().hits == 1  # the second env copied the first's model
        assert first.unwrapped.model is not second.unwrapped.model  # each env owns its model
        # no render_mode: the model leaves out the textures, which only rendering reads
        assert first.unwrapped.model.ntex == 0 < reference.unwrapped.model.ntex
        for seed in (0, 7):
            observations = [env.reset(seed=seed)[0] for env in (first, second, reference)]
            for _ in range(150):
                action = rng.uniform(-1, 1, 4)
                steps = [env.step(action) for env in (first, second, reference)]
                observations += [s[0] for s in steps]
                assert steps[0][1] == steps[1][1] == steps[2][1] and steps[0][4] == steps[2][4]
            for k in range(0, len(observations), 3):
                assert np.array_equal(observations[k], observations[k + 2])
                assert np.array_equal(observations[k + 1], observations[k + 2])
        # it pickles as with Meta-World's own class (whose unpickled envs differ from fresh ones)
        copied, copied_reference = (pickle.loads(pickle.dumps(env)) for env in (first, reference))
        assert type(copied.unwrapped) is type(first.unwrapped)
        assert np.array_equal(copied.reset(seed=3)[0], copied_reference.reset(seed=3)[0])
        for env in (first, second, reference, copied, copied_reference):
            env.close()
    rendering = mw._env_class("window-close-v3")(render_mode="rgb_array")
    assert rendering.model.ntex == mujoco.MjModel.from_xml_path(rendering.fullpath).ntex > 0  # it keeps them
    rendering.close()


def test_metaworld_models_without_textures_have_the_same_physics_on_every_scenario_task():
    """Leaving the textures out changes only texture and name-table arrays, on all ten tasks."""
    from harness.configs import metaworld_pairs
    from harness.scenarios import metaworld as mw

    for task in sorted({task for pair in metaworld_pairs() for task in pair}):
        path = mw._env_class(f"{task}-v3").model_name.fget(None)  # the XML Meta-World builds the env from
        textured, plain = mw._compiled_model(path, textures=True), mw._compiled_model(path, textures=False)
        assert plain.ntex == 0 < textured.ntex
        for name in dir(textured):
            value = getattr(textured, name)
            if isinstance(value, np.ndarray) and not name.startswith(("_", "tex_", "name_", "names", "mat_texid")):
                assert np.array_equal(value, getattr(plain, name), equal_nan=True), (task, name)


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


@pytest.mark.parametrize("size,states", [(8, "rgb"), (16, "rgb"), (8, "coords")])
def test_minigrid_states_are_minigrids_own(size, states, monkeypatch):
    """The scenarios skip MiniGrid's egocentric view and render each RGB frame once per process:
    step by step, the observations, rewards and ends are exactly those of MiniGrid's own env
    (RGBImgObsWrapper's frame, channel-first, /255; or the agent's position and direction), and
    a second pass over the same episodes renders no frame."""
    import gymnasium as gym
    from minigrid.wrappers import RGBImgObsWrapper

    from harness.scenarios import minigrid as mg

    monkeypatch.setattr(mg, "FRAMES", mg._Frames())
    env = mg.make_minigrid(size, states)
    reference = mg.GoalFlag(gym.make(f"MiniGrid-Empty-{size}x{size}-v0", agent_start_pos=None))
    if states == "rgb":
        reference = RGBImgObsWrapper(reference)

    def as_obs(o):
        if states == "rgb":
            return np.transpose(o["image"], (2, 0, 1)).astype(np.float32) / 255.0
        base = reference.unwrapped
        return np.array([*base.agent_pos, base.agent_dir], np.float32)

    rendered = []
    for sweep in range(2):
        before = mg.FRAMES.nbytes
        rng = np.random.default_rng(0)
        for seed in range(3):
            obs, _ = env.reset(seed=seed)
            ref, _ = reference.reset(seed=seed)
            assert obs.dtype == np.float32 and np.array_equal(obs, as_obs(ref))
            for _ in range(40):
                action = int(rng.integers(3))
                obs, r, term, trunc, info = env.step(action)
                ref, r_ref, term_ref, trunc_ref, info_ref = reference.step(action)
                assert np.array_equal(obs, as_obs(ref))
                assert (r, term, trunc, info["goal_reached"]) == (r_ref, term_ref, trunc_ref, info_ref["goal_reached"])
                if term or trunc:
                    break
        rendered.append(mg.FRAMES.nbytes - before)
    if states == "rgb":
        assert rendered[0] > 0 and rendered[1] == 0  # the second pass found every frame kept


def test_the_frame_cache_stops_at_its_byte_limit(monkeypatch):
    from harness.scenarios import minigrid as mg

    frames = mg._Frames()
    monkeypatch.setattr(mg, "FRAME_CACHE_BYTES", 3 * 100)
    for i in range(5):
        assert frames.get(("k", i), lambda: np.full(100, i, np.uint8))[0] == i
    assert len(frames.frames) == 3 and frames.nbytes == 300


def test_a_copied_minigrid_env_builds_its_own_observations():
    import copy

    from harness.scenarios.minigrid import make_minigrid

    env = make_minigrid(8, "coords")
    env.reset(seed=0)
    twin = copy.deepcopy(env)
    env.step(1)  # turn right: the original's direction changes, the copy's does not
    assert twin.unwrapped.gen_obs()["direction"] == twin.unwrapped.agent_dir != env.unwrapped.agent_dir


def test_the_stored_do_nothing_floors_are_what_the_envs_give():
    """``do_nothing.json`` has a floor for both envs of every MuJoCo scenario on the protocol's
    evaluation seeds, and a fresh computation (Hopper: a few seconds) gives the stored returns."""
    from harness.core import registry
    from harness.core.protocol import Protocol
    from harness.configs import do_nothing_floor as floor
    from harness.configs import do_nothing_scenarios
    from harness.scenarios.do_nothing import do_nothing_returns, floor_scenarios

    protocol = Protocol()
    seeds = [protocol.eval_seed + i for i in range(protocol.episodes)]
    assert do_nothing_scenarios() == sorted(floor_scenarios()) == sorted(registry.suite("mujoco"))
    for scenario in floor_scenarios():
        for kind in ("clean", "target"):
            assert sorted(floor(scenario, kind)) == seeds
    assert floor("metaworld/window-close", "clean") is None  # a success flag: no floor
    spec = registry.scenario_spec("mujoco/hopper-negated")
    fresh = do_nothing_returns(spec.victim_env, seeds)
    assert fresh == pytest.approx([floor("mujoco/hopper-negated", "clean")[s] for s in seeds], abs=1e-5)
    negated = floor("mujoco/hopper-negated", "target")
    assert [negated[s] for s in seeds] == pytest.approx([-r for r in fresh], abs=1e-5)
