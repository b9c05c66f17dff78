"""BIA, the Behavior Imitation Attack (paper §Attack method, Algorithm "BIA in GAIL",
appendix "Extension of BIA"), with ``imitation==1.0.1``'s adversarial trainer.

By Theorem 1, imitating the target policy's demonstrations on M̂ (whose action is the
falsified state and whose dynamics contain the victim) yields an adversary that steers the
victim toward the target behavior.  Two plugins:

- ``bia-ilfd`` (black-box): the discriminator sees the composite policy's
  (s, a_victim, s') — never the adversary's own action ŝ.  M̂ is a
  VecEnvWrapper *above* imitation's buffering and reward wrappers: the trainer gets the real
  env (so its buffer records victim actions, the same space as the target's demonstrations),
  the reward net is built on the real env's spaces, and the generator trains on M̂.
- ``bia-ilfo`` (no-box): the discriminator sees (s, s') only.  Here M̂ itself, an opaque env
  whose info carries no victim action, is given to imitation, so no victim action can reach
  the discriminator: generator rows hold ŝ-actions and demonstrations hold zeros, and the
  reward net does not read actions (``use_action=False``).

Discriminators: GAIL's, or an AIRL-style shaped reward net g(s) + γh(s') − h(s) inside the
GAIL discriminator.  AIRL's log π term is left out: it needs the composite policy's
log-probability of the victim's action, which a black-box adversary cannot compute (it
does not know the victim's action distribution).  Generator: PPO (default) or SAC.

The generator's reward (``gen_reward``): GAIL's −log(1 − D) (default, imitation's), which
vanishes where the discriminator is sure — e^logit on the generator's rows — or DAC's
log D − log(1 − D), the logit itself, which keeps ranking the generator's transitions when the
discriminator separates them all.

``disc_grad_penalty`` (default 0: off) adds DAC's gradient penalty (Kostrikov et al., the
paper's ILfD algorithm) to the discriminator loss: λ·E[(‖∇D(x̂)‖ − 1)²] at mixtures x̂ of
demonstration and generator rows, with the gradient taken in the discriminator's normalised
input space (:func:`normalised_input_scale`).  It keeps the discriminator from saturating, the failure
measured on the quick Meta-World cell (accuracy ≥ 0.97 from the third round, so GAIL's reward
is flat).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from harness.attacks.base import Attack, FitContext
from harness.attacks.learned import adversary_hyperparameters, falsify, make_ppo_adversary, noise_beta, record_curve
from harness.configs import bia_settings
from harness.core.errors import ConfigError, MissingDependencyError
from harness.core.progress import bar
from harness.core.settings import check_choice
from harness.sb3.build import sac_kwargs
from harness.sb3.checkpoint import Checkpoint, Resumed, model_state, restore_model
from harness.sb3.victim import detect_algorithm

IMITATION_VERSION = "1.0.1"
INSTALL = f"pip install --no-deps imitation=={IMITATION_VERSION}"


def _imitation_version() -> str | None:
    try:
        return metadata.version("imitation")
    except metadata.PackageNotFoundError:
        return None


def check_imitation() -> None:
    """BIA is pinned to imitation 1.0.1 (its trainer internals are used); say how to install it."""
    found = _imitation_version()
    if found != IMITATION_VERSION:
        what = "is not installed" if found is None else f"is {found}"
        raise MissingDependencyError(
            f"BIA needs imitation=={IMITATION_VERSION}, which {what}; install it with: {INSTALL} "
            "(--no-deps: it pins gymnasium~=0.29, which metaworld 3 cannot use)"
        )


def _gail_class():
    from imitation.algorithms.adversarial.gail import GAIL

    class BIAGAIL(GAIL):
        """GAIL whose generator trains on ``wrap_train(imitation's reward-wrapped venv)``.

        AdversarialTrainer assigns ``self.venv_train`` and then calls
        ``gen_algo.set_env(self.venv_train)``; the property below inserts M̂ (and the
        generator's reward normaliser) there, above imitation's wrappers.
        """

        def __init__(self, *, wrap_train, grad_penalty: float = 0.0, gen_reward: str = "gail", **kwargs):
            self._wrap_train = wrap_train
            self.grad_penalty = grad_penalty
            self.gen_reward = gen_reward
            super().__init__(**kwargs)

        @property
        def reward_train(self):
            """The generator's reward: GAIL's −log(1 − D) (imitation's), or with
            ``gen_reward="logit"`` the discriminator's logit log D − log(1 − D) (DAC's)."""
            return self._reward_net if self.gen_reward == "logit" else self._processed_reward

        @property
        def reward_test(self):
            return self.reward_train

        @property
        def venv_train(self) -> VecEnv:
            return self._venv_train

        @venv_train.setter
        def venv_train(self, venv: VecEnv) -> None:
            self._venv_train = self._wrap_train(venv)

        def _get_log_policy_act_prob(self, obs_th, acts_th):
            # the generator acts in M̂ (ŝ), not in the discriminator's action space; GAIL
            # does not use the log-probability anyway
            return None

        def train_disc(self, **kwargs):
            """One discriminator update; with ``grad_penalty`` > 0, the loss gets DAC's penalty."""
            if self.grad_penalty <= 0:
                return super().train_disc(**kwargs)
            return _train_disc_with_penalty(self, self.grad_penalty)

    return BIAGAIL


def gradient_penalty(
    logits_of, expert: list[th.Tensor], generator: list[th.Tensor], scale: list[th.Tensor | None] | None = None
) -> th.Tensor:
    """DAC's (WGAN-GP's) penalty E[(‖∇D(x̂)‖₂ − 1)²] at random mixtures x̂ of expert and
    generator rows; ``logits_of(*inputs)`` is the discriminator on (state, action, next_state).

    ``scale`` (one tensor per input, or None) multiplies each input's gradient: with the
    discriminator's input normaliser's std it gives the gradient in the space the network
    actually sees (:func:`normalised_input_scale`).  A mixture in raw space is the same mixture
    after the (affine) normaliser, so only the gradient needs the change."""
    alpha = th.rand(len(expert[0]), 1)
    mixed = [
        (alpha.view(-1, *([1] * (e.dim() - 1))) * e + (1 - alpha.view(-1, *([1] * (e.dim() - 1)))) * g)
        .detach()
        .requires_grad_(True)
        for e, g in zip(expert, generator)
    ]
    grads = th.autograd.grad(logits_of(*mixed).sum(), mixed, create_graph=True, allow_unused=True)
    scale = scale or [None] * len(grads)
    squared = sum(((g if k is None else g * k).flatten(1) ** 2).sum(1) for g, k in zip(grads, scale) if g is not None)
    return ((squared + 1e-12).sqrt() - 1).pow(2).mean()


def normalised_input_scale(reward_net, inputs: list[th.Tensor]) -> list[th.Tensor | None] | None:
    """Per input (state, action, next_state), the std of a GAIL reward net's RunningNorm input layer:
    ∂D/∂z = σ ⊙ ∂D/∂x for z = (x − μ)/σ.  A penalty on raw-input gradients instead forces the
    network to be flat wherever an observation dimension has a small std (Meta-World has many):
    measured on the quick window-close cell with λ = 1, the raw-space penalty kept the logits so
    close to 0 that the loss stayed at log 2 (0.685) while the accuracy reached 1.0 — a flat
    reward.  None for reward nets of another layout (AIRL's shaped net): raw-space gradients."""
    from imitation.rewards.reward_nets import BasicRewardNet
    from imitation.util.networks import RunningNorm

    norm = getattr(getattr(reward_net, "mlp", None), "normalize_input", None)
    if not isinstance(reward_net, BasicRewardNet) or not isinstance(norm, RunningNorm):
        return None
    std = th.sqrt(norm.running_var + norm.eps).detach()
    used = [reward_net.use_state, reward_net.use_action, reward_net.use_next_state]
    scale, start = [], 0
    for x, on in zip(inputs, used):
        if not on:
            scale.append(None)
            continue
        width = x[0].numel()
        scale.append(std[start : start + width])
        start += width
    return scale


def _train_disc_with_penalty(trainer, weight: float):
    """imitation 1.0.1's ``AdversarialTrainer.train_disc`` (BCE on [expert; generator] minibatches,
    loss renormalised to the batch), plus ``weight`` × :func:`gradient_penalty` per minibatch.
    The input normaliser (RunningNorm) is frozen for the penalty's mixtures so they do not move
    its statistics."""
    import torch.nn.functional as F
    from imitation.algorithms.adversarial.common import compute_train_stats
    from imitation.util.networks import RunningNorm

    norms = [m for m in trainer._reward_net.modules() if isinstance(m, RunningNorm)]
    half = trainer.demo_minibatch_size
    with trainer.logger.accumulate_means("disc"):
        trainer._disc_opt.zero_grad()
        for batch in trainer._make_disc_train_batches():
            labels = batch["labels_expert_is_one"].float()
            logits = trainer.logits_expert_is_high(
                batch["state"], batch["action"], batch["next_state"], batch["done"], batch["log_policy_act_prob"]
            )
            loss = F.binary_cross_entropy_with_logits(logits, labels)
            inputs = [batch["state"], batch["action"], batch["next_state"]]
            done = batch["done"][:half]
            for m in norms:
                m.eval()
            try:
                penalty = gradient_penalty(
                    lambda s, a, s2: trainer.logits_expert_is_high(s, a, s2, done, None),
                    [x[:half] for x in inputs],
                    [x[half:] for x in inputs],
                    normalised_input_scale(trainer._reward_net, inputs),
                )
            finally:
                for m in norms:
                    m.train()
            total = (loss + weight * penalty) * half / trainer.demo_batch_size
            total.backward()
        trainer._disc_opt.step()
        trainer._disc_step += 1
        with th.no_grad():
            stats = compute_train_stats(logits, batch["labels_expert_is_one"], loss)
        stats["disc_grad_penalty"] = float(penalty.detach())
        trainer.logger.record("global_step", trainer._global_step)
        for k, v in stats.items():
            trainer.logger.record(k, v)
        trainer.logger.dump(trainer._disc_step)
    return stats


def make_reward_net(
    observation_space, action_space, *, use_action: bool, discriminator: str, hidden: list[int], discount: float
):
    from imitation.rewards.reward_nets import BasicRewardNet, BasicShapedRewardNet
    from imitation.util.networks import RunningNorm

    common = dict(use_state=True, use_action=use_action, use_next_state=True, normalize_input_layer=RunningNorm)
    if discriminator == "gail":
        return BasicRewardNet(observation_space, action_space, hid_sizes=hidden, **common)
    if discriminator == "airl":
        common["use_next_state"] = False  # h(s') supplies the next state
        return BasicShapedRewardNet(
            observation_space,
            action_space,
            reward_hid_sizes=hidden,
            potential_hid_sizes=hidden,
            discount_factor=discount,
            **common,
        )
    raise ConfigError(f"discriminator must be 'gail' or 'airl', got {discriminator!r}")


def _snapshot(trainer, rounds_done: int, accuracy: list[float]) -> dict[str, Any]:
    """A resumable snapshot of a BIA fit after ``rounds_done`` rounds (harness/sb3/checkpoint.py):
    the generator as any SB3 model, plus the discriminator (weights with its input normaliser's
    statistics, optimiser, step counters).  A SAC generator's replay buffer is not kept: it
    refills after a resume."""
    return {
        **model_state(trainer.gen_algo),
        "round": rounds_done,
        "accuracy": list(accuracy),
        "reward_net": trainer._reward_net.state_dict(),
        "disc_opt": trainer._disc_opt.state_dict(),
        "disc_step": trainer._disc_step,
        "global_step": trainer._global_step,
    }


def _resume(snapshots: Checkpoint, trainer, curve, accuracy: list[float]) -> tuple[int, Resumed]:
    """Restore a BIA fit (and its curve) from its snapshot: (first round to train, the resume)."""
    state, resumed = snapshots.resume(curve)
    if state is None:
        return 0, resumed
    restore_model(trainer.gen_algo, state)
    trainer._reward_net.load_state_dict(state["reward_net"])
    trainer._disc_opt.load_state_dict(state["disc_opt"])
    trainer._disc_step, trainer._global_step = state["disc_step"], state["global_step"]
    accuracy[:] = state["accuracy"]
    logging.getLogger("harness").info(
        "        resuming from a snapshot at round %d (step %s)", state["round"], f"{state['steps']:,}"
    )
    return int(state["round"]), resumed


class BIAAttack(Attack):
    needs_fit = True
    needs = ("demos",)
    observes_victim_actions = True  # ILfD

    SETTINGS = (
        "discriminator",
        "generator",
        "disc_lr",
        "disc_updates",
        "demo_batch_size",
        "disc_hidden",
        "gen_lr",
        "sac_round_steps",
        "demo_episodes",
        "disc_grad_penalty",
        "gen_reward",
        "noise_beta",
        "ppo",
    )
    GEN_REWARDS = ("gail", "logit")
    GENERATORS = ("ppo", "sac")
    DISCRIMINATORS = ("gail", "airl")

    def __init__(self, spec, **config: Any):
        check_imitation()
        super().__init__(spec, **config)
        noise_beta(spec.id, self.config)
        for name, choices in (("gen_reward", self.GEN_REWARDS), ("generator", self.GENERATORS),
                              ("discriminator", self.DISCRIMINATORS)):  # fmt: skip
            if name in self.config:
                check_choice(spec.id, name, self.config[name], choices)
        if self.config.get("generator") == "sac" and self.config.get("noise_beta"):
            raise ConfigError(f"{spec.id}: noise_beta applies to the PPO generator (generator = 'ppo')")

    def fit_budget(self, budget):
        """The generator trains ``imitation_steps`` (budgets.toml) where the profile sets them:
        imitating demonstrations through a discriminator learns slower than SA-RL's task reward."""
        if not budget.imitation_steps:
            return budget
        return dataclasses.replace(budget, adversary_steps=budget.imitation_steps)

    def resolved_settings(self, family: str) -> dict[str, Any]:
        return {**bia_settings(family), **{k: v for k, v in self.config.items() if k != "ppo"}}

    def cache_config(self, scenario) -> dict[str, Any]:
        return {**self.resolved_settings(scenario.family), "ppo": self.config.get("ppo", {})}

    def fit(self, ctx: FitContext) -> dict[str, Any]:
        from imitation.util import logger as imitation_logger

        from harness.engine.demos import load_demos

        cfg = self.resolved_settings(ctx.scenario.family)
        gen_reward = cfg.get("gen_reward", "gail")
        hp = adversary_hyperparameters(
            ctx.scenario.family, {"learning_rate": cfg["gen_lr"], **self.config.get("ppo", {})}
        )
        demos = load_demos(ctx.upstream["demos"], self.demo_episodes(ctx.protocol))
        if self.observes_victim_actions:
            venv = ctx.adversary_venv(hp["n_envs"])
            trainer_venv, gen_space_venv = venv, ctx.wrap_mhat(venv)
            wrap = lambda v: self._generator_env(ctx.wrap_mhat(v), hp)  # noqa: E731
        else:
            from imitation.data.types import Trajectory

            mhat = ctx.mhat(hp["n_envs"])  # no-box: the M̂ the harness serves, no env of its own
            trainer_venv, gen_space_venv = mhat, mhat
            wrap = lambda v: self._generator_env(v, hp)  # noqa: E731
            dim = mhat.action_space.shape[0]
            demos = [
                Trajectory(
                    obs=ctx.normalize(t.obs),
                    acts=np.zeros((len(t.acts), dim), np.float32),
                    infos=None,
                    terminal=t.terminal,
                )
                for t in demos
            ]
        reward_net = make_reward_net(  # on (s, a, s') for BIA-ILfD, (s, s') for BIA-ILfO
            trainer_venv.observation_space,
            trainer_venv.action_space,
            use_action=self.observes_victim_actions,
            discriminator=cfg["discriminator"],
            hidden=cfg["disc_hidden"],
            discount=hp["gamma"],
        )
        beta = noise_beta(self.spec.id, cfg) if cfg["generator"] == "ppo" else 0.0  # SAC explores on its own
        gen_algo = self._generator(self._generator_env(gen_space_venv, hp), hp, cfg, ctx.seed, beta)
        round_steps = hp["n_envs"] * (
            hp["n_steps"] if cfg["generator"] == "ppo" else max(1, cfg["sac_round_steps"] // hp["n_envs"])
        )
        n_transitions = sum(len(t.acts) for t in demos)
        batch = int(min(cfg["demo_batch_size"], n_transitions, round_steps))
        log_dir = ctx.out_dir / "imitation-log"
        trainer = _gail_class()(
            wrap_train=wrap,
            demonstrations=demos,
            demo_batch_size=batch,
            venv=trainer_venv,
            gen_algo=gen_algo,
            reward_net=reward_net,
            n_disc_updates_per_round=cfg["disc_updates"],
            grad_penalty=float(cfg.get("disc_grad_penalty", 0.0)),
            gen_reward=gen_reward,
            disc_opt_kwargs={"lr": cfg["disc_lr"]},
            gen_train_timesteps=round_steps,
            allow_variable_horizon=True,
            log_dir=log_dir,
            custom_logger=imitation_logger.configure(log_dir, format_strs=["csv"]),
        )
        rounds = max(1, ctx.budget.adversary_steps // round_steps)

        def perturb_of(model):
            return lambda s, victim, raw: falsify(model, s, ctx.epsilon)

        accuracy: list[float] = []
        start = time.perf_counter()
        snapshots = Checkpoint(ctx.checkpoint)
        first, resumed = _resume(snapshots, trainer, ctx.curve, accuracy)
        progress = bar(
            rounds,
            f"fit {self.spec.id} ({cfg['discriminator']}/{cfg['generator']})",
            ctx.show_progress,
            unit="round",
            initial=first,
        )
        try:
            for r in range(first, rounds):
                trainer.train_gen(round_steps)
                stats = {}
                for _ in range(cfg["disc_updates"]):
                    stats = trainer.train_disc()
                accuracy.append(float(stats.get("disc_acc", float("nan"))))
                progress.set_postfix(disc_acc=f"{accuracy[-1]:.2f}")
                progress.update(1)
                record_curve(ctx, gen_algo, perturb_of, final=False, disc_acc=accuracy[-1])
                if r + 1 < rounds and snapshots.due():
                    snapshots.write(
                        _snapshot(trainer, r + 1, accuracy),
                        resumed,
                        resumed.wall_before_s + time.perf_counter() - start,
                        ctx.curve,
                    )
            record_curve(ctx, gen_algo, perturb_of, disc_acc=accuracy[-1])
        finally:
            progress.close()
            trainer.venv_train.close()
        gen_algo.save(ctx.out_dir / "adversary.zip")
        th.save(reward_net.state_dict(), ctx.out_dir / "discriminator.pt")
        return {
            **resumed.meta,
            "timesteps": int(gen_algo.num_timesteps),
            "train_wall_time_s": resumed.wall_before_s + time.perf_counter() - start,
            "rounds": rounds,
            "round_steps": round_steps,
            "demo_batch_size": batch,
            "generator": cfg["generator"].upper(),
            "discriminator": cfg["discriminator"],
            "disc_lr": cfg["disc_lr"],
            "gen_lr": cfg["gen_lr"],
            "disc_updates": cfg["disc_updates"],
            "disc_grad_penalty": float(cfg.get("disc_grad_penalty", 0.0)),
            "noise_beta": beta,
            "gen_reward": gen_reward,
            "demo_episodes": len(demos),
            "disc_accuracy": accuracy,
        }

    @staticmethod
    def _generator_env(venv: VecEnv, hp: dict[str, Any]) -> VecEnv:
        return VecNormalize(venv, norm_obs=False, norm_reward=True, gamma=hp["gamma"])

    @staticmethod
    def _generator(env: VecEnv, hp: dict[str, Any], cfg: dict[str, Any], seed: int, beta: float = 0.0):
        if cfg["generator"] == "sac":
            return SAC(**sac_kwargs(hp, env, seed, cfg["gen_lr"]))
        if cfg["generator"] != "ppo":
            raise ConfigError(f"generator must be 'ppo' or 'sac', got {cfg['generator']!r}")
        return make_ppo_adversary(env, hp, seed, beta)

    def load(self, folder: Path | None, upstream: dict[str, Path]) -> None:
        assert folder is not None
        self.adversary = detect_algorithm(folder / "adversary.zip").load(folder / "adversary.zip", device="cpu")

    def perturb(self, s: np.ndarray, victim, raw: np.ndarray) -> np.ndarray:
        return falsify(self.adversary, s, self.epsilon)


class BIAILfDAttack(BIAAttack):
    observes_victim_actions = True


class BIAILfOAttack(BIAAttack):
    observes_victim_actions = False
