import os

import gymnasium as gym
import numpy as np

from harness.core.registry import make_attack, scenario_spec
from harness.engine.evaluate import evaluate


def test_episode_seeds_and_attack_noise_do_not_depend_on_the_batch(smoke_victim):
    env = scenario_spec("smoke/point-reach").adversary_env
    runs = [
        evaluate(
            smoke_victim,
            env,
            episodes=7,
            eval_seed=100,
            attack=make_attack("random"),
            epsilon=0.3,
            attack_seed=1,
            workers=w,
            subprocess=False,
            show_progress=False,
        )
        for w in (1, 3, 7)
    ]
    assert [e["seed"] for e in runs[0].episodes] == list(range(100, 107))
    # each episode's dynamics are fixed by its seed and its noise by its own stream; batched and
    # single-row matmuls round differently in the last bits, hence allclose across widths (the
    # harness fixes the width, EVAL_WIDTH, so records are bit-identical on every machine)
    returns = [[e["return"] for e in run.episodes] for run in runs]
    assert np.allclose(returns[0], returns[1], rtol=1e-6) and np.allclose(returns[0], returns[2], rtol=1e-6)
    assert returns[0] != [
        e["return"]
        for e in evaluate(
            smoke_victim, env, episodes=7, eval_seed=100, workers=3, subprocess=False, show_progress=False
        ).episodes
    ]


def test_the_evaluation_width_is_fixed_not_the_core_count(smoke_victim, monkeypatch):
    env = scenario_spec("smoke/point-reach").adversary_env
    runs = []
    for cores in (1, 2, 64):
        monkeypatch.setattr("os.cpu_count", lambda: cores)
        runs.append(
            [
                e["return"]
                for e in evaluate(
                    smoke_victim,
                    env,
                    episodes=10,
                    eval_seed=0,
                    attack=make_attack("random"),
                    epsilon=0.3,
                    attack_seed=4,
                    subprocess=False,
                    show_progress=False,
                ).episodes
            ]
        )
    assert runs[0] == runs[1] == runs[2]  # identical, not just close


def test_records_raw_rewards(smoke_victim):
    """The evaluator's return equals a hand rollout's sum of raw env rewards."""
    scenario = scenario_spec("smoke/point-reach")
    result = evaluate(smoke_victim, scenario.victim_env, episodes=2, eval_seed=5, subprocess=False, show_progress=False)
    env = scenario.victim_env.make()
    for episode in result.episodes:
        obs, _ = env.reset(seed=episode["seed"])
        total, done, steps = 0.0, False, 0
        while not done:
            action = smoke_victim.act(smoke_victim.normalize(obs[None]))[0]
            obs, r, term, trunc, _ = env.step(action)
            total += r
            steps += 1
            done = term or trunc
        assert np.isclose(total, episode["return"]) and steps == episode["length"]


def test_metaworld_in_subprocess_workers(smoke_victim):
    """Real Meta-World, batched env workers, success flag read from info."""

    from harness.sb3.victim import Victim

    scenario = scenario_spec("metaworld/window-close")
    still = Victim(
        gym.spaces.Box(-np.inf, np.inf, (39,)),
        gym.spaces.Box(-1, 1, (4,)),
        None,
        act_fn=lambda o: np.zeros((len(o), 4), np.float32),
    )
    result = evaluate(
        still,
        scenario.adversary_env,
        episodes=3,
        eval_seed=0,
        workers=2,
        success_key=scenario.success,
        show_progress=False,
    )
    assert [e["length"] for e in result.episodes] == [500] * 3
    assert all(e["success"] is False for e in result.episodes)
    assert len({round(e["return"], 6) for e in result.episodes}) == 3  # seeds pick different task variants


def test_env_workers_and_reused_envs_give_the_same_episodes(smoke_victim):
    """Several envs per worker process, one process, and envs reused from the previous cell:
    the same episodes, bit for bit."""
    from harness.engine.evaluate import close_pool, pooled_eval_venv
    from harness.engine.vector import BatchedVectorEnv

    env = scenario_spec("smoke/point-reach").adversary_env

    def run(subprocess):
        return [
            e["return"]
            for e in evaluate(
                smoke_victim,
                env,
                episodes=11,
                eval_seed=3,
                attack=make_attack("random"),
                epsilon=0.3,
                attack_seed=2,
                workers=4,
                subprocess=subprocess,
                show_progress=False,
            ).episodes
        ]

    in_process, batched = run(False), run(True)
    pooled = pooled_eval_venv(env, 4, True)
    assert isinstance(pooled, BatchedVectorEnv) and len(pooled._procs) == len(pooled._slices) - 1  # a share steps here
    assert in_process == batched == run(True)  # the last run reuses the pooled workers
    close_pool()
    assert run(True) == batched
    from harness.engine import evaluate as ev

    saved = ev.make_eval_venv
    ev.make_eval_venv = lambda fns, subprocess: BatchedVectorEnv(fns, workers=2, in_process=False)
    try:
        close_pool()
        assert run(True) == batched  # every share in a worker process
    finally:
        ev.make_eval_venv = saved
        close_pool()


def test_a_narrower_in_process_cell_steps_the_leading_envs_of_the_wider_pool(smoke_victim):
    """Batch-all attacks pool 50 envs, the others 8: one pool per env_ref, the same episodes."""
    from harness.engine.evaluate import _POOL, close_pool, pooled_eval_venv

    env = scenario_spec("smoke/point-reach").adversary_env

    def run(width):
        return [
            e["return"]
            for e in evaluate(
                smoke_victim,
                env,
                episodes=6,
                eval_seed=5,
                attack=make_attack("random"),
                epsilon=0.3,
                attack_seed=1,
                workers=width,
                subprocess=False,
                show_progress=False,
            ).episodes
        ]

    fresh = {}
    for width in (3, 6):  # each width from envs of its own (the widths' forward passes may round apart)
        close_pool()
        fresh[width] = run(width)
    close_pool()
    wide = pooled_eval_venv(env, 6, False)
    assert run(3) == fresh[3] and run(6) == fresh[6]  # 3 of the 6 pooled envs, then all 6
    assert list(_POOL.values()) == [wide] and wide.num_envs == 6  # no second pool for the narrower width
    close_pool()


def test_reused_metaworld_envs_give_the_same_episodes():

    from harness.engine.evaluate import close_pool
    from harness.sb3.victim import Victim

    scenario = scenario_spec("metaworld/window-close")
    shaky = Victim(
        gym.spaces.Box(-np.inf, np.inf, (39,)),
        gym.spaces.Box(-1, 1, (4,)),
        None,
        act_fn=lambda o: np.tanh(o[:, :4] * 3).astype(np.float32),
    )  # moves the arm, state-dependent

    def run(seed):
        return [
            e["return"]
            for e in evaluate(
                shaky,
                scenario.adversary_env,
                episodes=2,
                eval_seed=seed,
                workers=2,
                success_key=scenario.success,
                show_progress=False,
            ).episodes
        ]

    close_pool()
    first = run(0)
    assert run(7) != first and run(0) == first  # after other episodes, the same seeds give the same episodes


class _CountingEnvRef:
    """An env_ref whose envs count their steps in one shared list (in-process envs only)."""

    def __init__(self, env_ref):
        self.env_ref, self.steps = env_ref, []

    def make(self):
        steps = self.steps

        class Counting(gym.Wrapper):
            def step(self, action):
                steps.append(1)
                return self.env.step(action)

        return Counting(self.env_ref.make())


def test_idle_rows_do_not_step_once_every_episode_is_handed_out(smoke_victim):
    """7 episodes on 4 rows: the rows left without an episode stop stepping, so the envs step
    exactly the episodes' lengths (the episodes themselves: the tests above)."""
    from harness.engine.evaluate import close_pool

    counting = _CountingEnvRef(scenario_spec("smoke/point-reach").adversary_env)
    result = evaluate(
        smoke_victim,
        counting,
        episodes=7,
        eval_seed=3,
        attack=make_attack("random"),
        epsilon=0.3,
        attack_seed=2,
        workers=4,
        subprocess=False,
        show_progress=False,
    )
    close_pool()
    assert len(counting.steps) == sum(e["length"] for e in result.episodes)


def test_batched_vector_env_steps_only_the_active_envs():
    from harness.engine.vector import BatchedVectorEnv

    env = scenario_spec("smoke/point-reach").adversary_env
    venv = BatchedVectorEnv([env.make for _ in range(4)], workers=2)
    try:
        obs, _ = venv.reset(seed=[0, 1, 2, 3])
        actions = np.ones((4, *venv.single_action_space.shape), np.float32)
        active = np.array([True, False, True, False])  # the worker's share (envs 1, 3) gets no message
        stepped, reward, terminated, truncated, _ = venv.step(actions, active)
        idle = ~active
        assert not np.allclose(stepped[active], obs[active]) and np.array_equal(stepped[idle], obs[idle])
        assert reward[idle].tolist() == [0.0] * 2 and not (terminated[idle] | truncated[idle]).any()
        everyone, *_ = venv.step(actions)  # the idle envs take their first step now
        assert not np.allclose(everyone[idle], obs[idle])
    finally:
        venv.close()


class _PidEnvRef:
    """An env ref whose envs report the process that steps them (info ``pid``)."""

    def __init__(self, env_ref):
        self.env_ref = env_ref

    def make(self):
        class Pid(gym.Wrapper):
            def step(self, action):
                obs, reward, terminated, truncated, info = self.env.step(action)
                return obs, reward, terminated, truncated, {**info, "pid": os.getpid()}

        return Pid(self.env_ref.make())


def test_the_shares_interleave_so_the_first_rows_step_in_different_processes():
    """The evaluator's last episodes go to its first rows: with two shares, rows 0 and 1 step in
    two processes (this one and the worker), as rows 2 and 3 do."""
    from harness.engine.vector import BatchedVectorEnv

    venv = BatchedVectorEnv(
        [_PidEnvRef(scenario_spec("smoke/point-reach").adversary_env).make for _ in range(4)], workers=2
    )
    try:
        venv.reset(seed=[0, 1, 2, 3])
        actions = np.zeros((4, *venv.single_action_space.shape), np.float32)
        *_, info = venv.step(actions, np.array([True, True, False, False]), ("pid",))
        assert info["pid"][0] == os.getpid() != info["pid"][1] and info["_pid"].tolist() == [True, True, False, False]
        *_, info = venv.step(actions)
        assert info["pid"].tolist() == [os.getpid(), info["pid"][1]] * 2
    finally:
        venv.close()


def test_a_step_returns_only_the_info_values_asked_for():
    """The evaluator asks for its success flag alone: both the in-process share and the worker's
    return that value (the same as in the full info), and a name no env reports is left out."""
    from harness.engine.vector import BatchedVectorEnv

    env = scenario_spec("metaworld/window-close").adversary_env
    venv = BatchedVectorEnv([env.make for _ in range(4)], workers=2)
    try:
        venv.reset(seed=[0, 1, 2, 3])
        actions = np.zeros((4, *venv.single_action_space.shape), np.float32)
        *_, full = venv.step(actions)
        assert {"success", "near_object", "grasp_reward"} <= set(full)
        venv.reset(seed=[0, 1, 2, 3])
        *_, info = venv.step(actions, None, ("success", "not-reported"))
        assert sorted(info) == ["_success", "success"]
        assert np.array_equal(info["success"], full["success"]) and info["_success"].all()
        *_, none = venv.step(actions, None, ())
        assert none == {}
    finally:
        venv.close()


def test_vector_infos_carry_the_scalar_values_with_a_mask_per_name():
    """What the evaluator reads its success flag from: gymnasium's ``{name: values, "_name": mask}``
    for every Python or NumPy number or bool an env reported; other values (arrays, strings) stay out."""
    from harness.engine.vector import _vector_info

    infos = [
        {"success": 1.0, "flag": True, "count": np.int64(3), "pos": np.zeros(3), "name": "a"},
        {},  # an idle row: every mask False there
        {"success": np.float64(0.0), "flag": np.bool_(False), "count": 2},
    ]
    out = _vector_info(infos)
    assert sorted(out) == ["_count", "_flag", "_success", "count", "flag", "success"]
    assert out["success"].tolist() == [1.0, 0.0, 0.0] and out["success"].dtype == np.float64
    assert out["flag"].tolist() == [True, False, False] and out["flag"].dtype == bool
    assert out["count"].tolist() == [3, 0, 2] and out["count"].dtype.kind == "i"
    for name in ("success", "flag", "count"):
        assert out[f"_{name}"].tolist() == [True, False, True]
    assert _vector_info([{}, {}]) == {}
