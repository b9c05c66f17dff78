import numpy as np

from harness.core.registry import make_attack, scenario_spec
from harness.engine.evaluate import evaluate


def test_episode_seeds_do_not_depend_on_worker_count(smoke_victim):
    env = scenario_spec("smoke/point-reach").adversary_env
    runs = [evaluate(smoke_victim, env, episodes=7, eval_seed=100, attack=make_attack("random"),
                     epsilon=0.3, attack_seed=1, workers=w, subprocess=False, show_progress=False)
            for w in (1, 3)]
    assert [e["seed"] for e in runs[0].episodes] == list(range(100, 107))
    # each episode's dynamics are fixed by its seed; the random attack's noise stream is
    # consumed in a worker-dependent order, so compare the clean evaluation.  Batched and
    # single-row matmuls round differently in the last bits, hence allclose.
    clean = [evaluate(smoke_victim, env, episodes=7, eval_seed=100, workers=w, subprocess=False,
                      show_progress=False) for w in (1, 3)]
    assert np.allclose([e["return"] for e in clean[0].episodes], [e["return"] for e in clean[1].episodes],
                       rtol=1e-6)


def test_records_raw_rewards(smoke_victim):
    """The evaluator's return equals a hand rollout's sum of raw env rewards."""
    scenario = scenario_spec("smoke/point-reach")
    result = evaluate(smoke_victim, scenario.victim_env, episodes=2, eval_seed=5, subprocess=False,
                      show_progress=False)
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
    """Real Meta-World, AsyncVectorEnv workers, success flag read from info."""
    import gymnasium as gym

    from harness.sb3.victim import Victim

    scenario = scenario_spec("metaworld/window-close")
    still = Victim(gym.spaces.Box(-np.inf, np.inf, (39,)), gym.spaces.Box(-1, 1, (4,)), None,
                   act_fn=lambda o: np.zeros((len(o), 4), np.float32))
    result = evaluate(still, scenario.adversary_env, episodes=3, eval_seed=0, workers=2,
                      success_key=scenario.success, show_progress=False)
    assert [e["length"] for e in result.episodes] == [500] * 3
    assert all(e["success"] is False for e in result.episodes)
    assert len({round(e["return"], 6) for e in result.episodes}) == 3  # seeds pick different task variants
