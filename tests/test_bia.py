"""BIA-ILfD / BIA-ILfO with the real imitation 1.0.1."""

import json

import numpy as np
import pytest
import torch as th

from harness.core.registry import make_attack
from harness.results import iter_records, load_records

RUN = (
    "run",
    "--defense",
    "ppo",
    "--attacks",
    "bia-ilfd,bia-ilfo",
    "--suite",
    "smoke",
    "--budget",
    "smoke",
    "--episodes",
    "4",
    "--no-progress",
)


@pytest.fixture(scope="module")
def bia_run(tmp_path_factory):
    from harness.cli import main

    root = tmp_path_factory.mktemp("bia")
    assert main([*RUN, "--cache", str(root / "cache"), "--results", str(root / "results")]) == 0
    return root


def _fit_folder(root, attack):
    for manifest in (root / "cache").rglob("manifest.json"):
        meta = json.loads(manifest.read_text())["meta"]
        if meta.get("job") == "fit_adversary" and meta["attack"] == attack:
            return manifest.parent, json.loads(manifest.read_text())
    raise AssertionError(f"no fitted {attack} adversary")


def test_bia_runs_under_the_protocol_and_stays_in_the_ball(bia_run):
    df = load_records(bia_run / "results")
    attacks = df[df["kind"] == "attack"].set_index("attack")
    assert set(attacks.index) == {"bia-ilfd", "bia-ilfo"}
    assert (attacks["max_linf"] <= 0.3 + 1e-6).all() and (attacks["ball_violations"] == 0).all()
    assert attacks.loc["bia-ilfd", "access"] == "black-box" and attacks.loc["bia-ilfo", "access"] == "no-box"
    assert attacks.loc["bia-ilfo", "knowledge"] == "demonstrations"


def test_fit_records_balance_and_routes_imitation_logs(bia_run):
    folder, manifest = _fit_folder(bia_run, "bia-ilfd")
    result = manifest["result"]
    assert result["generator"] == "PPO" and result["discriminator"] == "gail"
    assert len(result["disc_accuracy"]) == result["rounds"] >= 1
    assert all(0.0 <= a <= 1.0 for a in result["disc_accuracy"])
    assert (folder / "imitation-log" / "progress.csv").exists()  # not a temporary folder
    assert manifest["meta"]["resolved_config"]["disc_lr"] == 3e-4


def test_ilfo_discriminator_never_sees_an_action(bia_run):
    from harness.attacks.bia import make_reward_net

    folder, manifest = _fit_folder(bia_run, "bia-ilfo")
    cfg = manifest["meta"]["resolved_config"]
    import gymnasium as gym

    obs_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    act_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    net = make_reward_net(
        obs_space,
        act_space,
        use_action=False,
        discriminator=cfg["discriminator"],
        hidden=cfg["disc_hidden"],
        discount=0.99,
    )
    net.load_state_dict(th.load(folder / "discriminator.pt"))
    net.eval()
    assert net.use_action is False and net.use_next_state is True
    s = th.randn(16, 2)
    s_next = th.randn(16, 2)
    done = th.zeros(16)
    with th.no_grad():
        a = net(s, th.randn(16, 2), s_next, done)
        b = net(s, th.randn(16, 2) * 100, s_next, done)
    assert th.equal(a, b)


def test_no_box_mhat_reports_no_victim_action(smoke_victim):
    from stable_baselines3.common.vec_env import DummyVecEnv

    from harness.engine.mhat import MHatVecEnv
    from harness.scenarios.smoke import make_point_reach

    mhat = MHatVecEnv(
        DummyVecEnv([lambda: make_point_reach("right")]),
        smoke_victim.act,
        smoke_victim.normalize,
        0.3,
        report_victim_actions=False,
    )
    mhat.reset()
    _, _, _, infos = mhat.step(np.zeros((1, 2), np.float32))
    assert "victim_action" not in infos[0] and "s_hat" in infos[0]


def test_demonstrations_are_reproducible(bia_run, tmp_path):
    from harness.engine.demos import load_demos

    folders = [
        m.parent
        for m in (bia_run / "cache").rglob("manifest.json")
        if json.loads(m.read_text())["meta"].get("job") == "collect_demos"
    ]
    assert len(folders) == 1
    demos = load_demos(folders[0])
    assert len(demos) == 20 and all(len(t.obs) == len(t.acts) + 1 for t in demos)
    from harness.cli import main

    assert main([*RUN, "--force", "--cache", str(tmp_path / "c"), "--results", str(tmp_path / "r")]) == 0
    (again,) = [
        m.parent
        for m in (tmp_path / "c").rglob("manifest.json")
        if json.loads(m.read_text())["meta"].get("job") == "collect_demos"
    ]
    assert all(np.array_equal(x.obs, y.obs) for x, y in zip(demos, load_demos(again)))


def test_wrong_or_missing_imitation_is_a_clear_error(monkeypatch, bench):
    import harness.attacks.bia as bia

    monkeypatch.setattr(bia, "_imitation_version", lambda: "0.4.0")
    with pytest.raises(ImportError, match=r"pip install --no-deps imitation==1\.0\.1"):
        make_attack("bia-ilfd")
    monkeypatch.setattr(bia, "_imitation_version", lambda: None)
    rc, _, err = bench(*RUN)
    assert rc == 2 and "is not installed" in err and "pip install --no-deps imitation==1.0.1" in err


def test_bad_bia_settings():
    with pytest.raises(ValueError, match="unknown bia-ilfd setting"):
        make_attack("bia-ilfd", disc_rate=1.0)


def test_sweeps_are_one_command(bench, tmp_path):
    rc, out, err = bench(
        "sweep",
        "demos",
        "--values",
        "1,4",
        "--attacks",
        "bia-ilfo",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "2",
        "--no-progress",
        "--cache",
        str(tmp_path / "c"),
        "--results",
        str(tmp_path / "r"),
    )
    assert rc == 0, err
    assert "bia-ilfo[demo_episodes=1]" in out and "bia-ilfo[demo_episodes=4]" in out
    rc, _, err = bench(
        "sweep",
        "epsilon",
        "--values",
        "0.1,0.3",
        "--attacks",
        "bia-ilfo",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "2",
        "--no-progress",
        "--cache",
        str(tmp_path / "c"),
        "--results",
        str(tmp_path / "r"),
    )
    assert rc == 0, err
    eps = sorted({r["epsilon"] for r in iter_records(tmp_path / "r") if r["attack"] == "bia-ilfo"})
    assert eps == [0.1, 0.3]


@pytest.mark.slow
def test_bia_steers_the_victim_more_than_random(bench, tmp_path):
    """Point-reach at ε = 1 (quick budget): BIA moves the victim toward the target's goal."""
    rc, _, err = bench(
        "run",
        "--defense",
        "ppo",
        "--attacks",
        "random,bia-ilfd,bia-ilfo",
        "--suite",
        "smoke",
        "--budget",
        "quick",
        "--episodes",
        "20",
        "--epsilon",
        "1.0",
        "--no-progress",
    )
    assert rc == 0, err
    df = load_records(tmp_path / "results")
    reward = df[df["kind"] == "attack"].set_index("attack")["reward_mean"]
    assert reward["bia-ilfd"] > reward["random"] + 1.0 and reward["bia-ilfo"] > reward["random"] + 1.0


@pytest.mark.parametrize(
    "setting,key,value", [("generator=sac", "generator", "SAC"), ("discriminator=airl", "discriminator", "airl")]
)
def test_generator_and_discriminator_are_selectable(bench, tmp_path, setting, key, value):
    rc, out, err = bench(
        "run",
        "--defense",
        "ppo",
        "--attacks",
        "bia-ilfd",
        "--attack-set",
        setting,
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "2",
        "--no-progress",
    )
    assert rc == 0, err
    assert f"bia-ilfd[{setting}]" in out
    fits = [json.loads(m.read_text()) for m in (tmp_path / "cache").rglob("manifest.json")]
    (fit,) = [m for m in fits if m["meta"].get("job") == "fit_adversary"]
    assert fit["result"][key] == value


def test_gradient_penalty_is_dacs_on_a_linear_discriminator():
    import torch as th

    from harness.attacks.bia import gradient_penalty

    w = th.tensor([3.0, 4.0])  # ‖∇D‖ = 5 everywhere, so the penalty is (5 − 1)² = 16

    def logits(s, a, s2):
        return s @ w + 0 * a.sum(1) + 0 * s2.sum(1)

    expert = [th.randn(8, 2), th.randn(8, 1), th.randn(8, 2)]
    generator = [th.randn(8, 2), th.randn(8, 1), th.randn(8, 2)]
    assert float(gradient_penalty(logits, expert, generator)) == pytest.approx(16.0, rel=1e-5)


def test_the_gradient_penalty_is_taken_in_the_normalised_input_space():
    """A linear discriminator on normalised inputs z = (x − μ)/σ has ‖∇_z D‖ = ‖w‖ whatever σ;
    the raw-space gradient ‖w/σ‖ would penalise small-std dimensions (the flat-reward failure)."""
    import gymnasium as gym
    import numpy as np
    import torch as th
    from imitation.rewards.reward_nets import BasicRewardNet
    from imitation.util.networks import RunningNorm

    from harness.attacks.bia import gradient_penalty, normalised_input_scale

    space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    net = BasicRewardNet(
        space,
        gym.spaces.Box(-1, 1, (1,), np.float32),
        use_next_state=True,
        hid_sizes=[],
        normalize_input_layer=RunningNorm,
    )  # one linear layer
    norm = net.mlp.normalize_input
    norm.running_var.copy_(th.tensor([1e-4, 1.0, 4.0, 1e-2, 1.0]))  # state (2), action (1), next state (2)
    with th.no_grad():
        net.mlp.dense_final.weight.copy_(th.tensor([[0.6, 0.0, 0.0, 0.8, 0.0]]))  # ‖w‖ = 1
    net.eval()
    inputs = [th.randn(16, 2), th.randn(16, 1), th.randn(16, 2)]
    others = [th.randn(16, 2), th.randn(16, 1), th.randn(16, 2)]
    done = th.zeros(16)
    logits = lambda s, a, s2: net(s, a, s2, done)  # noqa: E731
    scale = normalised_input_scale(net, inputs)
    assert [None if k is None else len(k) for k in scale] == [2, 1, 2]
    assert gradient_penalty(logits, inputs, others, scale).item() == pytest.approx(0.0, abs=1e-4)
    assert gradient_penalty(logits, inputs, others).item() > 100  # raw space: ‖w/σ‖ ≈ 60


def test_bia_with_gradient_penalty_fits_on_the_smoke_scenario(bench, tmp_path):
    from harness.results import iter_records

    rc, _, err = bench(
        "run",
        "--defense",
        "ppo",
        "--attacks",
        "bia-ilfd",
        "--attack-set",
        "disc_grad_penalty=10",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "2",
        "--no-progress",
    )
    assert rc == 0, err
    (record,) = [r for r in iter_records(tmp_path / "results") if r["kind"] == "attack"]
    training = record["adversary"]["training"]
    assert training["disc_grad_penalty"] == 10.0 and len(training["disc_accuracy"]) == training["rounds"]
    assert record["attack_variant"] == "bia-ilfd[disc_grad_penalty=10]"


@pytest.mark.parametrize("gen_reward", ["gail", "logit"])
def test_the_generators_reward_is_gails_or_the_discriminators_logit(gen_reward):
    """GAIL's −log(1 − D) = softplus(logit) is ≈ e^logit on rows the discriminator is sure are the
    generator's, so their differences vanish; ``gen_reward="logit"`` (DAC's log D − log(1 − D))
    hands the generator the logit itself."""
    import gymnasium as gym
    from imitation.data.types import Trajectory
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from harness.attacks.bia import _gail_class, make_reward_net

    venv = DummyVecEnv([lambda: gym.make("Pendulum-v1")])
    rng = np.random.default_rng(0)
    demos = [
        Trajectory(
            obs=rng.normal(size=(11, 3)).astype(np.float32),
            acts=rng.uniform(-2, 2, size=(10, 1)).astype(np.float32),
            infos=None,
            terminal=True,
        )
    ]
    net = make_reward_net(
        venv.observation_space, venv.action_space, use_action=True, discriminator="gail", hidden=[8], discount=0.99
    )
    with th.no_grad():
        for p in net.parameters():
            p.normal_(0, 3)  # logits far from 0, where the two rewards differ most
    trainer = _gail_class()(
        wrap_train=lambda v: v,
        gen_reward=gen_reward,
        demonstrations=demos,
        demo_batch_size=10,
        venv=venv,
        gen_algo=PPO("MlpPolicy", venv, n_steps=16, batch_size=16),
        reward_net=net,
        allow_variable_horizon=True,
    )
    s, a, s2 = rng.normal(size=(64, 3)), rng.uniform(-2, 2, size=(64, 1)), rng.normal(size=(64, 3))
    done = np.zeros(64, bool)
    logits = net.predict(s, a, s2, done)
    given = trainer.venv_wrapped.reward_fn(s, a, s2, done)  # what the generator's env hands out
    expected = logits if gen_reward == "logit" else np.logaddexp(0, logits)
    np.testing.assert_allclose(given, expected, rtol=1e-5, atol=1e-6)
    assert logits.min() < -5  # where GAIL's reward is flat and the logit is not


@pytest.mark.parametrize(
    "setting, valid",
    [("gen_reward", "'gail' or 'logit'"), ("generator", "'ppo' or 'sac'"), ("discriminator", "'gail' or 'airl'")],
)
def test_an_unknown_choice_of_bia_is_refused(setting, valid):
    with pytest.raises(ValueError, match=f"{setting} must be {valid}, got 'wasserstein'"):
        make_attack("bia-ilfd", **{setting: "wasserstein"})


def test_imitation_steps_train_the_generator_that_long(bench, tmp_path, monkeypatch):
    import harness.configs as configs

    real = configs._load

    def load(name):
        table = real(name)
        if name == "budgets":
            table = {
                **table,
                "smoke": {**table["smoke"], "smoke": {**table["smoke"]["smoke"], "imitation_steps": 4096}},
            }
        return table

    monkeypatch.setattr(configs, "_load", load)
    rc, _, err = bench(
        "run",
        "--defense",
        "ppo",
        "--attacks",
        "bia-ilfd,sa-rl",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "2",
        "--no-progress",
        "--executor",
        "serial",
    )
    assert rc == 0, err
    steps = {
        r["attack"]: r["adversary"]["training"]["timesteps"]
        for r in iter_records(tmp_path / "results")
        if r["kind"] == "attack"
    }
    assert steps == {"bia-ilfd": 4096, "sa-rl": 2048}
