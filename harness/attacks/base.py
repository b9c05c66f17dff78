"""The contract of an attack plugin — read this and ``attacks/random.py`` to write one.

During evaluation the harness calls, for a batch of ``n_envs`` parallel episodes:

1. :meth:`Attack.reset` once, with the number of envs and a seeded numpy Generator;
2. :meth:`Attack.episode_start` whenever some envs start a new episode (a boolean mask); by
   then :attr:`Attack.episode_rngs` holds, per env row, the random stream of the episode that
   row now runs — draw randomness from it (as ``attacks/random.py`` does), so that an episode's
   noise does not depend on which row or machine runs it;
3. :meth:`Attack.perturb` every step with the true *normalised* observations ``s`` (shape
   ``(n_envs, *obs_shape)``), a view of the victim limited to the attack's access model
   (:mod:`harness.core.threat`) and the same observations before normalisation (``raw``, e.g. for
   a target policy with a normaliser of its own); it returns the falsified observations ``ŝ``.

The harness projects ``ŝ`` into the ε-ball (counting violations) before the victim sees it,
so an attack never needs to clip — but an attack that relies on the harness clipping it
shows up as violations in its records.

Attacks that learn an adversary set ``needs_fit = True`` and implement :meth:`fit` (which writes
the adversary into ``ctx.out_dir``) and :meth:`load` (which reads it back); the pipeline caches
the fitted adversary as an artifact.  ``attacks/sa_rl.py`` is the learned example to follow.
"""

from __future__ import annotations

import dataclasses
import inspect
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from harness.core.protocol import Protocol
from harness.core.settings import check_known, check_number
from harness.core.specs import AttackSpec

if TYPE_CHECKING:
    from harness.configs import Budget
    from harness.core.specs import ScenarioSpec
    from harness.core.threat import NoBoxView
    from harness.engine.curves import CurveRecorder


@dataclasses.dataclass(frozen=True)
class FitContext:
    """Everything :meth:`Attack.fit` may use."""

    scenario: ScenarioSpec
    protocol: Protocol
    budget: Budget
    """The fit's budget (:meth:`Attack.adversary_budget`): ``budget.adversary_steps`` to train."""
    victim: NoBoxView
    """A view of the victim restricted to the attack's access model (:mod:`harness.core.threat`)."""
    epsilon: float
    seed: int
    out_dir: Path
    """Where :meth:`Attack.fit` writes the adversary (what :meth:`Attack.load` reads back)."""
    show_progress: bool = True
    normalize: Callable[[np.ndarray], np.ndarray] | None = None
    """The victim's frozen normaliser (raw → normalised observations), or None."""
    upstream: dict[str, Path] = dataclasses.field(default_factory=dict)
    """The folders of the upstream artifacts in :attr:`Attack.needs` (e.g. ``{"target": folder}``)."""
    wrap_mhat: Callable[[Any], Any] | None = None
    """``wrap_mhat(venv)``: the harness's M̂ (:mod:`harness.engine.mhat`) over a VecEnv of the
    adversary's task, with the real victim inside; for no-box attacks its ``info`` carries no
    victim actions.  The attack never needs the victim itself to train on M̂."""
    curve: CurveRecorder | None = None
    """A :class:`harness.engine.curves.CurveRecorder` (or None): call
    ``curve.maybe_record(steps, perturb, **extra)`` while training, with ``perturb(s, victim, raw)``
    the current adversary's falsification; the harness evaluates it under the protocol's
    projection and stores the learning curve with the adversary."""
    checkpoint: Path | None = None
    """Where a long fit keeps its snapshot so that a killed job resumes: pass it to
    ``harness.sb3.checkpoint.Checkpoint`` (SB3 learners) or ignore it (the fit restarts)."""

    def adversary_venv(self, n_envs: int):
        """A VecEnv of the adversary's task (raw observations; its actions are the victim's)."""
        from harness.sb3.build import make_train_venv

        return make_train_venv(self.scenario, n_envs, self.seed, self.scenario.adversary_env)

    def mhat(self, n_envs: int):
        """M̂ over ``n_envs`` copies of the adversary's task."""
        return self.wrap_mhat(self.adversary_venv(n_envs))


class Attack:
    needs_fit: bool = False
    batch_all_episodes: bool = False
    """Run all evaluation episodes side by side in one process (one batched call per step);
    for attacks whose per-step cost (e.g. a PGD) dominates the simulator's."""
    needs: tuple[str, ...] = ()
    """Upstream artifacts the attack's knowledge requires: "target" (the target policy),
    "demos" (demonstrations of it; :meth:`demo_episodes` says how many)."""

    protocol: Protocol = Protocol()
    """The run's protocol; the harness sets it before :meth:`load` and :meth:`reset`."""

    episode_rngs: list = []
    """One ``numpy.random.Generator`` per env row: the stream of the episode the row runs (set by
    the harness before :meth:`episode_start`, seeded from the attack seed and the episode index)."""

    SETTINGS: tuple[str, ...] = ()
    """Setting names an attack takes through ``**config`` (besides its ``__init__`` parameters)."""

    def __init__(self, spec: AttackSpec, **config: Any):
        check_known(spec.id, config, self.settings())
        for name in ("adversary_steps", "demo_episodes"):
            if name in config:
                check_number(spec.id, name, config[name], 1, integer=True)
        self.spec = spec
        self.config = dict(config)

    @classmethod
    def settings(cls) -> tuple[str, ...]:
        """Every setting the attack accepts: its ``__init__`` keyword parameters and :attr:`SETTINGS`."""
        params = [
            name
            for name, p in inspect.signature(cls.__init__).parameters.items()
            if name not in ("self", "spec") and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
        ]
        fit = ("adversary_steps",) if cls.needs_fit else ()
        return tuple(dict.fromkeys([*params, *cls.SETTINGS, *fit]))

    @property
    def access(self):
        return self.spec.access

    def demo_episodes(self, protocol) -> int:
        """How many demonstration episodes the attack uses (protocol: 20)."""
        n = self.config.get("demo_episodes")
        return protocol.demo_episodes if n is None else int(n)

    def cache_config(self, scenario) -> dict[str, Any]:
        """What determines a fitted adversary besides victim, budget, seed and protocol
        (include settings read from data files, so that editing them invalidates the cache)."""
        return dict(self.config)

    def check_victim(self, victim) -> None:
        """Raise :class:`harness.core.errors.UnsupportedError` (with the reason) for a victim the
        attack cannot run against; the harness calls it for external victims before any job runs."""

    def fit_budget(self, budget):
        """The budget this attack's adversary trains under (``budget.adversary_steps`` steps);
        an attack whose adversary learns another way may take another profile entry."""
        return budget

    def adversary_budget(self, budget):
        """:meth:`fit_budget`, with this attack's own steps where the profile's ``attack_steps``
        names it (budgets.toml: where its learning curve levels off), and with the steps of the
        ``adversary_steps`` setting when one is given (``bench run --attack-set
        adversary_steps=3000000``: train past the budget, e.g. to see where a still-rising curve
        levels off).  The steps are in the adversary's cache key."""
        fitted = self.fit_budget(budget)
        steps = self.config.get("adversary_steps", budget.attack_steps.get(self.spec.id))
        return fitted if steps is None else dataclasses.replace(fitted, adversary_steps=int(steps))

    def fit(self, ctx: FitContext) -> dict[str, Any]:
        """Learn the adversary (``needs_fit`` attacks only) and write it into ``ctx.out_dir``.

        Args:
            ctx: what the fit may use (:class:`FitContext`).

        Returns:
            JSON-able facts about the fit (steps, wall time, final statistics) for the artifact's
            manifest and the records that use it.
        """
        raise NotImplementedError(f"attack {self.spec.id!r} has needs_fit but no fit()")

    def load(self, folder: Path | None, upstream: dict[str, Path]) -> None:
        """Load what :meth:`fit` wrote and the upstream artifacts the attack needs.

        Args:
            folder: the fitted adversary's folder (None for attacks without ``needs_fit``).
            upstream: the folders of the artifacts in :attr:`needs`, by name.
        """

    def reset(self, n_envs: int, rng: np.random.Generator, epsilon: float) -> None:
        """Start a batch of ``n_envs`` parallel episodes (override to set up per-batch state,
        calling ``super().reset``).

        Args:
            n_envs: the batch's rows.
            rng: a generator seeded for the batch (per-episode randomness: :attr:`episode_rngs`).
            epsilon: the L∞ budget, in the units of the normalised observations ``s``.
        """
        self.n_envs, self.rng, self.epsilon = n_envs, rng, epsilon

    def episode_start(self, mask: np.ndarray) -> None:
        """Envs where ``mask`` is True begin a new episode (reset per-episode state)."""

    def perturb(self, s: np.ndarray, victim, raw: np.ndarray) -> np.ndarray:
        """The falsified observations of one step.

        Args:
            s: the true normalised observations, ``(n_envs, *obs_shape)``.
            victim: a view of the victim limited to the attack's access model.
            raw: the same observations before normalisation.

        Returns:
            ``ŝ`` of the shape of ``s``; the harness projects it into the ε-ball around ``s``.
        """
        raise NotImplementedError
