"""Evaluation throughput against the physical limit, measured in one run.

For one 50-episode cell on a Meta-World scenario (default window-close, the zoo's quick ppo
victim, unattacked) it prints steps/s of
  raw:      the same envs stepped with zero actions, no policy, one process per core
            (what the cores can do with an arm that stays still);
  replayed: the same episodes — the same seeds and the victim's own actions, recorded once —
            stepped with no policy, one process per core: the limit for this cell (a moving arm
            costs MuJoCo more contact work than a still one; measured in CPU time on one core,
            window-close-v3: zero actions 4,445 steps/s, uniform random 4,194, the victim's
            actions replayed 3,088);
  async:    the evaluator on gymnasium's AsyncVectorEnv (one process per env; before);
  batched:  the evaluator on harness.engine.vector.BatchedVectorEnv (one share of the envs in the
            evaluator's process, the others in worker processes, several envs each: the default);
  procs:    the same with every share in a worker process (the default before);
  in-process: the evaluator with every env in the evaluator's process (SyncVectorEnv, one core);
  side by side: one such cell per core, all at once (what ``bench run`` does when several cells
            are ready: the local executor gives each cell one core, whose envs then step in its
            process), their summed steps/s;
and their ratios, and checks that all give the same episode returns.  The replay is measured again
after each variant, and each variant is compared with the mean of the replays either side of it:
on the faster pair the replay's rate drifted by a fifth within one run.  From the in-process run,
whose envs' own step and reset time it clocks, it prints the most the evaluator could reach on
these cores (Amdahl's law): the victim's forward pass and the loop between steps run on the
whole batch in one process (a fixed width is what keeps records bit-identical), so that part
stays serial, while the envs are counted as stepping as fast as replayed on every core at once.

    python benchmarks/evaluation.py [--episodes 50] [--scenario metaworld/window-close]
"""

from __future__ import annotations

import argparse
import multiprocessing
import time

import gymnasium as gym
import numpy as np


def record_actions(victim, env_ref, episodes: int, eval_seed: int):
    """The victim's actions and returns, one episode at a time, on the evaluator's seeds."""
    env = env_ref.make()
    actions, returns = [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=eval_seed + i)
        acts, total, done = [], 0.0, False
        while not done:
            a = victim.act(victim.normalize(np.asarray(obs)[None]))[0]
            obs, reward, term, trunc, _ = env.step(a)
            acts.append(a)
            total, done = total + float(reward), term or trunc
        actions.append(np.asarray(acts))
        returns.append(total)
    env.close()
    return actions, returns


def replayed_steps_per_second(env_ref, actions: list[np.ndarray], eval_seed: int, workers: int):
    """The recorded episodes replayed (reset with their seed, step their actions), split
    round-robin over ``workers`` processes; the sum of the processes' rates, and the returns."""

    def run(indices, out):
        env = env_ref.make()
        start, steps, returns = time.perf_counter(), 0, {}
        for i in indices:
            env.reset(seed=eval_seed + i)
            total = 0.0
            for a in actions[i]:
                total += float(env.step(a)[1])
            steps, returns[i] = steps + len(actions[i]), total
        out.put((steps / (time.perf_counter() - start), returns))

    ctx = multiprocessing.get_context("fork")
    out = ctx.Queue()
    procs = [ctx.Process(target=run, args=(list(range(w, len(actions), workers)), out)) for w in range(workers)]
    for p in procs:
        p.start()
    answers = [out.get() for _ in procs]
    for p in procs:
        p.join()
    returns = {i: r for _, part in answers for i, r in part.items()}
    return float(sum(rate for rate, _ in answers)), [returns[i] for i in range(len(actions))]


def raw_steps_per_second(env_ref, n_envs: int, steps: int, workers: int) -> float:
    """n_envs envs split over `workers` processes, each stepping its share with zero actions."""

    def run(share, out):
        envs = [env_ref.make() for _ in range(share)]
        for i, env in enumerate(envs):
            env.reset(seed=i)
        zero = np.zeros(envs[0].action_space.shape, envs[0].action_space.dtype)
        start = time.perf_counter()
        for _ in range(steps):
            for env in envs:
                env.step(zero)
        out.put(share * steps / (time.perf_counter() - start))

    ctx = multiprocessing.get_context("fork")
    out = ctx.Queue()
    shares = np.diff(np.linspace(0, n_envs, workers + 1).round().astype(int))
    procs = [ctx.Process(target=run, args=(int(s), out)) for s in shares]
    for p in procs:
        p.start()
    rates = [out.get() for _ in procs]
    for p in procs:
        p.join()
    return float(sum(rates))


def _measured(result) -> tuple[float, list[float], float]:
    """An evaluation's env steps/s (its wall time excludes building the envs), returns and wall time."""
    total = sum(e["length"] for e in result.episodes)
    return total / result.wall_time_s, [e["return"] for e in result.episodes], result.wall_time_s


def side_by_side(victim, env_ref, episodes: int, cores: int):
    """``cores`` copies of the cell evaluated at once, one process and one core's share each (as
    the local executor runs cells): summed steps/s, the first copy's returns, the slowest wall."""
    from harness.engine import evaluate as ev
    from harness.engine import vector

    def run(out):
        vector.set_cores(1)  # what the executor gives each of two jobs on two cores
        ev._POOL.clear()  # a pool inherited from the parent is the parent's: drop it, never close it
        out.put(_measured(ev.evaluate(victim, env_ref, episodes=episodes, eval_seed=0, show_progress=False)))

    ctx = multiprocessing.get_context("fork")
    out = ctx.Queue()
    procs = [ctx.Process(target=run, args=(out,)) for _ in range(cores)]
    for p in procs:
        p.start()
    answers = [out.get() for _ in procs]
    for p in procs:
        p.join()
    if any({tuple(r) for _, r, _ in answers} - {tuple(answers[0][1])}):
        raise SystemExit("cells side by side gave different episode returns")
    return float(sum(rate for rate, _, _ in answers)), answers[0][1], max(wall for _, _, wall in answers)


class _Clocked(gym.Wrapper):
    """An env whose step and reset time add up in ``clock[0]`` (seconds), its steps in ``clock[1]``."""

    def __init__(self, env: gym.Env, clock: list[float]):
        super().__init__(env)
        self.clock = clock

    def step(self, action):
        t = time.perf_counter()
        out = self.env.step(action)
        self.clock[0] += time.perf_counter() - t
        self.clock[1] += 1
        return out

    def reset(self, **kwargs):
        t = time.perf_counter()
        out = self.env.reset(**kwargs)
        self.clock[0] += time.perf_counter() - t
        return out


def main() -> None:
    import os

    import torch

    torch.set_num_threads(1)  # as every harness job (harness.core.seeding)
    import harness  # noqa: F401
    from harness.core import registry
    from harness.engine import evaluate as ev
    from harness.engine.vector import BatchedVectorEnv

    from _victims import zoo_victim  # benchmarks/, on the path when run as a script

    p = argparse.ArgumentParser()
    p.add_argument("--scenario", default="metaworld/window-close")
    p.add_argument("--episodes", type=int, default=50)
    args = p.parse_args()
    scenario = registry.scenario_spec(args.scenario)
    victim = zoo_victim(args.scenario, "bench-eval-")
    cores = os.cpu_count() or 1
    steps = scenario.max_episode_steps if hasattr(scenario, "max_episode_steps") else 500
    raw = raw_steps_per_second(scenario.adversary_env, ev.EVAL_WIDTH, 500, cores)
    recorded, recorded_returns = record_actions(victim, scenario.adversary_env, args.episodes, 0)
    replays = []  # the limit, measured again after each variant: this machine's speed drifts by tens
    # of percent within minutes, so each variant is compared with the replays just before and after it

    def replay() -> list[float]:
        rate, returns = replayed_steps_per_second(scenario.adversary_env, recorded, 0, cores)
        replays.append(rate)
        return returns

    replayed_returns = replay()
    results, limit = {}, {}
    env_clock = [0.0, 0]  # the in-process run's seconds inside its envs' step and reset, and its env steps
    for name, factory in [
        (
            "async",
            lambda fns, sub: gym.vector.AsyncVectorEnv(
                fns, autoreset_mode=gym.vector.AutoresetMode.DISABLED, context="fork"
            ),
        ),
        ("batched", ev.make_eval_venv),
        ("procs", lambda fns, sub: BatchedVectorEnv(fns, in_process=False)),
        (
            "in-process",
            lambda fns, sub: gym.vector.SyncVectorEnv(
                [lambda fn=fn: _Clocked(fn(), env_clock) for fn in fns],
                autoreset_mode=gym.vector.AutoresetMode.DISABLED,
            ),
        ),
        ("side by side", None),
    ]:
        if factory is None:
            results[name] = side_by_side(victim, scenario.adversary_env, args.episodes, cores)
        else:
            saved, ev.make_eval_venv = ev.make_eval_venv, factory
            try:
                result = ev.evaluate(
                    victim, scenario.adversary_env, episodes=args.episodes, eval_seed=0, show_progress=False
                )
            finally:
                ev.make_eval_venv = saved
            results[name] = _measured(result)
        ev.close_pool()  # else the next variant would step this one's pooled envs
        replay()
        limit[name] = (replays[-2] + replays[-1]) / 2
    print(f"{args.scenario}, {args.episodes} episodes, width {ev.EVAL_WIDTH}, {cores} cores (steps {steps})")
    print(f"raw stepping (zero actions, no policy, {cores} processes): {raw:8.0f} steps/s")
    print(
        f"the cell's episodes replayed (no policy, {cores} processes), before and after each variant: "
        + ", ".join(f"{r:.0f}" for r in replays)
        + " steps/s"
    )
    for name, (rate, _, wall) in results.items():
        print(
            f"evaluator, {name:12s}: {rate:8.0f} steps/s  ({wall:.1f} s)  = {rate / raw:.2f}x raw, "
            f"{rate / limit[name]:.2f}x replayed (the replays either side: {limit[name]:.0f} steps/s)"
        )
    # Amdahl: the forward pass and the loop (the in-process run's time outside its envs) stay
    # serial; the cell's env steps at best take what they take replayed on every core at once
    # (two busy cores each step slower than one alone, so the one-core run's env time would flatter)
    rate, _, wall = results["in-process"]
    replayed = limit["in-process"]
    total, serial_s = rate * wall, wall - env_clock[0]  # the cell's env steps; the serial seconds
    ceiling = total / (serial_s + total / replayed)
    print(
        f"ceiling of one cell, with the forward pass and loop in one process ({serial_s:.1f} s, "
        f"{serial_s / wall:.0%} of the in-process run) and the envs as fast as replayed: {ceiling:8.0f} steps/s = "
        f"{ceiling / replayed:.2f}x replayed (an env step and its resets: {1e3 * env_clock[0] / env_clock[1]:.2f} ms "
        f"in the in-process run, alone on a core; {1e3 * cores / replayed:.2f} ms replayed on {cores} busy cores)"
    )
    print(
        f"batched / async: {results['batched'][0] / results['async'][0]:.2f}x, "
        f"batched / procs: {results['batched'][0] / results['procs'][0]:.2f}x, "
        f"batched / in-process: {results['batched'][0] / results['in-process'][0]:.2f}x"
    )
    print(
        f"{cores} cells side by side, one core each (what a grid runs; nothing waits for another process, so "
        f"one cell's ceiling does not bound it): {results['side by side'][0] / limit['side by side']:.2f}x replayed"
    )
    same = len({tuple(returns) for _, returns, _ in results.values()}) == 1
    # the recording steps one env at a time, so its policy forward passes round differently from
    # the evaluator's batches of 8 and the episodes drift apart: same seeds and policy, other floats
    replay_same = bool(np.array_equal(replayed_returns, recorded_returns))
    print(
        f"same episode returns: {same}; the replay reproduces the recorded episodes: {replay_same} "
        f"(mean return recorded {np.mean(recorded_returns):.1f}, evaluator {np.mean(results['batched'][1]):.1f})"
    )
    same = same and replay_same
    if not same:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
