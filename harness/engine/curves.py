"""Learning curves of learned adversaries: is a weak attack weak, or unconverged?

While an adversary trains (SA-RL, PA-AD's director, BIA's generator), the harness evaluates
it at regular step intervals under the protocol's projection — a few seeded episodes in the
adversary's task, the victim acting on the projected falsified observations, exactly as in a
protocol cell — and keeps the points (steps, wall time, attack reward, ASR, and what the
attack reports beside them: BIA's discriminator accuracy, the adversary's action std).  The
curve is stored in the adversary artifact (``curve.json`` and its manifest) and copied into
every record that uses the adversary, with a convergence verdict (:func:`still_rising`).

The curve's episodes use seeds ``protocol.eval_seed + CURVE_SEED_OFFSET + i``: never the
protocol's own evaluation episodes, so the curve cannot be tuned to the reported cells.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from harness.core.io import atomic_write_json
from harness.core.specs import AccessModel, EnvRef

CURVE_SEED_OFFSET = 100_000
CONVERGENCE_RULE = (
    "still rising if the mean attack reward of the last quarter of the curve's points "
    "exceeds that of the quarter before by more than 5% of the curve's range and by more "
    "than twice the standard error of that difference (from the points' spread and their "
    "episodes' spread, whichever is larger); unknown with fewer than 4 points"
)

Perturb = Callable[[np.ndarray, Any, np.ndarray], np.ndarray]


class _CurveAttack:
    """The minimal attack interface the evaluator calls, around a perturbation function."""

    needs_fit = False
    needs: tuple[str, ...] = ()

    def __init__(self, perturb: Perturb, access: AccessModel, batch_all_episodes: bool):
        self._perturb, self.access, self.batch_all_episodes = perturb, access, batch_all_episodes

    def reset(self, n_envs, rng, epsilon) -> None:
        self.n_envs, self.rng, self.epsilon = n_envs, rng, epsilon

    def episode_start(self, mask) -> None:
        pass

    def perturb(self, s, victim, raw):
        return self._perturb(s, victim, raw)


@dataclasses.dataclass
class CurveRecorder:
    """Evaluates an adversary every ``every`` training steps (handed to attacks as ``FitContext.curve``)."""

    victim: Any
    env_ref: EnvRef
    access: AccessModel
    epsilon: float
    episodes: int
    every: int
    eval_seed: int
    success_key: str | None = "info:success"
    image_obs: bool = False
    subprocess: bool = True
    live_dir: Path | None = None
    """Where the curve so far is rewritten after each point (the artifact's build folder), so
    that a long training can be watched (``cat <cache>/*/.tmp-*/curve.json``) and a crash keeps it."""
    points: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    _start: float = dataclasses.field(default_factory=time.perf_counter)
    _next: int = 0

    def due(self, steps: int) -> bool:
        return self.every > 0 and self.episodes > 0 and steps >= self._next

    def record(self, steps: int, perturb: Perturb, batch_all_episodes: bool = False, **extra: float) -> dict:
        """Evaluate ``perturb`` now and append the point (``extra``: e.g. disc_acc, action_std)."""
        from harness.engine.evaluate import evaluate

        attack = _CurveAttack(perturb, self.access, batch_all_episodes)
        result = evaluate(
            self.victim,
            self.env_ref,
            episodes=self.episodes,
            eval_seed=self.eval_seed,
            attack=attack,
            epsilon=self.epsilon,
            attack_seed=self.eval_seed,
            success_key=self.success_key,
            image_obs=self.image_obs,
            subprocess=self.subprocess,
            show_progress=False,
        )
        returns = [e["return"] for e in result.episodes]
        flags = [e["success"] for e in result.episodes]
        point = {
            "steps": int(steps),
            "wall_time_s": time.perf_counter() - self._start,
            "attack_reward": float(np.mean(returns)),
            "attack_reward_std": float(np.std(returns)),
            "asr": float(np.mean(flags)) if flags and None not in flags else None,
            **{
                k: (None if v is None or (isinstance(v, float) and math.isnan(v)) else float(v))
                for k, v in extra.items()
            },
        }
        self.points.append(point)
        self._next = steps + self.every
        if self.live_dir is not None:
            atomic_write_json(Path(self.live_dir) / "curve.json", self.summary())
        return point

    def maybe_record(self, steps: int, perturb: Perturb, batch_all_episodes: bool = False, **extra: float) -> None:
        if self.due(steps):
            self.record(steps, perturb, batch_all_episodes, **extra)

    def finish(self, steps: int, perturb: Perturb, batch_all_episodes: bool = False, **extra: float) -> None:
        """The last point, at the end of training (unless one was just recorded there)."""
        if not self.points or self.points[-1]["steps"] != steps:
            self.record(steps, perturb, batch_all_episodes, **extra)

    def snapshot(self) -> dict[str, Any]:
        """What a resumed training needs to go on with this curve (harness/sb3/checkpoint.py)."""
        return {
            "points": [dict(p) for p in self.points],
            "next": self._next,
            "wall_time_s": time.perf_counter() - self._start,
        }

    def restore(self, snapshot: dict[str, Any]) -> None:
        self.points = [dict(p) for p in snapshot["points"]]
        self._next = int(snapshot["next"])
        self._start = time.perf_counter() - float(snapshot["wall_time_s"])

    def summary(self) -> dict[str, Any]:
        return {
            "points": self.points,
            "episodes_per_point": self.episodes,
            "every_steps": self.every,
            "seeds": [self.eval_seed + i for i in range(self.episodes)],
            "still_rising": still_rising(self.points, self.episodes),
            "rule": CONVERGENCE_RULE,
        }

    def save(self, folder: Path) -> dict[str, Any]:
        summary = self.summary()
        atomic_write_json(Path(folder) / "curve.json", summary)
        return summary


def still_rising(points: list[dict[str, Any]], episodes: int = 1) -> bool | None:
    """The documented convergence test (:data:`CONVERGENCE_RULE`) on a curve's points, each the mean
    of ``episodes`` episodes (with their std as ``attack_reward_std`` when known)."""
    values = np.array([p["attack_reward"] for p in points], dtype=float)
    if len(values) < 4:
        return None
    w = max(1, len(values) // 4)
    before, last = values[-2 * w : -w], values[-w:]
    rise = last.mean() - before.mean()
    spread = values.max() - values.min()
    between = (before.var(ddof=1) + last.var(ddof=1)) / w if w > 1 else 0.0
    stds = np.array([p.get("attack_reward_std", 0.0) or 0.0 for p in points[-2 * w :]], dtype=float)
    within = 2 * float(np.mean(stds**2)) / (w * max(1, episodes))
    return bool(rise > 0.05 * spread and rise > 2 * math.sqrt(max(between, within)))


def load_curve(folder: Path) -> dict[str, Any] | None:
    path = Path(folder) / "curve.json"
    return json.loads(path.read_text()) if path.is_file() else None
