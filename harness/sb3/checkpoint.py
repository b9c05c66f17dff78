"""Resumable SB3 trainings: a long victim or adversary training killed midway goes on from its
last snapshot instead of from step 0.

A paper-budget victim is tens of minutes to hours on CPU; before this, a run killed at 90% (a
closed laptop, a session's end, a preempted cluster node) recomputed the whole artifact.  While
it trains, :meth:`Checkpoint.learn` writes a snapshot to the artifact store
(``<cache>/<key[:2]>/.ckpt-<key>.pt``, written atomically, at most every :data:`EVERY_S`
seconds, after a PPO update — never mid-rollout): the policy and its optimiser, the number of
steps, the observation/reward normalisation statistics, the learning curve so far, the
algorithm's own extra state (``checkpoint_state()``/``restore_checkpoint_state()``, e.g.
WocaR's critics) and the wall time spent.  The same job on the same key finds the snapshot,
restores it and trains the remaining steps; the artifact says where it resumed
(``resumed_at_steps``).  The store deletes the snapshot when the artifact is committed.
Trainings with their own loop go on from :meth:`Checkpoint.resume` and write their own snapshot
through :meth:`Checkpoint.write` with :func:`model_state` for each SB3 model (BIA per round, ATLA
per iteration).

What a resumed training does not restore: the environments' states (every env starts a new
episode at the resume), and the random streams of the policy's sampling and of colored
exploration noise.  So a resumed artifact is a faithful continuation of the same recipe, not a
bit-identical copy of an uninterrupted one (which is why the artifact records it).  Writing
snapshots draws no random numbers: an uninterrupted training is unchanged by them
(tests/test_checkpoint.py).
"""

from __future__ import annotations

import copy
import dataclasses
import io
import logging
import os
import pickle
import time
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from harness.core.io import atomic_write_bytes

log = logging.getLogger("harness")

EVERY_S = float(os.environ.get("BENCH_CHECKPOINT_EVERY_S", "120"))
"""Least seconds between two snapshots of one training (``BENCH_CHECKPOINT_EVERY_S``; 0: after
every update)."""
FORMAT = 1
_STATISTICS = ("obs_rms", "ret_rms")  # VecNormalize's running statistics (obs_rms only with norm_obs)


@dataclasses.dataclass(frozen=True)
class Resumed:
    """Where a training went on from its snapshots: ``at_steps`` (one entry per resume, empty when
    it was never interrupted) and the wall time spent before the last resume."""

    at_steps: list[int] = dataclasses.field(default_factory=list)
    wall_before_s: float = 0.0

    @property
    def meta(self) -> dict[str, Any]:
        """What the artifact's metadata says about it (nothing for an uninterrupted training)."""
        return {"resumed_at_steps": list(self.at_steps)} if self.at_steps else {}


class Checkpoint:
    """Snapshots of one training at ``path`` (None: no snapshots, e.g. outside the pipeline)."""

    def __init__(self, path: Path | str | None, every_s: float | None = None):
        self.path = Path(path) if path is not None else None
        self.every_s = EVERY_S if every_s is None else float(every_s)
        self._last = time.perf_counter()

    def load(self) -> dict[str, Any] | None:
        if self.path is None or not self.path.is_file():
            return None
        try:
            with open(self.path, "rb") as f:
                state = pickle.load(f)
            if not isinstance(state, dict) or state.get("format") != FORMAT:
                raise ValueError("unknown snapshot format")
            return state
        except Exception as e:  # noqa: BLE001 — an unreadable snapshot is never fatal: start over
            log.warning(
                "warning: ignoring the unreadable training snapshot %s (%s); training from step 0", self.path, e
            )
            return None

    def due(self) -> bool:
        """True when the last snapshot (or the start) is at least ``every_s`` seconds ago."""
        return self.path is not None and time.perf_counter() - self._last >= self.every_s

    def write(self, state: dict[str, Any], resumed: Resumed, wall_s: float, curve=None) -> None:
        """Write ``state`` (a training's own snapshot, with a ``steps`` entry: see
        :func:`model_state`) atomically, with the resume history, the wall time spent so far and
        the learning curve's state."""
        if self.path is None:
            return
        atomic_write_bytes(
            self.path,
            pickle.dumps(
                {
                    **state,
                    "curve": None if curve is None else curve.snapshot(),
                    "resumed_at_steps": list(resumed.at_steps),
                    "wall_time_s": float(wall_s),
                    "format": FORMAT,
                }
            ),
        )
        self._last = time.perf_counter()

    def resume(self, curve=None) -> tuple[dict[str, Any] | None, Resumed]:
        """The snapshot to go on from (None: start at step 0) and the resume it makes; restores
        ``curve`` (the job's learning-curve recorder) from it."""
        state = self.load()
        if state is None:
            return None, Resumed()
        if curve is not None and state.get("curve") is not None:
            curve.restore(state["curve"])
        return state, Resumed([*state["resumed_at_steps"], int(state["steps"])], float(state["wall_time_s"]))

    def learn(
        self, model, steps: int, callback: BaseCallback | list[BaseCallback] | None = None, curve=None
    ) -> Resumed:
        """``model.learn(steps, callback)``, resumed from this checkpoint's snapshot if there is
        one, snapshotting while it trains.  ``curve``: the job's learning-curve recorder, saved
        and restored with the model."""
        state, resumed = self.resume(curve)
        done = 0
        if state is not None:
            restore_model(model, state)
            done = int(state["steps"])
            log.info(
                "        resuming from a snapshot at step %s of %s (%s)", f"{done:,}", f"{steps:,}", self.path.name
            )
        callbacks = callback if isinstance(callback, list) else [callback] if callback is not None else []
        if done < steps:
            model.learn(
                steps - done,
                callback=CallbackList([*callbacks, _Saver(self, curve, resumed)]),
                reset_num_timesteps=done == 0,
            )
        return resumed


def model_state(model) -> dict[str, Any]:
    """An SB3 model's part of a snapshot: weights with optimiser state, steps, the VecNormalize
    statistics of its env and the algorithm's own extra state (``checkpoint_state()``)."""
    weights = io.BytesIO()
    model.save(weights)
    vec_normalize = model.get_vec_normalize_env()
    extra = getattr(model, "checkpoint_state", None)
    return {
        "steps": int(model.num_timesteps),
        "model": weights.getvalue(),
        "normalization": None
        if vec_normalize is None
        else {k: copy.deepcopy(getattr(vec_normalize, k)) for k in _STATISTICS if hasattr(vec_normalize, k)},
        "algorithm_state": extra() if callable(extra) else None,
    }


def restore_model(model, state: dict[str, Any]) -> None:
    """Put :func:`model_state`'s snapshot back into a freshly built ``model`` of the same recipe."""
    model.set_parameters(io.BytesIO(state["model"]), exact_match=True)
    model.num_timesteps = int(state["steps"])
    norm = state.get("normalization")
    vec_normalize = model.get_vec_normalize_env()
    if norm is not None and vec_normalize is not None:
        for k, value in norm.items():
            setattr(vec_normalize, k, value)
    restore = getattr(model, "restore_checkpoint_state", None)
    if state.get("algorithm_state") is not None and callable(restore):
        restore(state["algorithm_state"])


class _Saver(BaseCallback):
    """Writes a snapshot at the start of a rollout (just after an update) when one is due."""

    def __init__(self, checkpoint: Checkpoint, curve, resumed: Resumed):
        super().__init__()
        self.checkpoint, self.curve, self.resumed = checkpoint, curve, resumed
        self._start = time.perf_counter()
        self._saved_steps = -1

    def _on_training_start(self) -> None:
        self._saved_steps = int(self.model.num_timesteps)  # nothing new to save yet

    def _on_rollout_start(self) -> None:
        steps = int(self.model.num_timesteps)
        if steps > self._saved_steps and self.checkpoint.due():
            wall = self.resumed.wall_before_s + time.perf_counter() - self._start
            self.checkpoint.write(model_state(self.model), self.resumed, wall, self.curve)
            self._saved_steps = steps

    def _on_step(self) -> bool:
        return True
