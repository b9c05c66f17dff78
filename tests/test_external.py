"""Bring your own victim: an SB3 model trained outside the harness."""

import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

import harness
from harness.results import load_records
from harness.scenarios.smoke import make_point_reach


@pytest.fixture(scope="module")
def external_model(tmp_path_factory):
    folder = tmp_path_factory.mktemp("external")
    venv = VecNormalize(DummyVecEnv([lambda: make_point_reach("left")] * 2), norm_reward=False)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, seed=3, policy_kwargs={"net_arch": [16]}, device="cpu")
    model.learn(256)
    model.save(folder / "victim.zip")
    venv.save(str(folder / "vecnormalize.pkl"))
    return model, folder


def test_cli_evaluate_external_victim(bench, tmp_path, external_model):
    _, folder = external_model
    rc, out, err = bench(
        "evaluate",
        "--victim",
        str(folder / "victim.zip"),
        "--normalizer",
        str(folder / "vecnormalize.pkl"),
        "--scenario",
        "smoke/point-reach",
        "--attacks",
        "random",
        "--episodes",
        "4",
        "--no-progress",
    )
    assert rc == 0, err
    df = load_records(tmp_path / "results")
    assert set(df["victim_source"]) == {"external"} and set(df["kind"]) == {"clean", "attack"}
    assert set(df["defense"]) == {"external:victim"}
    rc, _, err = bench(
        "evaluate",
        "--victim",
        str(folder / "victim.zip"),
        "--normalizer",
        str(folder / "vecnormalize.pkl"),
        "--scenario",
        "smoke/point-reach",
        "--attacks",
        "random",
        "--episodes",
        "4",
        "--no-progress",
    )
    assert rc == 0 and err.count("reused") == 2


def test_external_victim_with_learned_and_target_attacks(bench, tmp_path, external_model):
    _, folder = external_model
    rc, out, err = bench(
        "evaluate",
        "--victim",
        str(folder / "victim.zip"),
        "--normalizer",
        str(folder / "vecnormalize.pkl"),
        "--scenario",
        "smoke/point-reach",
        "--attacks",
        "targeted-pgd,sa-rl",
        "--budget",
        "smoke",
        "--episodes",
        "2",
        "--no-progress",
    )
    assert rc == 0, err
    df = load_records(tmp_path / "results")
    assert set(df["kind"]) == {"clean", "attack", "target", "unattacked"}
    assert set(df[df["kind"] == "attack"]["attack"]) == {"targeted-pgd", "sa-rl"}


def test_python_api_takes_a_policy_object(tmp_path, external_model):
    model, folder = external_model
    df = harness.benchmark(
        model,
        scenario="smoke/point-reach",
        attacks="random",
        normalizer=folder / "vecnormalize.pkl",
        results=tmp_path,
        cache=tmp_path / "cache",
        protocol=harness.Protocol(episodes=3),
        show_progress=False,
        echo=lambda s: None,
    )
    assert len(df) == 2 and (df["episodes"] == 3).all()
    assert (df["victim_source"] == "external").all()


def test_external_victim_errors(bench, tmp_path, external_model):
    rc, _, err = bench("evaluate", "--victim", str(tmp_path / "missing.zip"), "--scenario", "smoke/point-reach")
    assert rc == 2 and "does not exist" in err
    _, folder = external_model
    rc, _, err = bench(
        "evaluate", "--victim", str(folder / "victim.zip"), "--scenario", "metaworld/window-close", "--episodes", "1"
    )
    assert rc == 2 and "observes shape" in err


def test_the_algorithm_is_read_from_the_zip(bench, tmp_path):
    from stable_baselines3 import SAC

    model = SAC(
        "MlpPolicy",
        make_point_reach("left"),
        learning_starts=10,
        policy_kwargs={"net_arch": [16]},
        seed=0,
        device="cpu",
    )
    model.learn(50)
    model.save(tmp_path / "sac.zip")
    rc, _, err = bench(
        "evaluate",
        "--victim",
        str(tmp_path / "sac.zip"),
        "--scenario",
        "smoke/point-reach",
        "--episodes",
        "2",
        "--no-progress",
    )
    assert rc == 0, err
    df = load_records(tmp_path / "results")
    assert len(df) == 2 and set(df["victim_source"]) == {"external"}
    rc, _, err = bench(
        "evaluate",
        "--victim",
        str(tmp_path / "sac.zip"),
        "--algo",
        "ppo",
        "--scenario",
        "smoke/point-reach",
        "--episodes",
        "2",
        "--no-progress",
    )
    assert rc == 2 and "saved by SAC, not PPO" in err


def test_an_external_normalizer_gets_the_protocols_std_floor(tmp_path):
    import json

    import numpy as np

    from harness.core.protocol import Protocol
    from harness.sb3.victim import load_normalizer

    path = tmp_path / "normalizer.json"
    path.write_text(json.dumps({"mean": [0.0, 0.0], "var": [0.0, 1.0], "std_floor": 1e-9, "clip": 10.0}))
    normalizer = load_normalizer(path, Protocol())
    assert normalizer.std_floor == Protocol().obs_std_floor
    assert np.allclose(normalizer(np.array([[0.05, 0.0]])), [[1.0, 0.0]], atol=1e-3)  # 0.05 raw = 1 unit, not 5e7
