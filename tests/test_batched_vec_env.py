"""The training VecEnv with several envs per worker (harness/sb3/batched.py) steps every env
exactly as SB3's DummyVecEnv / SubprocVecEnv do, auto-resets and terminal observations included,
so a training run's result does not depend on it."""

import os
import subprocess
import sys

import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from harness.core.registry import scenario_spec
from harness.sb3.batched import BatchedSubprocVecEnv
from harness.sb3.victim import parameter_digest
from harness.scenarios.minigrid import make_minigrid


def _rollout(venv, steps=300, seed=0):
    rng = np.random.default_rng(seed)
    out = [venv.reset()]
    for _ in range(steps):
        actions = np.array([venv.action_space.sample() for _ in range(venv.num_envs)])
        actions = (
            rng.integers(0, venv.action_space.n, venv.num_envs)
            if hasattr(venv.action_space, "n")
            else rng.uniform(-1, 1, (venv.num_envs, *venv.action_space.shape)).astype(np.float32)
        )
        obs, rew, done, infos = venv.step(actions)
        terminal = [info.get("terminal_observation") for info in infos]
        out.append(
            (
                obs,
                rew,
                done,
                [t for t in terminal if t is not None],
                [info.get("TimeLimit.truncated", False) for info in infos],
            )
        )
    venv.close()
    return out


def _same(a, b):
    assert np.array_equal(a[0], b[0])
    for x, y in zip(a[1:], b[1:]):
        assert np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1]) and np.array_equal(x[2], y[2])
        assert len(x[3]) == len(y[3]) and all(np.array_equal(p, q) for p, q in zip(x[3], y[3]))
        assert x[4] == y[4]


@pytest.mark.parametrize("workers,in_process", [(1, True), (2, True), (3, True), (1, False), (2, False)])
def test_batched_envs_step_exactly_like_dummy_vec_env(workers, in_process):
    fn = lambda: make_minigrid(8, "coords")  # noqa: E731  (episodes end often: auto-resets are exercised)
    reference = _rollout(make_vec_env(fn, n_envs=5, seed=3, vec_env_cls=DummyVecEnv))
    batched = make_vec_env(
        fn,
        n_envs=5,
        seed=3,
        vec_env_cls=BatchedSubprocVecEnv,
        vec_env_kwargs={"workers": workers, "in_process": in_process},
    )
    assert batched.workers == workers
    assert len(batched.processes) == workers - in_process  # the first share steps here
    got = _rollout(batched)
    _same(reference, got)
    assert sum(len(x[3]) for x in got[1:]) > 0  # some episodes ended


@pytest.mark.slow  # ~20 s on a quiet machine: three trainings, Meta-World envs in subprocesses
def test_meta_world_training_is_identical_with_batched_subproc_and_dummy_envs():
    """Same seed, same steps: the same PPO parameters from all three VecEnvs."""
    scenario = scenario_spec("metaworld/window-close")

    def train(cls, **kwargs):
        venv = make_vec_env(scenario.victim_env.make, n_envs=4, seed=0, vec_env_cls=cls, vec_env_kwargs=kwargs)
        model = PPO(
            "MlpPolicy",
            venv,
            n_steps=64,
            batch_size=128,
            n_epochs=1,
            seed=0,
            device="cpu",
            policy_kwargs={"net_arch": [32]},
        )
        model.learn(512)
        venv.close()
        return parameter_digest(model)

    digest = train(DummyVecEnv)
    assert train(BatchedSubprocVecEnv, workers=2) == digest
    assert train(SubprocVecEnv) == digest


def test_attribute_calls_reach_the_right_env_and_worker_errors_surface():
    venv = make_vec_env(
        lambda: make_minigrid(8, "coords"),
        n_envs=4,
        seed=0,
        vec_env_cls=BatchedSubprocVecEnv,
        vec_env_kwargs={"workers": 2},
    )
    try:
        venv.set_attr("bench_tag", 7, indices=[1, 2])
        assert venv.get_attr("bench_tag", indices=[1, 2]) == [7, 7]
        assert len(venv.env_method("reset", indices=[3])) == 1
        assert venv.env_is_wrapped(DummyVecEnv) == [False] * 4
        with pytest.raises(RuntimeError, match="worker failed"):
            venv.get_attr("no_such_attribute", indices=[0])  # the share stepped in this process
    finally:
        venv.close()
    venv = make_vec_env(
        lambda: make_minigrid(8, "coords"),
        n_envs=4,
        seed=0,
        vec_env_cls=BatchedSubprocVecEnv,
        vec_env_kwargs={"workers": 2},
    )
    try:
        with pytest.raises(RuntimeError, match="worker failed"):
            venv.get_attr("no_such_attribute", indices=[3])  # the worker process's share
    finally:
        venv.close()
    assert not any(proc.is_alive() for proc in venv.processes)


def test_training_envs_use_a_worker_process_from_two_cores_on():
    """One core: every env in the training process; two: one share here, one in a worker."""
    from harness.core.cores import set_cores
    from harness.sb3.build import make_train_venv

    scenario = scenario_spec("metaworld/window-close")  # vec_env = "subproc"
    venvs = []
    try:
        for cores in (1, 2):
            set_cores(cores)
            venvs.append(make_train_venv(scenario, n_envs=2, seed=0))
        one, two = venvs
        assert isinstance(one, DummyVecEnv)
        assert isinstance(two, BatchedSubprocVecEnv) and two.workers == 2 and len(two.processes) == 1
        action = np.zeros((2, *one.action_space.shape), np.float32)
        one.reset()
        two.reset()
        assert np.array_equal(one.step(action)[0], two.step(action)[0])
    finally:
        set_cores(None)
        for venv in venvs:
            venv.close()


@pytest.mark.skipif(
    not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2, reason="needs CPU affinity and two cores"
)
def test_a_process_pinned_to_one_core_steps_its_envs_itself():
    """Under ``taskset -c 0`` (or a one-core cpuset) the harness counts one core, not the
    machine's: its envs step in its own process and a local pool gets one worker."""
    code = (
        "import os; os.sched_setaffinity(0, {min(os.sched_getaffinity(0))});"
        "from harness.core.cores import default_workers, machine_cores;"
        "from harness.pipeline.backends import default_workers as pool_workers;"
        "print(machine_cores(), default_workers(8), pool_workers())"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["1", "1", "1"]
    from harness.core.cores import machine_cores

    assert machine_cores() == len(os.sched_getaffinity(0))  # this process: every core it may use
