"""Attack ``pa-ad`` (white-box, knows the adversary's reward): PA-AD's director and actor.

The *director* is a PPO policy that observes s and outputs a direction d in the victim's
action space; the *actor* finds ŝ in the ball by PGD pushing the victim's action along d,
minimising −(cos(Δμ, d) + ‖Δμ‖) with Δμ = μ(ŝ) − μ(s).  The director is trained on the
adversary task's reward through M̂ with the actor inside its dynamics.

REFERENCE-NOTES: the public MuJoCo code's FGSM sign looks inverted relative to the Atari
code.  Here the actor *descends* the loss above, so the victim's action moves toward d;
``tests/test_attacks.py`` pins the sign.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
import torch.nn.functional as F
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnvWrapper

from harness.attacks.base import Attack, FitContext
from harness.attacks.learned import adversary_hyperparameters, exploration_key, noise_beta, train_ppo_adversary
from harness.core.errors import UnsupportedError
from harness.sb3.victim import require_actor_critic
from harness.engine.mhat import MHatVecEnv
from harness.sb3.victim import action_params


def pa_ad_actor(policy, s: th.Tensor, direction: th.Tensor, epsilon: float, steps: int = 10) -> th.Tensor:
    """ŝ in the ε-ball that moves μ(ŝ) − μ(s) along ``direction`` (batched)."""
    with th.no_grad():
        clean = action_params(policy, s)
    step = epsilon / steps
    x = s.clone()
    for _ in range(steps):
        x = x.detach().requires_grad_(True)
        delta = action_params(policy, x) - clean
        loss = -(F.cosine_similarity(delta, direction, dim=-1, eps=1e-8) + delta.norm(dim=-1)).sum()
        (grad,) = th.autograd.grad(loss, x)
        x = x.detach() - step * th.sign(grad)  # descend: Δμ turns toward d
        x = th.max(th.min(x, s + epsilon), s - epsilon)
    return x.detach()


def pa_ad_perturb(director, policy, s: np.ndarray, epsilon: float, steps: int) -> np.ndarray:
    """The director picks d for each state, the actor finds ŝ (one batched call)."""
    d, _ = director.predict(s, deterministic=True)
    x = pa_ad_actor(policy, th.as_tensor(s), th.as_tensor(np.clip(d, -1, 1), dtype=th.float32), epsilon, steps)
    return x.numpy()


class DirectorVecEnv(VecEnvWrapper):
    """The director's MDP: action = a direction d; the actor turns it into M̂'s action."""

    def __init__(self, mhat: MHatVecEnv, policy, steps: int):
        act_dim = int(np.prod(policy.action_space.shape))
        super().__init__(mhat, action_space=gym.spaces.Box(-1.0, 1.0, (act_dim,), np.float32))
        self.mhat, self.policy, self.steps = mhat, policy, steps

    def reset(self):
        return self.venv.reset()

    def step_async(self, actions: np.ndarray) -> None:
        s = th.as_tensor(self.mhat.states)
        s_hat = pa_ad_actor(self.policy, s, th.as_tensor(actions, dtype=th.float32), self.mhat.epsilon, self.steps)
        self.venv.step_async(((s_hat - s) / self.mhat.epsilon).numpy())

    def step_wait(self):
        return self.venv.step_wait()


class PAADAttack(Attack):
    needs_fit = True
    batch_all_episodes = True  # the actor's PGD runs every step: batch it over all episodes

    SETTINGS = ("noise_beta",)

    def __init__(self, spec, actor_steps: int = 10, ppo: dict[str, Any] | None = None, **config: Any):
        super().__init__(spec, actor_steps=actor_steps, ppo=ppo or {}, **config)
        noise_beta(spec.id, self.config)

    def cache_config(self, scenario) -> dict[str, Any]:
        return {**{k: v for k, v in self.config.items() if k != "noise_beta"},
                "ppo": adversary_hyperparameters(scenario.family, self.config["ppo"]),
                **exploration_key(self.spec.id, self.config)}

    def check_victim(self, victim) -> None:
        if isinstance(victim.action_space, gym.spaces.Discrete):
            raise UnsupportedError("pa-ad is implemented for continuous-action victims")
        require_actor_critic(victim, self.spec.id)

    def fit(self, ctx: FitContext) -> dict[str, Any]:
        self.check_victim(ctx.victim)
        hp = adversary_hyperparameters(ctx.scenario.family, self.config["ppo"])
        mhat = ctx.mhat(hp["n_envs"])
        director_env = DirectorVecEnv(mhat, ctx.victim.policy, self.config["actor_steps"])
        steps = self.config["actor_steps"]

        def perturb_of(director):
            return lambda s, victim, raw: pa_ad_perturb(director, victim.policy, s, ctx.epsilon, steps)

        _, meta = train_ppo_adversary(ctx, director_env, hp, "fit pa-ad director", perturb_of, batch_all_episodes=True,
                                      beta=noise_beta(self.spec.id, self.config))
        return meta

    def load(self, folder: Path | None, upstream: dict[str, Path]) -> None:
        assert folder is not None
        self.director = PPO.load(folder / "adversary.zip", device="cpu")

    def perturb(self, s: np.ndarray, victim, raw: np.ndarray) -> np.ndarray:
        return pa_ad_perturb(self.director, victim.policy, s, self.epsilon, self.config["actor_steps"])
