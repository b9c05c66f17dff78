"""Does a PPO recipe learn a Meta-World task?  The victim's success curve in its own task.

A victim is only a victim if it does its task; ``ppo.toml``'s family recipe does not learn every
Meta-World task in the quick budget.  This script trains the recipe on one task (the family's,
then its ``[task.<name>]`` table, then the overrides given here, as the harness does), and every
``--every`` steps evaluates the deterministic policy on 10 episodes of the task (reset seeds
100-109), printing the mean return and success rate: the curve that judges a per-task recipe
before it goes into ``ppo.toml``.  Envs step in this process (one core), so two recipes can be
compared side by side on two cores.

    python benchmarks/victim_curve.py drawer-open --steps 300000 [--every 50000] [KEY=JSON ...]
    python benchmarks/victim_curve.py drawer-open log_std_init=0.0 ent_coef=0.01

``--scripted`` instead runs Meta-World's scripted policy for the task (is the task solvable in the
harness's env at all?).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def evaluate(env_fn, act, episodes: int = 10) -> tuple[float, float]:
    env = env_fn()
    returns, successes = [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=100 + i)
        ret, success = 0.0, 0.0
        for _ in range(500):
            obs, r, terminated, truncated, info = env.step(act(obs))
            ret, success = ret + r, max(success, info["success"])
            if terminated or truncated:
                break
        returns.append(ret)
        successes.append(success)
    return float(np.mean(returns)), float(np.mean(successes))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("task", help="a Meta-World task, e.g. drawer-open")
    p.add_argument("overrides", nargs="*", help="KEY=JSON overrides of the recipe (e.g. log_std_init=0.0)")
    p.add_argument("--steps", type=int, default=300_000)
    p.add_argument("--every", type=int, default=50_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scripted", action="store_true", help="Meta-World's scripted policy instead of PPO")
    args = p.parse_args()

    from harness.scenarios.metaworld import make_metaworld

    def env_fn():
        return make_metaworld(args.task)

    if args.scripted:
        from metaworld.policies import ENV_POLICY_MAP

        policy = ENV_POLICY_MAP[f"{args.task}-v3"]()
        ret, success = evaluate(env_fn, lambda o: np.clip(policy.get_action(o), -1, 1))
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
    hp = ppo_hyperparameters("metaworld", overrides, args.task)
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
                ret, success = evaluate(env_fn, act)
                print(
                    f"{args.task} [{label}] {self.num_timesteps:>8,} steps: return {ret:7.1f} success "
                    f"{success:.2f} ({time.perf_counter() - start:.0f} s)",
                    flush=True,
                )
            return True

    model.learn(args.steps, callback=Curve())


if __name__ == "__main__":
    main()
