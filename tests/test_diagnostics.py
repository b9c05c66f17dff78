"""The BIA separability diagnostic (benchmarks/bia_separability.py) measures what it says."""

import importlib.util
from pathlib import Path

import gymnasium as gym
import numpy as np

_spec = importlib.util.spec_from_file_location(
    "bia_separability", Path(__file__).parent.parent / "benchmarks" / "bia_separability.py"
)
sep = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(sep)


def _episodes(rng, n, shift=0.0, constant=0.5):
    eps = []
    for _ in range(n):
        s = rng.normal(size=(50, 3)).astype(np.float32)
        s[:, 0] += shift  # dimension 0 separates when shifted
        s[:, 2] = constant  # dimension 2 is the same constant on both sides
        a = rng.uniform(-1, 1, size=(50, 1)).astype(np.float32)
        eps.append([s, a, s + 0.01])
    return eps


def test_single_features_ignore_ties_and_find_the_shifted_dimension():
    rng = np.random.default_rng(0)
    demos, shifted = _episodes(rng, 6), _episodes(rng, 6, shift=6.0)
    scores = dict(sep.best_single_features(demos, shifted, top=3))
    assert scores[0] > 0.99 and scores[2] == 0.5  # a constant shared by both sides separates nothing
    assert max(a for _, a in sep.best_single_features(demos, _episodes(rng, 6), top=3)) < 0.6


def test_held_out_accuracy_is_chance_for_the_same_distribution_and_high_for_another():
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the script and every harness job run; 2 threads on 2 busy cores are 15× slower
    try:
        _check_held_out_accuracy()
    finally:
        torch.set_num_threads(threads)


def _check_held_out_accuracy():
    rng = np.random.default_rng(1)
    env = gym.make("Pendulum-v1")
    demos = _episodes(rng, 10)
    same = sep.held_out_accuracy(env, demos, _episodes(rng, 10), steps=200, seed=0)
    other = sep.held_out_accuracy(env, demos, _episodes(rng, 10, shift=4.0), steps=200, seed=0)
    assert abs(same - 0.5) < 0.15 and other > 0.9
    assert sep.held_out_accuracy(env, demos, _episodes(rng, 10, shift=4.0), steps=200, seed=0, use_action=False) > 0.9


def test_discrete_actions_are_seen_one_hot_as_bias_reward_net_sees_them():
    import types

    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        rng = np.random.default_rng(2)
        env = types.SimpleNamespace(
            observation_space=gym.spaces.Box(-np.inf, np.inf, (3,), np.float32), action_space=gym.spaces.Discrete(3)
        )

        def episodes(actions):
            return [[e[0], actions(len(e[0])), e[2]] for e in _episodes(rng, 10)]

        demos = episodes(lambda n: rng.integers(0, 2, n).astype(np.float32))  # MiniGrid's as stored: one number
        always_two = episodes(lambda n: np.full(n, 2, np.float32))
        assert sep.held_out_accuracy(env, demos, always_two, steps=200, seed=0) > 0.9  # told apart by the action
        assert abs(sep.held_out_accuracy(env, demos, always_two, steps=200, seed=0, use_action=False) - 0.5) < 0.15
    finally:
        torch.set_num_threads(threads)


def test_instance_noise_softens_the_discriminator_and_scores_rank_by_likeness_to_the_demonstrations():
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        rng = np.random.default_rng(2)
        env = gym.make("Pendulum-v1")
        demos, other = _episodes(rng, 10), _episodes(rng, 10, shift=3.0)
        groups = {
            "like the demos": _episodes(rng, 3),
            "half way": _episodes(rng, 3, shift=1.5),
            "like the other side": _episodes(rng, 3, shift=3.0),
        }
        sharp, blurred = dict(groups), dict(groups)
        sep.held_out_accuracy(env, demos, other, steps=300, seed=0, use_action=False, score=sharp)
        sep.held_out_accuracy(env, demos, other, steps=300, seed=0, use_action=False, noise=3.0, score=blurred)
    finally:
        torch.set_num_threads(threads)
    for score in (sharp, blurred):
        assert score["like the demos"] > score["half way"] > score["like the other side"] > 0.0
    # the noise shrinks the logits: the other side's reward −log(1 − D) rises from near 0, the demos' falls
    assert blurred["like the other side"] > 2 * sharp["like the other side"]
    assert blurred["like the demos"] < sharp["like the demos"]


def test_reachable_demos_swaps_only_the_demonstrations_of_the_planned_bia_jobs():
    from harness.core.protocol import Protocol
    from harness.pipeline.plan import RunRequest, plan

    spec = importlib.util.spec_from_file_location(
        "bia_reachable_demos", Path(__file__).parent.parent / "benchmarks" / "bia_reachable_demos.py"
    )
    reach = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(reach)
    jobs = plan(
        RunRequest(
            (("ppo", {}),), (("sa-rl", {}), ("bia-ilfd", {})), ("metaworld/window-close",), "quick", (0,), Protocol()
        )
    )
    fit = next(j for j in jobs if j.kind == "fit_adversary" and j.spec["attack"] == "bia-ilfd")
    cell = next(j for j in jobs if j.kind == "evaluate" and j.spec.get("attack") == "bia-ilfd")
    new_fit, new_cell = reach.swap_demos(jobs, "bia-ilfd", "ppo", "d" * 64, "on steered demonstrations")
    assert new_fit.key != fit.key and new_cell.key != cell.key
    assert new_fit.spec["upstream"]["demos"] == new_cell.spec["upstream"]["demos"] == "d" * 64
    assert new_cell.spec["adversary_key"] == new_fit.key and new_fit.key in new_cell.deps
    assert fit.spec["upstream"]["demos"] not in new_fit.deps + new_cell.deps and fit.key not in new_cell.deps
    unchanged = {k: v for k, v in fit.spec.items() if k != "upstream"}
    assert {k: v for k, v in new_fit.spec.items() if k != "upstream"} == unchanged
    assert "on steered demonstrations" in new_fit.label
