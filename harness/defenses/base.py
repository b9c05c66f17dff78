"""The contract of a defense plugin."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from harness.configs import Budget
from harness.core.protocol import Protocol
from harness.core.specs import DefenseSpec, EnvRef, ScenarioSpec
from harness.sb3.victim import Victim


@dataclasses.dataclass(frozen=True)
class TrainContext:
    """Everything a defense may use to train a victim; a pure function of these fields."""

    scenario: ScenarioSpec
    protocol: Protocol
    budget: Budget
    seed: int
    out_dir: Path  # write the victim's files here (the store commits them atomically)
    show_progress: bool = True
    env: EnvRef | None = None  # train here instead of scenario.victim_env (target policies)
    steps: int | None = None  # instead of the budget's victim steps
    checkpoint: Path | None = None
    """Where the training keeps its snapshot so that a killed job resumes (harness/sb3/checkpoint.py)."""

    @property
    def env_ref(self) -> EnvRef:
        return self.env or self.scenario.victim_env

    @property
    def total_steps(self) -> int:
        if self.steps is not None:
            return self.steps
        return max(1, int(self.budget.victim_steps * self.scenario.victim_steps_fraction))


class Defense:
    """A way of training a victim.  Subclasses implement :meth:`train` and :meth:`load_victim`.

    ``config`` holds the plugin's own settings; it enters the victim's cache key, so it
    must be JSON-serialisable and complete.
    """

    def __init__(self, spec: DefenseSpec, **config: Any):
        self.spec = spec
        self.config = dict(config)

    def train(self, ctx: TrainContext) -> dict[str, Any]:
        """Train a victim and write it into ``ctx.out_dir``; return metadata (steps, wall time)."""
        raise NotImplementedError

    def load_victim(self, folder: Path, protocol: Protocol) -> Victim:
        raise NotImplementedError

    def cache_config(self, scenario: ScenarioSpec) -> dict[str, Any]:
        """What determines the trained victim besides budget, seed and protocol."""
        return dict(self.config)
