"""Attack ``pa-ad`` (white-box, knows the adversary's reward): PA-AD's director and actor.

The *director* is a PPO policy that observes s and outputs a direction d in the victim's
action space; the *actor* finds ŝ in the ball by PGD pushing the victim's action along d,
minimising −(cos(Δμ, d) + ‖Δμ‖) with Δμ = μ(ŝ) − μ(s).  The director is trained on the
adversary task's reward through M̂ with the actor inside its dynamics.

The public MuJoCo code's FGSM sign looks inverted relative to the Atari
code.  Here the actor *descends* the loss above, so the victim's action moves toward d;
``tests/test_attacks.py`` pins the sign.  For a discrete-action victim (MiniGrid) d lives in the
space of the victim's action probabilities (:mod:`harness.engine.directed`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3 import PPO

from harness.attacks.base import Attack, FitContext
from harness.attacks.learned import adversary_hyperparameters, exploration_key, noise_beta, train_ppo_adversary
from harness.engine.directed import DirectorVecEnv, pa_ad_actor, pa_ad_perturb  # noqa: F401  (the actor lives in the engine)
from harness.sb3.victim import require_actor_critic


class PAADAttack(Attack):
    needs_fit = True
    batch_all_episodes = True  # the actor's PGD runs every step: batch it over all episodes

    SETTINGS = ("noise_beta",)

    def __init__(self, spec, actor_steps: int = 10, ppo: dict[str, Any] | None = None, **config: Any):
        super().__init__(spec, actor_steps=actor_steps, ppo=ppo or {}, **config)
        noise_beta(spec.id, self.config)

    def cache_config(self, scenario) -> dict[str, Any]:
        return {
            **{k: v for k, v in self.config.items() if k != "noise_beta"},
            "ppo": adversary_hyperparameters(scenario.family, self.config["ppo"]),
            **exploration_key(self.spec.id, self.config),
        }

    def check_victim(self, victim) -> None:
        require_actor_critic(victim, self.spec.id)

    def fit(self, ctx: FitContext) -> dict[str, Any]:
        self.check_victim(ctx.victim)
        hp = adversary_hyperparameters(ctx.scenario.family, self.config["ppo"])
        mhat = ctx.mhat(hp["n_envs"])
        director_env = DirectorVecEnv(mhat, ctx.victim.policy, self.config["actor_steps"])
        steps = self.config["actor_steps"]

        def perturb_of(director):
            return lambda s, victim, raw: pa_ad_perturb(director, victim.policy, s, ctx.epsilon, steps)

        _, meta = train_ppo_adversary(
            ctx,
            director_env,
            hp,
            "fit pa-ad director",
            perturb_of,
            batch_all_episodes=True,
            beta=noise_beta(self.spec.id, self.config),
        )
        return meta

    def load(self, folder: Path | None, upstream: dict[str, Path]) -> None:
        assert folder is not None
        self.director = PPO.load(folder / "adversary.zip", device="cpu")

    def perturb(self, s: np.ndarray, victim, raw: np.ndarray) -> np.ndarray:
        return pa_ad_perturb(self.director, victim.policy, s, self.epsilon, self.config["actor_steps"])
