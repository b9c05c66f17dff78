"""WocaR-PPO and RAD-PPO: PPO with worst-case critics learned from the victim's own rollouts.

**WocaR-PPO** (Liang et al. 2022, "Efficient adversarial training without attacking:
worst-case-aware robust RL"), as its paper describes it, with the two errors of its public code
fixed and its missing state-importance weights restored:

1. *Worst-attack critic*: Q̲(s, a) = r + γ·min_{â ∈ A_ε(s')} Q̲(s', â), where A_ε(s') contains
   every action {π(ŝ') : ŝ' ∈ B_ε(s')} an adversary in the ε-ball can make the victim take at s'.
   For a Gaussian victim A_ε(s') is the box of interval bounds of μ over B_ε(s'), clipped to the
   action space; the bounds come from IBP walking the actor in forward order
   (:func:`harness.defenses.smoothing.ibp_action_bounds`; the public code walks modules in
   registration order and so bounds a different function), and the min over the box is PGD on â,
   started at the victim's own action and never worse than it.  For a discrete victim A_ε(s') is
   the set of actions whose upper logit bound reaches the largest lower bound, and the min over
   it is exact.  ε is the configured one, ramped (the public code hard-codes 0.01).
2. *Worst-case-aware policy optimisation*: PPO's advantage becomes norm(A) + κ·norm(Q̲(s, a)),
   κ ramped from 0 with ε.
3. *Value-enhanced state regularisation*: SA-PPO's max-KL regulariser with per-state importance
   weights w(s) = max_a Q(s, a) − min_a Q(s, a), over the discrete actions or over actions sampled
   from π(·|s) and its mean, normalised to mean 1 over each minibatch so that λ keeps the
   smoothing defenses' scale.  Q is the ordinary critic, Q(s, a) = r + γ·Q(s', a*(s')) with a*(s')
   the victim's deterministic action, trained beside Q̲ on the same transitions from the same
   initial parameters.

**RAD-PPO** (Belaire et al. 2024, "Regret-based defense in adversarial reinforcement learning";
no public code — the paper implemented it from its text, as this module does): a regret network
CCER(s, a) ≥ 0 (softplus output) on top of the worst-case critic, trained on the cumulative
one-step regret of the adversary's most contradictory action,

    CCER(s, a) = γ·[ρ(s') + CCER(s', a*(s'))],   ρ(s') = Q̲(s', a*(s')) − min_{â ∈ A_ε(s')} Q̲(s', â) ≥ 0,

whose fixed point is Q(s, a) − Q̲(s, a), the value the attack can take away.  The advantage
becomes norm(A) − w·norm(CCER(s, a)), w ramped with ε; no smoothing regulariser (λ = 0).

The critics learn from each PPO rollout (s' is the next observation; a transition that ends an
episode is terminal, SB3 having folded γ·V(s_T) into a truncated episode's last reward); before
each of ``critic_epochs`` passes over the rollout the targets are recomputed with the critics'
current parameters.  Settings and search space are data: ``harness/configs/worst_case.toml``.
The critics and a per-update history (mean Q, Q̲, CCER, the worst-case gap) are saved beside the
victim (``critics.pt``, ``worst_case_history.json``).
"""

from __future__ import annotations

import copy
import dataclasses
import json
from typing import Any

import numpy as np
import torch as th
import torch.nn.functional as F
from gymnasium import spaces

from harness.core import settings
from harness.core.errors import ConfigError, UnsupportedError
from harness.core.protocol import Protocol
from harness.defenses.base import TrainContext
from harness.defenses.ppo import PPODefense
from harness.defenses.smoothing.algorithm import SmoothedPPO
from harness.defenses.smoothing.bounds import ibp_action_bounds
from harness.defenses.smoothing.regulariser import SmoothingConfig, smoothing_regularizer
from harness.sb3.victim import action_params


@dataclasses.dataclass(frozen=True)
class WorstCaseConfig:
    """One defense's resolved settings (``worst_case.toml`` [default] ← [<defense id>] ← config)."""

    epsilon: float = 0.3
    eps_ramp: float = 0.75
    worst_weight: float = 0.0  # κ (WocaR)
    regret_weight: float = 0.0  # w (RAD)
    lam: float = 0.0  # the importance-weighted SA regulariser's coefficient (WocaR)
    importance: bool = True
    importance_samples: int = 8
    critic_lr: float = 3e-4
    critic_epochs: int = 10
    critic_batch: int = 256
    critic_arch: tuple[int, ...] = (64, 64)
    pgd_steps: int = 10

    def __post_init__(self):
        object.__setattr__(self, "critic_arch", tuple(self.critic_arch))

        def check(name, ok, what):
            settings.check(None, name, getattr(self, name), ok, what)

        number = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and v == v  # noqa: E731
        whole = lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 1  # noqa: E731
        check("epsilon", lambda v: number(v) and 0 <= v < float("inf"), "a number ≥ 0")
        check("eps_ramp", lambda v: number(v) and 0 <= v <= 1, "a number in [0, 1]")
        for name in ("worst_weight", "regret_weight", "lam"):
            check(name, lambda v: number(v) and 0 <= v < float("inf"), "a number ≥ 0")
        check("critic_lr", lambda v: number(v) and 0 < v < 1, "a number in (0, 1)")
        check("importance", lambda v: isinstance(v, bool), "true or false")
        for name in ("importance_samples", "critic_epochs", "critic_batch", "pgd_steps"):
            check(name, whole, "a whole number ≥ 1")
        check("critic_arch", lambda v: len(v) > 0 and all(whole(x) for x in v), "a list of layer widths")

    @property
    def learns_regret(self) -> bool:
        return self.regret_weight > 0


class Critic(th.nn.Module):
    """Q(s, a): an MLP on [s, a] for Box actions, or one output per action for Discrete ones;
    ``positive`` puts a softplus on the output (RAD's CCER ≥ 0)."""

    def __init__(self, obs_dim: int, action_space: spaces.Space, arch: tuple[int, ...], positive: bool = False):
        super().__init__()
        self.discrete = isinstance(action_space, spaces.Discrete)
        act_dim = 0 if self.discrete else int(np.prod(action_space.shape))
        out = int(action_space.n) if self.discrete else 1
        layers: list[th.nn.Module] = []
        width = obs_dim + act_dim
        for hidden in arch:
            layers += [th.nn.Linear(width, hidden), th.nn.Tanh()]
            width = hidden
        layers.append(th.nn.Linear(width, out))
        self.net = th.nn.Sequential(*layers)
        self.positive = positive

    def _out(self, x: th.Tensor) -> th.Tensor:
        y = self.net(x)
        return F.softplus(y) if self.positive else y

    def all_actions(self, s: th.Tensor) -> th.Tensor:
        """Q(s, ·) for every discrete action (B × n)."""
        assert self.discrete
        return self._out(s.flatten(1))

    def forward(self, s: th.Tensor, a: th.Tensor) -> th.Tensor:
        if self.discrete:
            return self.all_actions(s).gather(1, a.long().reshape(-1, 1)).squeeze(1)
        return self._out(th.cat([s.flatten(1), a.reshape(len(a), -1)], 1)).squeeze(1)


def _action_limits(policy) -> tuple[th.Tensor, th.Tensor]:
    space = policy.action_space
    return th.as_tensor(space.low, dtype=th.float32), th.as_tensor(space.high, dtype=th.float32)


def clean_action(policy, s: th.Tensor) -> th.Tensor:
    """a*(s): the victim's deterministic action (clipped mean, or the most likely action)."""
    with th.no_grad():
        params = action_params(policy, s)
        if isinstance(policy.action_space, spaces.Discrete):
            return params.argmax(-1)
        low, high = _action_limits(policy)
        return th.max(th.min(params, high), low)


def attainable_actions(policy, s: th.Tensor, epsilon: float) -> tuple[th.Tensor, th.Tensor]:
    """A_ε(s): for a Gaussian victim the box (lo, hi) ⊇ {clip(μ(ŝ)) : ŝ ∈ B_ε(s)}; for a discrete one
    (mask, mask) with mask[b, j] true when action j can be the victim's choice for some ŝ."""
    try:
        with th.no_grad():
            lo, hi = ibp_action_bounds(policy, s, epsilon)
    except UnsupportedError:
        raise UnsupportedError(
            "the worst-case defenses bound the victim's attainable actions with IBP, "
            "which supports MLP policies only (not image victims)"
        ) from None
    if isinstance(policy.action_space, spaces.Discrete):
        mask = hi >= lo.max(-1, keepdim=True).values
        return mask, mask
    low, high = _action_limits(policy)
    return th.max(th.min(lo, high), low), th.max(th.min(hi, high), low)


def worst_case_value(critic: Critic, policy, s: th.Tensor, epsilon: float, steps: int) -> tuple[th.Tensor, th.Tensor]:
    """(min_{â ∈ A_ε(s)} critic(s, â), â): exact over the attainable discrete actions; PGD inside the
    IBP box for a Gaussian victim, started at a*(s) and never above critic(s, a*(s))."""
    s = s.float()
    start = clean_action(policy, s)
    if critic.discrete:
        mask, _ = attainable_actions(policy, s, epsilon)
        with th.no_grad():
            q = critic.all_actions(s).masked_fill(~mask, float("inf"))
            value, action = q.min(-1)
        return value, action
    lo, hi = attainable_actions(policy, s, epsilon)
    step = (hi - lo) / steps
    a = start.clone()
    for _ in range(steps):
        a = a.detach().requires_grad_(True)
        (grad,) = th.autograd.grad(critic(s, a).sum(), a)
        a = th.max(th.min(a.detach() - step * th.sign(grad), hi), lo)
    with th.no_grad():
        q_pgd, q_start = critic(s, a), critic(s, start)
        better = q_pgd < q_start
        return th.where(better, q_pgd, q_start), th.where(better.unsqueeze(-1), a, start)


def _standardise(x: th.Tensor) -> th.Tensor:
    return (x - x.mean()) / (x.std() + 1e-8) if len(x) > 1 else x - x.mean()


class WorstCasePPO(SmoothedPPO):
    """SB3 PPO with WocaR's / RAD's critics, trained from each rollout before the PPO update, in
    the advantage and (WocaR) in the regulariser's weights."""

    def __init__(self, *args: Any, worst_case: WorstCaseConfig = WorstCaseConfig(), **kwargs: Any):
        self.worst_case = worst_case
        self.critics: dict[str, Critic] = {}
        self.history: list[dict[str, float]] = []
        self.last_transitions: dict[str, th.Tensor] = {}  # the critics' latest training data
        smoothing = SmoothingConfig(
            weighting="uniform",
            lam=worst_case.lam,
            epsilon=worst_case.epsilon,
            eps_ramp=worst_case.eps_ramp,
            solver="pgd",
            pgd_steps=worst_case.pgd_steps,
        )
        super().__init__(*args, smoothing=smoothing, **kwargs)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "critics", "critic_optimizer", "history", "last_transitions"]

    def checkpoint_state(self) -> dict[str, Any]:
        """The critics SB3's save leaves out, for a resumable training (harness/sb3/checkpoint.py)."""
        return {
            "critics": {k: copy.deepcopy(c.state_dict()) for k, c in self.critics.items()},
            "critic_optimizer": copy.deepcopy(self.critic_optimizer.state_dict()),
            "history": copy.deepcopy(self.history),
        }

    def restore_checkpoint_state(self, state: dict[str, Any]) -> None:
        for k, c in self.critics.items():
            c.load_state_dict(state["critics"][k])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        self.history = list(state["history"])

    def _setup_model(self) -> None:
        super()._setup_model()
        cfg = self.worst_case
        obs_dim = int(np.prod(self.observation_space.shape))
        q = Critic(obs_dim, self.action_space, cfg.critic_arch)
        self.critics = {"q": q, "q_worst": copy.deepcopy(q)}  # same start: Q̲ ≤ Q is learned, not initialised
        if cfg.learns_regret:
            self.critics["ccer"] = Critic(obs_dim, self.action_space, cfg.critic_arch, positive=True)
        params = [p for c in self.critics.values() for p in c.parameters()]
        self.critic_optimizer = th.optim.Adam(params, lr=cfg.critic_lr)

    # -- the critics -------------------------------------------------------------------------

    def rollout_transitions(self) -> dict[str, th.Tensor]:
        """(s, a, r, s', end) of the rollout just collected, before SB3 flattens its buffer."""
        buf = self.rollout_buffer
        assert not buf.generator_ready, "read the rollout before PPO's update flattens it"
        obs = np.asarray(buf.observations)
        next_obs = np.concatenate([obs[1:], np.asarray(self._last_obs)[None]], 0)
        ends = np.concatenate([buf.episode_starts[1:], np.asarray(self._last_episode_starts, np.float32)[None]], 0)
        n = buf.buffer_size * buf.n_envs
        flat = lambda x: th.as_tensor(np.asarray(x).reshape(n, *np.asarray(x).shape[2:]), dtype=th.float32)  # noqa: E731
        actions = flat(buf.actions)
        if self.critics["q"].discrete:
            actions = actions.reshape(n)
        return {
            "s": flat(obs),
            "a": self._clip(actions),
            "r": flat(buf.rewards),
            "s2": flat(next_obs),
            "end": flat(ends),
        }

    def _clip(self, actions: th.Tensor) -> th.Tensor:
        """Actions as executed: SB3 clips a Gaussian sample to the action space before stepping."""
        if self.critics["q"].discrete:
            return actions
        low, high = _action_limits(self.policy)
        return th.max(th.min(actions, high), low)

    def critic_targets(self, data: dict[str, th.Tensor], epsilon: float) -> dict[str, th.Tensor]:
        cfg, critics = self.worst_case, self.critics
        s2, keep = data["s2"], self.gamma * (1 - data["end"])
        a_star = clean_action(self.policy, s2)
        q_min, _ = worst_case_value(critics["q_worst"], self.policy, s2, epsilon, cfg.pgd_steps)
        with th.no_grad():
            targets = {"q": data["r"] + keep * critics["q"](s2, a_star), "q_worst": data["r"] + keep * q_min}
            if cfg.learns_regret:
                regret = (critics["q_worst"](s2, a_star) - q_min).clamp_min(0)  # ρ(s') ≥ 0 (PGD never passes a*)
                targets["ccer"] = keep * (regret + critics["ccer"](s2, a_star))
        return targets

    def fit_critics(self, data: dict[str, th.Tensor], epsilon: float) -> dict[str, float]:
        cfg = self.worst_case
        n = len(data["r"])
        losses: list[float] = []
        for _ in range(cfg.critic_epochs):
            targets = self.critic_targets(data, epsilon)
            for idx in th.randperm(n).split(cfg.critic_batch):
                loss = sum(
                    F.mse_loss(critic(data["s"][idx], data["a"][idx]), targets[name][idx])
                    for name, critic in self.critics.items()
                )
                self.critic_optimizer.zero_grad()
                loss.backward()
                self.critic_optimizer.step()
                losses.append(float(loss.detach()))
        with th.no_grad():
            s, a = data["s"], data["a"]
            q, q_worst = self.critics["q"](s, a), self.critics["q_worst"](s, a)
            stats = {
                "q": float(q.mean()),
                "q_worst": float(q_worst.mean()),
                "worst_case_gap": float((q - q_worst).mean()),
                "worst_below_q": float((q_worst <= q).float().mean()),
                "critic_loss": float(np.mean(losses)),
            }
            if cfg.learns_regret:
                stats["ccer"] = float(self.critics["ccer"](s, a).mean())
        return stats

    def before_update(self) -> None:
        data = self.last_transitions = self.rollout_transitions()
        epsilon = self.current_epsilon()
        stats = self.fit_critics(data, epsilon)
        self.history.append({"timesteps": int(self.num_timesteps), "epsilon": epsilon, **stats})
        for key, value in stats.items():
            self.logger.record(f"train/{key}", value)

    # -- the PPO update ----------------------------------------------------------------------

    def minibatch_advantages(self, batch) -> th.Tensor:
        advantages = super().minibatch_advantages(batch)
        cfg, ramp = self.worst_case, self._ramp()
        if not (cfg.worst_weight or cfg.learns_regret):
            return advantages
        s, a = batch.observations.float(), batch.actions
        a = a.long().flatten() if self.critics["q"].discrete else self._clip(a.float())
        with th.no_grad():
            if cfg.worst_weight:
                advantages = advantages + cfg.worst_weight * ramp * _standardise(self.critics["q_worst"](s, a))
            if cfg.learns_regret:
                advantages = advantages - cfg.regret_weight * ramp * _standardise(self.critics["ccer"](s, a))
        return advantages

    def importance_weights(self, obs: th.Tensor) -> th.Tensor:
        """w(s) = max_a Q(s, a) − min_a Q(s, a), normalised to mean 1 over ``obs``."""
        critic = self.critics["q"]
        with th.no_grad():
            if critic.discrete:
                q = critic.all_actions(obs)
            else:
                dist = self.policy.get_distribution(obs)
                actions = [self._clip(dist.get_actions(deterministic=True))]
                actions += [self._clip(dist.get_actions()) for _ in range(self.worst_case.importance_samples)]
                q = th.stack([critic(obs, a) for a in actions], -1)
            spread = q.max(-1).values - q.min(-1).values
        return spread / (spread.mean() + 1e-8)

    def minibatch_regulariser(self, batch, epsilon: float, discount: float, beta: float) -> th.Tensor:
        if self.smoothing.lam == 0 or epsilon <= 0:
            return th.zeros(())
        obs = batch.observations.float()
        weights = self.importance_weights(obs) if self.worst_case.importance else None  # None: uniform
        return smoothing_regularizer(
            self.policy, obs, batch.timesteps, self.smoothing, epsilon, discount, beta, weights=weights
        )


class WorstCaseDefense(PPODefense):
    """Shared by ``wocar-ppo`` and ``rad-ppo``; their defaults differ (``worst_case.toml``)."""

    algorithm = WorstCasePPO
    SETTINGS = tuple(f.name for f in dataclasses.fields(WorstCaseConfig))

    def __init__(self, spec, **config: Any):
        super().__init__(spec, **config)
        try:
            self.worst_case_config()  # typed and range-checked before any job runs
        except (ConfigError, TypeError) as e:
            raise ConfigError(f"{spec.id}: {e}") from None

    @classmethod
    def settings(cls) -> set[str]:
        return set(cls.SETTINGS)

    def resolved_settings(self) -> dict[str, Any]:
        from harness.configs import hyperparameters

        values = {"epsilon": None, **hyperparameters("worst_case", self.spec.id)}
        values.update({k: v for k, v in self.config.items() if k in self.SETTINGS})
        values["critic_arch"] = list(values["critic_arch"])
        return values

    def worst_case_config(self, epsilon: float | None = None) -> WorstCaseConfig:
        values = self.resolved_settings()
        chosen = values.pop("epsilon")
        if chosen is None:
            chosen = Protocol().epsilon if epsilon is None else epsilon
        return WorstCaseConfig(epsilon=chosen, **values)

    def cache_config(self, scenario) -> dict[str, Any]:
        return {**super().cache_config(scenario), "worst_case": self.resolved_settings()}

    def algorithm_kwargs(self, ctx: TrainContext) -> dict[str, Any]:
        return {"worst_case": self.worst_case_config(ctx.protocol.epsilon_for(ctx.scenario.image_obs))}

    def save_extras(self, model: WorstCasePPO, ctx: TrainContext) -> dict[str, Any]:
        th.save({name: c.state_dict() for name, c in model.critics.items()}, ctx.out_dir / "critics.pt")
        (ctx.out_dir / "worst_case_history.json").write_text(json.dumps(model.history))
        last = model.history[-1] if model.history else {}
        return {
            "worst_case": dataclasses.asdict(model.worst_case),
            "final_worst_case_gap": last.get("worst_case_gap"),
            "final_worst_below_q": last.get("worst_below_q"),
        }
