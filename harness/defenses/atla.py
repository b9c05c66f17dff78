"""ATLA-PPO (Zhang et al. 2021, "Robust RL on state observations with learned optimal
adversary"), one of the paper's defense baselines: the victim trains against an adversary that
trains against it.

Each iteration (as in ATLA's public code):

0. ε ramps linearly from 0 to its value over the first ``eps_ramp`` of the iterations (as the
   smoothing defenses' does; measured at the quick budget on window-open, a full-ε adversary from
   the first update left the victim at a clean reward of 861 ± 929, PPO's is 4413);
1. one victim PPO update, on a rollout collected with every observation falsified by the current
   adversary, ŝ = s + ε·tanh(a) (a Gaussian policy with one output per observation dimension),
   projected into the ε-ball around the victim's normalised state — the space where the
   protocol measures ε;
2. ``adv_updates`` adversary PPO updates (default 1: the paper's 1:1 ratio), each on a fresh
   rollout of M̂ (:mod:`harness.engine.mhat`) with the current victim inside (acting as it does
   in training, sampling its actions) and the negative victim reward, normalised as SB3's
   VecNormalize normalises rewards.

The adversary in use at the end of training is saved beside the victim (``adversary.zip``).
Settings and the paper's search space are data (``harness/configs/atla.toml``).
"""

from __future__ import annotations

import json
import logging
import time
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecNormalize

from harness.configs import hyperparameters
from harness.core.errors import ConfigError
from harness.core.progress import bar
from harness.core.seeding import seed_everything
from harness.core.threat import project
from harness.defenses.base import TrainContext
from harness.defenses.ppo import PPODefense
from harness.defenses.smoothing.algorithm import SmoothedPPO
from harness.engine.mhat import MHatVecEnv
from harness.sb3.build import make_train_venv, ppo_kwargs
from harness.sb3.checkpoint import Checkpoint, Resumed, model_state, restore_model
from harness.sb3.normalization import FlooredVecNormalize, ObsNormalizer
from harness.sb3.victim import parameter_digest

log = logging.getLogger("harness")


class TanhActions(VecEnvWrapper):
    """The adversary's Gaussian action squashed into (-1, 1) before M̂ scales it by ε.  Its action
    space is [-4, 4] (SB3 needs finite bounds and clips sampled actions to them): a [-1, 1] space
    would cap the perturbation at tanh(1)·ε ≈ 0.76ε; tanh(4) = 0.9993."""

    BOUND = 4.0

    def __init__(self, venv: VecEnv):
        shape = venv.action_space.shape
        super().__init__(venv, action_space=gym.spaces.Box(-self.BOUND, self.BOUND, shape, np.float32))

    def reset(self):
        return self.venv.reset()

    def step_async(self, actions: np.ndarray) -> None:
        self.venv.step_async(np.tanh(actions))

    def step_wait(self):
        return self.venv.step_wait()


class AdversaryObservations(VecEnvWrapper):
    """The victim's training env under the current adversary: every observation the victim sees
    is ŝ = project(s, s + ε·tanh(a)), a ~ adversary(s) (sampled, as in training)."""

    def __init__(self, venv: VecEnv, epsilon: float):
        super().__init__(venv)
        self.epsilon = epsilon
        self.falsify = None  # s -> proposed ŝ (the current adversary's), set once the adversary exists
        self.max_linf = 0.0  # the largest ‖ŝ − s‖∞ the victim saw since the last read (:meth:`take_max_linf`)

    def perturb(self, s: np.ndarray) -> np.ndarray:
        if self.falsify is None:
            return s
        s_hat = project(s, self.falsify(s, self.epsilon), self.epsilon)
        self.max_linf = max(self.max_linf, float(np.abs(s_hat - s).max()))
        return s_hat

    def take_max_linf(self) -> float:
        value, self.max_linf = self.max_linf, 0.0
        return value

    def reset(self):
        return self.perturb(self.venv.reset())

    def step_async(self, actions: np.ndarray) -> None:
        self.venv.step_async(actions)

    def step_wait(self):
        obs, reward, done, infos = self.venv.step_wait()
        return self.perturb(obs), reward, done, infos


def negated_mhat(ctx: TrainContext, n_envs: int, victim_act, normalize, epsilon: float) -> MHatVecEnv:
    """M̂ over the victim's task with the current victim inside, its reward the negative victim reward."""
    return MHatVecEnv.for_scenario(
        make_train_venv(ctx.scenario, n_envs, ctx.seed + 1, ctx.env_ref),
        ctx.scenario,
        victim_act,
        normalize,
        epsilon,
        reward_fn=lambda s, a, s2, r: -r,
    )


def adversary_env(ctx: TrainContext, n_envs: int, victim_act, normalize, epsilon: float) -> VecEnv:
    """The adversary's MDP: :func:`negated_mhat`, its Gaussian action tanh-squashed."""
    return TanhActions(negated_mhat(ctx, n_envs, victim_act, normalize, epsilon))


class ATLADefense(PPODefense):
    """``atla-ppo``: alternating victim and adversary PPO updates (module docstring)."""

    SETTINGS = ("epsilon", "eps_ramp", "adv_updates", "adv_lr", "adv_log_std_init")

    def __init__(self, spec, **config: Any):
        super().__init__(spec, **config)
        self.atla_settings()  # typed and range-checked before any job runs

    @classmethod
    def settings(cls) -> set[str]:
        return set(cls.SETTINGS)

    def atla_settings(self) -> dict[str, Any]:
        values = {
            "epsilon": None,
            **hyperparameters("atla", "default"),
            **{k: v for k, v in self.config.items() if k in self.SETTINGS},
        }
        checks = {
            "epsilon": lambda v: v is None or (isinstance(v, (int, float)) and 0 < v < float("inf")),
            "adv_updates": lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 1,
            "adv_lr": lambda v: isinstance(v, (int, float)) and 0 < v < 1,
            "adv_log_std_init": lambda v: isinstance(v, (int, float)),
            "eps_ramp": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and 0 <= v <= 1,
        }
        for key, ok in checks.items():
            if not ok(values[key]):
                raise ConfigError(
                    f"{self.spec.id}: {key} = {values[key]!r} is not valid "
                    "(epsilon > 0 or unset, 0 ≤ eps_ramp ≤ 1, adv_updates a whole number ≥ 1, "
                    "0 < adv_lr < 1)"
                )
        return values

    def cache_config(self, scenario) -> dict[str, Any]:
        return {**super().cache_config(scenario), "atla": self.atla_settings()}

    def adversary_env(self, ctx: TrainContext, n_envs: int, victim, victim_act, normalize, epsilon: float) -> VecEnv:
        """The adversary's MDP (ATLA: M̂ with a tanh-squashed Gaussian action)."""
        return adversary_env(ctx, n_envs, victim_act, normalize, epsilon)

    def falsifier(self, adversary, victim):
        """What the victim's rollouts see: ŝ = s + ε·tanh(a), a sampled from the adversary."""

        def falsify(s: np.ndarray, epsilon: float) -> np.ndarray:
            a, _ = adversary.predict(s, deterministic=False)
            return s + epsilon * np.tanh(a).reshape(s.shape)

        return falsify

    def train(self, ctx: TrainContext) -> dict[str, Any]:
        seed_everything(ctx.seed)
        cfg = self.atla_settings()
        epsilon = cfg["epsilon"] or ctx.protocol.epsilon_for(ctx.scenario.image_obs)
        hp = self.hyperparameters(ctx.scenario)
        norm = FlooredVecNormalize(
            make_train_venv(ctx.scenario, hp["n_envs"], ctx.seed, ctx.env_ref),
            std_floor=ctx.protocol.obs_std_floor,
            norm_obs=hp["norm_obs"] and not ctx.scenario.image_obs,
            norm_reward=hp["norm_reward"],
            clip_obs=ctx.protocol.obs_clip,
            gamma=hp["gamma"],
        )
        victim_env = AdversaryObservations(norm, epsilon)
        victim = self.build_model(victim_env, hp, ctx)

        def victim_act(obs: np.ndarray) -> np.ndarray:
            return victim.policy.predict(obs, deterministic=False)[0]

        adv_env = VecNormalize(
            self.adversary_env(ctx, hp["n_envs"], victim, victim_act, norm.normalize_obs, epsilon),
            norm_obs=False,
            norm_reward=True,
            gamma=hp["gamma"],
        )
        adv_hp = {**hp, "learning_rate": cfg["adv_lr"], "log_std_init": cfg["adv_log_std_init"], "policy": "MlpPolicy"}
        adversary = PPO(**ppo_kwargs(adv_hp, adv_env, ctx.seed + 1))
        victim_env.falsify = self.falsifier(adversary, victim)
        mhat = adv_env.venv.venv  # VecNormalize → TanhActions / DirectorVecEnv → M̂
        rollout = hp["n_steps"] * hp["n_envs"]
        iterations = max(1, ctx.total_steps // rollout)
        history: list[dict[str, Any]] = []
        start = time.perf_counter()
        snapshots = Checkpoint(ctx.checkpoint)
        first, resumed = _resume(snapshots, victim, adversary, history)
        progress = bar(
            iterations,
            f"train {self.spec.id} victim (victim/adversary updates)",
            ctx.show_progress,
            unit="iteration",
            initial=first,
        )
        try:
            for i in range(first, iterations):
                # ε ramps from 0 over the first eps_ramp of the iterations, as the smoothing defenses' does
                current = epsilon * (min(1.0, (i + 1) / (cfg["eps_ramp"] * iterations)) if cfg["eps_ramp"] else 1.0)
                victim_env.epsilon = mhat.epsilon = current
                victim.learn(rollout, reset_num_timesteps=i == 0)  # one rollout under the adversary, one update
                for k in range(cfg["adv_updates"]):
                    adversary.learn(rollout, reset_num_timesteps=i == 0 and k == 0)
                history.append(
                    {
                        "victim_steps": int(victim.num_timesteps),
                        "adversary_steps": int(adversary.num_timesteps),
                        "epsilon": current,
                        "victim_max_linf": victim_env.take_max_linf(),
                        "adversary_digest": parameter_digest(adversary),
                        # raw episode rewards of the victim's task: in the victim's rollouts,
                        # and in the adversary's (whose own reward is their negative)
                        "victim_reward": _mean_reward(victim),
                        "victim_reward_in_adversary_rollouts": _mean_reward(adversary),
                    }
                )
                progress.update(1)
                if i + 1 < iterations and snapshots.due():
                    snapshots.write(
                        {
                            "victim": model_state(victim),
                            "adversary": model_state(adversary),
                            "iteration": i + 1,
                            "history": list(history),
                            "steps": int(victim.num_timesteps),
                        },
                        resumed,
                        resumed.wall_before_s + time.perf_counter() - start,
                    )
        finally:
            progress.close()
            victim_env.close()
            adv_env.close()
        wall = resumed.wall_before_s + time.perf_counter() - start
        victim.save(ctx.out_dir / "model.zip")
        adversary.save(ctx.out_dir / "adversary.zip")
        normalizer = ObsNormalizer.from_vec_normalize(norm, ctx.protocol.obs_std_floor)
        (ctx.out_dir / "normalizer.json").write_text(json.dumps(normalizer.to_dict()))
        (ctx.out_dir / "atla_history.json").write_text(json.dumps(history))
        return {
            **resumed.meta,
            "timesteps": int(victim.num_timesteps),
            "adversary_timesteps": int(adversary.num_timesteps),
            "train_wall_time_s": wall,
            "algorithm": "PPO",
            "iterations": iterations,
            "epsilon": epsilon,
            **{k: v for k, v in cfg.items() if k != "epsilon"},
            "zero_variance_dims": normalizer.zero_variance_dims(),
        }


def _resume(snapshots: Checkpoint, victim, adversary, history: list) -> tuple[int, Resumed]:
    """Restore an ATLA training from its snapshot (harness/sb3/checkpoint.py), taken between two
    iterations: (first iteration to run, the resume)."""
    state, resumed = snapshots.resume()
    if state is None:
        return 0, resumed
    restore_model(victim, state["victim"])
    restore_model(adversary, state["adversary"])
    history[:] = state["history"]
    log.info("        resuming from a snapshot at iteration %d (step %s)", state["iteration"], f"{state['steps']:,}")
    return int(state["iteration"]), resumed


def _mean_reward(model) -> float | None:
    """Mean raw episode reward of the model's recent episodes (SB3's ep_info_buffer; None before any ended)."""
    buffer = getattr(model, "ep_info_buffer", None) or []
    return float(np.mean([e["r"] for e in buffer])) if buffer else None


class PAATLADefense(ATLADefense):
    """``pa-atla-ppo`` (Sun et al. 2022): ATLA's alternation with a PA-AD adversary — a director
    PPO policy choosing a direction d in the victim's action space, and PA-AD's actor
    (:func:`harness.engine.directed.pa_ad_actor`, PGD on the current victim's policy) turning d
    into ŝ; the director's reward is the negative victim reward.  As PA-AD's public configs do,
    the victim also carries the SA regulariser (SA-PPO's uniform max-KL smoothing, settings from
    ``smoothing.toml``); ``sa_lam = 0`` turns it off."""

    SETTINGS = ATLADefense.SETTINGS + ("actor_steps", "sa_lam")
    algorithm = SmoothedPPO

    def atla_settings(self) -> dict[str, Any]:
        values = super().atla_settings()
        values = {
            **values,
            "actor_steps": self.config.get("actor_steps", values.get("actor_steps", 10)),
            "sa_lam": self.config.get("sa_lam", values.get("sa_lam")),
        }
        if (
            not isinstance(values["actor_steps"], int)
            or isinstance(values["actor_steps"], bool)
            or values["actor_steps"] < 1
        ):
            raise ConfigError(f"{self.spec.id}: actor_steps = {values['actor_steps']!r} is not a whole number ≥ 1")
        if values["sa_lam"] is not None and (not isinstance(values["sa_lam"], (int, float)) or values["sa_lam"] < 0):
            raise ConfigError(f"{self.spec.id}: sa_lam = {values['sa_lam']!r} must be a number ≥ 0")
        return values

    def smoothing(self):
        from harness.configs import smoothing_defaults
        from harness.defenses.smoothing import SmoothingConfig

        defaults = smoothing_defaults()
        lam = self.atla_settings()["sa_lam"]
        return SmoothingConfig(weighting="uniform", **{**defaults, **({} if lam is None else {"lam": float(lam)})})

    def cache_config(self, scenario) -> dict[str, Any]:
        import dataclasses

        return {**super().cache_config(scenario), "smoothing": dataclasses.asdict(self.smoothing())}

    def build_model(self, venv: VecEnv, hp: dict[str, Any], ctx: TrainContext) -> PPO:
        return SmoothedPPO(**ppo_kwargs(hp, venv, ctx.seed), smoothing=self.smoothing())

    def adversary_env(self, ctx: TrainContext, n_envs: int, victim, victim_act, normalize, epsilon: float) -> VecEnv:
        from harness.engine.directed import DirectorVecEnv

        mhat = negated_mhat(ctx, n_envs, victim_act, normalize, epsilon)
        return DirectorVecEnv(mhat, victim.policy, self.atla_settings()["actor_steps"])

    def falsifier(self, adversary, victim):
        import torch as th

        from harness.engine.directed import pa_ad_actor

        steps = self.atla_settings()["actor_steps"]

        def falsify(s: np.ndarray, epsilon: float) -> np.ndarray:
            d, _ = adversary.predict(s, deterministic=False)
            x = pa_ad_actor(
                victim.policy,
                th.as_tensor(s, dtype=th.float32),
                th.as_tensor(np.clip(d, -1, 1), dtype=th.float32),
                epsilon,
                steps,
            )
            return x.numpy()

        return falsify
