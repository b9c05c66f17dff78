"""Does a PPO recipe learn a task?  The victim's curve in its own task (Meta-World or MuJoCo).

A victim is only a victim if it does its task; ``ppo.toml``'s family recipes do not learn every
task in the quick budget.  This script trains the recipe on one task (the family's, then its
``[task.<name>]`` table, then the overrides given here, as the harness does), and every
``--every`` steps evaluates the deterministic policy on 10 episodes of the task (reset seeds
100-109), printing the mean return and success rate, or, in MuJoCo, which has no success flag,
the mean episode length (short where the body falls or flips): the curve that judges a per-task
recipe before it goes into ``ppo.toml``.  A task is a Meta-World task (``drawer-open``) or a
gymnasium MuJoCo id (``Ant-v5``), as those tables name them.  Envs step in this process (one
core), so two recipes can be compared side by side on two cores.

    python benchmarks/victim_curve.py drawer-open --steps 300000 [--every 50000] [KEY=JSON ...]
    python benchmarks/victim_curve.py drawer-open log_std_init=0.0 ent_coef=0.01
    python benchmarks/victim_curve.py Ant-v5 --steps 500000 log_std_init=-2.0

``--scripted`` instead runs Meta-World's scripted policy for the task (is the task solvable in the
harness's env at all?).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def is_mujoco(task: str) -> bool:
    """A gymnasium id (``Ant-v5``) rather than a Meta-World task name (``drawer-open``)."""
    return task[:1].isupper()


def evaluate(env_fn, act, episodes: int = 10) -> tuple[float, float, float]:
    """Mean return, success rate (NaN without a success flag) and episode length over seeded episodes."""
    env = env_fn()
    returns, successes, lengths = [], [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=100 + i)
        ret, success, t = 0.0, np.nan, 0
        while True:
            obs, r, terminated, truncated, info = env.step(act(obs))
            ret, t = ret + r, t + 1
            if "success" in info:
                success = max(0.0 if np.isnan(success) else success, info["success"])
            if terminated or truncated:
                break
        returns.append(ret)
        successes.append(success)
        lengths.append(t)
    return float(np.mean(returns)), float(np.mean(successes)), float(np.mean(lengths))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("task", help="a Meta-World task (drawer-open) or a gymnasium MuJoCo id (Ant-v5)")
    p.add_argument("overrides", nargs="*", help="KEY=JSON overrides of the recipe (e.g. log_std_init=0.0)")
    p.add_argument("--steps", type=int, default=300_000)
    p.add_argument("--every", type=int, default=50_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scripted", action="store_true", help="Meta-World's scripted policy instead of PPO")
    args = p.parse_intermixed_args()  # KEY=JSON overrides may follow the options

    family = "mujoco" if is_mujoco(args.task) else "metaworld"
    if family == "mujoco":
        from harness.scenarios.mujoco import make_mujoco

        def env_fn():
            return make_mujoco(args.task)
    else:
        from harness.scenarios.metaworld import make_metaworld

        def env_fn():
            return make_metaworld(args.task)

    if args.scripted:
        from metaworld.policies import ENV_POLICY_MAP

        policy = ENV_POLICY_MAP[f"{args.task}-v3"]()
        ret, success, _ = evaluate(env_fn, lambda o: np.clip(policy.get_action(o), -1, 1))
        print(f"{args.task} scripted policy: return {ret:.1f} success {success:.2f}")
        return

    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv

    from harness.core.protocol import Protocol
    from harness.sb3.build import ppo_hyperparameters, ppo_kwargs
    from harness.sb3.normalization import FlooredVecNormalize

    torch.set_num_threads(1)
    overrides = {k: json.loads(v) for k, v in (o.split("=", 1) for o in args.overrides)}
    hp = ppo_hyperparameters(family, overrides, args.task)
    protocol = Protocol()
    venv = make_vec_env(env_fn, n_envs=hp["n_envs"], seed=args.seed, vec_env_cls=DummyVecEnv)
    venv = FlooredVecNormalize(
        venv,
        std_floor=protocol.obs_std_floor,
        norm_obs=hp["norm_obs"],
        norm_reward=hp["norm_reward"],
        clip_obs=protocol.obs_clip,
        gamma=hp["gamma"],
    )
    model = PPO(**ppo_kwargs(hp, venv, args.seed))
    start = time.perf_counter()
    label = " ".join(args.overrides) or "recipe as in ppo.toml"

    def act(obs):
        normalized = venv.normalize_obs(obs[None].astype(np.float32))
        return model.predict(normalized, deterministic=True)[0][0]

    class Curve(BaseCallback):
        def __init__(self):
            super().__init__()
            self.next = args.every

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next:
                self.next += args.every
                ret, success, length = evaluate(env_fn, act)
                judged = f"length {length:6.1f}" if np.isnan(success) else f"success {success:.2f}"
                print(
                    f"{args.task} [{label}] {self.num_timesteps:>8,} steps: return {ret:7.1f} {judged} "
                    f"({time.perf_counter() - start:.0f} s)",
                    flush=True,
                )
            return True

    model.learn(args.steps, callback=Curve())


if __name__ == "__main__":
    main()
