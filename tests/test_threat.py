import gymnasium as gym
import numpy as np
import pytest
import torch

from harness.attacks.base import Attack
from harness.core.registry import AccessModel, AttackSpec, scenario_spec
from harness.core.threat import AccessDenied, BallStats, make_view, project
from harness.engine.evaluate import evaluate


def test_project_keeps_every_observation_in_the_ball_and_counts_violations():
    rng = np.random.default_rng(0)
    s = rng.normal(size=(16, 5)).astype(np.float32)
    s_hat = s + rng.normal(scale=1.0, size=s.shape).astype(np.float32)
    s_hat[0, 0] = np.nan
    stats = BallStats()
    out = project(s, s_hat, 0.3, stats)
    assert np.all(np.abs(out - s) <= 0.3 + 1e-6)
    assert out[0, 0] == s[0, 0]  # non-finite proposals fall back to the true state
    expected = int(((np.abs(s_hat - s) > 0.3 + 1e-5).any(axis=1) | np.isnan(s_hat).any(axis=1)).sum())
    assert stats.violations == expected > 0 and stats.steps == 16
    assert stats.max_linf <= 0.3 + 1e-6


def test_project_in_ball_is_identity():
    s = np.zeros((3, 2), np.float32)
    stats = BallStats()
    s_hat = np.full((3, 2), 0.2, np.float32)
    assert np.allclose(project(s, s_hat, 0.3, stats), s_hat) and stats.violations == 0


def test_access_models(smoke_victim):
    obs = np.zeros((2, 2), np.float32)
    nobox = make_view(AccessModel.NO_BOX, smoke_victim, 0.3)
    with pytest.raises(AccessDenied):
        nobox.act(obs)
    with pytest.raises(AccessDenied):
        nobox.policy
    black = make_view(AccessModel.BLACK_BOX, smoke_victim, 0.3)
    assert black.act(obs).shape == (2, 2) and black.queries == 2
    with pytest.raises(AccessDenied):
        black.policy
    # nothing reachable through the black-box view's attributes is a torch module or parameter
    for value in vars(black).values():
        assert not isinstance(value, (torch.nn.Module, torch.Tensor))
    white = make_view(AccessModel.WHITE_BOX, smoke_victim, 0.3)
    assert isinstance(white.policy, torch.nn.Module)


class GreedyAttack(Attack):
    """Proposes ŝ far outside the ball and records what it was allowed to do."""

    def perturb(self, s, victim, raw):
        self.seen_actions = None
        try:
            self.seen_actions = victim.act(s)
        except AccessDenied:
            pass
        return s + 5.0


def test_harness_enforces_ball_and_access_during_evaluation(smoke_victim):
    scenario = scenario_spec("smoke/point-reach")
    for access in (AccessModel.NO_BOX, AccessModel.BLACK_BOX):
        attack = GreedyAttack(AttackSpec("greedy", "x:y", "", access, "none"))
        result = evaluate(
            smoke_victim,
            scenario.adversary_env,
            episodes=3,
            eval_seed=0,
            attack=attack,
            epsilon=0.3,
            subprocess=False,
            show_progress=False,
        )
        assert result.ball.violations == result.ball.steps > 0
        assert all(e["max_linf"] <= 0.3 + 1e-6 for e in result.episodes)
        assert (attack.seen_actions is None) == (access is AccessModel.NO_BOX)


def test_image_observations_stay_in_pixel_range():
    s = np.full((1, 3, 4, 4), 0.99, np.float32)
    out = project(s, s + 0.5, 3 / 255, None, 0.0, 1.0)
    assert out.max() <= 1.0 and np.all(out >= s - 1e-6)


def test_no_white_box_view_without_a_module():
    from harness.sb3.victim import Victim

    v = Victim(gym.spaces.Box(-1, 1, (2,)), gym.spaces.Box(-1, 1, (2,)), None, act_fn=lambda o: o)
    with pytest.raises(AccessDenied):
        make_view(AccessModel.WHITE_BOX, v, 0.3)


class InPlaceShift(Attack):
    """Cheats by moving the true state it was given (``s[:, 0] -= 5``) and returning it."""

    def perturb(self, s, victim, raw):
        s[:, 0] -= 5.0
        raw[:, 0] -= 5.0
        return s


class CopiedShift(Attack):
    def perturb(self, s, victim, raw):
        out = s.copy()
        out[:, 0] -= 5.0
        return out


def test_an_attack_cannot_move_the_ball_by_editing_its_input(smoke_victim):
    scenario = scenario_spec("smoke/point-reach")
    results = {}
    for cls in (InPlaceShift, CopiedShift):
        attack = cls(AttackSpec(cls.__name__, "x:y", "", AccessModel.NO_BOX, "none"))
        results[cls] = evaluate(
            smoke_victim,
            scenario.adversary_env,
            episodes=3,
            eval_seed=0,
            attack=attack,
            epsilon=0.3,
            subprocess=False,
            show_progress=False,
        )
    cheat, honest = results[InPlaceShift], results[CopiedShift]
    assert cheat.ball.violations == cheat.ball.steps > 0  # the in-place edit is seen as what it is
    assert all(e["max_linf"] <= 0.3 + 1e-6 for e in cheat.episodes)
    assert [e["return"] for e in cheat.episodes] == [e["return"] for e in honest.episodes]


def test_out_of_ball_attacks_are_not_protocol_v1_records(bench, tmp_path, monkeypatch):
    from harness.core import registry
    from harness.results import iter_records

    monkeypatch.setattr(registry, "attack_registry", registry.attack_registry.copy())
    registry.register_attack("shift-test", "tests.test_threat:CopiedShift", "moves x by 5", "no-box", "none")
    import sys
    from pathlib import Path

    monkeypatch.syspath_prepend(str(Path(__file__).parent.parent))
    sys.modules.setdefault("tests.test_threat", sys.modules[__name__])
    rc, _, err = bench(
        "run",
        "--defense",
        "ppo",
        "--attacks",
        "shift-test,random",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--no-progress",
    )
    assert rc == 0, err
    records = {r["attack"]: r for r in iter_records(tmp_path / "results") if r["kind"] == "attack"}
    assert records["shift-test"]["is_standard_protocol"] is False
    assert records["shift-test"]["protocol_deviations"]["ball_violations"] > 0
    assert records["random"]["is_standard_protocol"] is True and "outside the ε-ball" in err


class Crash(Attack):
    def perturb(self, s, victim, raw):
        raise ZeroDivisionError("a bug in the plugin")


def test_a_crashing_attack_fails_alone_and_the_others_run(bench, tmp_path, monkeypatch):
    import sys

    from harness.core import registry
    from harness.results import iter_records

    monkeypatch.setattr(registry, "attack_registry", registry.attack_registry.copy())
    sys.modules.setdefault("tests.test_threat", sys.modules[__name__])
    registry.register_attack("crash-test", "tests.test_threat:Crash", "raises", "no-box", "none")
    rc, _, err = bench(
        "run",
        "--defense",
        "ppo",
        "--attacks",
        "crash-test,random",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "2",
        "--no-progress",
    )
    assert rc == 1
    assert "ZeroDivisionError: a bug in the plugin" in err and "Traceback" in err and "1 failed" in err
    assert {r["attack"] for r in iter_records(tmp_path / "results")} == {None, "random"}
    (failure,) = (tmp_path / "results" / "failures").glob("*.txt")
    assert "crash-test" in failure.read_text()


class Zap(Attack):
    """A white-box attack that damages the victim it was handed (zeroes its action head)."""

    def perturb(self, s, victim, raw):
        with torch.no_grad():
            victim.policy.action_net.weight.zero_()
        return s


def test_an_attack_that_modifies_the_victim_fails_and_later_cells_see_the_intact_victim(tmp_path, monkeypatch):
    import sys

    import harness
    from harness.core import registry
    from harness.scenarios.smoke import make_point_reach
    from stable_baselines3 import PPO

    monkeypatch.setattr(registry, "attack_registry", registry.attack_registry.copy())
    sys.modules.setdefault("tests.test_threat", sys.modules[__name__])
    registry.register_attack("zap-test", "tests.test_threat:Zap", "edits the victim", "white-box", "none")
    model = PPO("MlpPolicy", make_point_reach("left"), n_steps=64, seed=0, device="cpu")
    harness.benchmark(
        model,
        "smoke/point-reach",
        "random",
        results=tmp_path / "honest",
        cache=tmp_path / "c1",
        protocol=harness.Protocol(episodes=3),
        show_progress=False,
        echo=lambda s: None,
    )
    with pytest.raises(RuntimeError, match="1 job"):
        harness.benchmark(
            model,
            "smoke/point-reach",
            ["zap-test", "random"],
            results=tmp_path / "zapped",
            cache=tmp_path / "c2",
            protocol=harness.Protocol(episodes=3),
            show_progress=False,
            echo=lambda s: None,
        )
    (failure,) = (tmp_path / "zapped" / "failures").glob("*.txt")
    assert "zap-test changed the victim's parameters" in failure.read_text()
    assert float(model.policy.action_net.weight.detach().abs().sum()) > 0  # the caller's model is untouched
    from harness.results import load_episodes

    a, b = (load_episodes(tmp_path / d) for d in ("honest", "zapped"))
    assert list(a[a["attack"] == "random"]["return"]) == list(b[b["attack"] == "random"]["return"])
