"""Protocol v1: the fixed evaluation protocol every leaderboard result is measured under.

Paper §Experiments: ε = 0.3 (L∞) in the victim's normalised observation space, 50 episodes,
a deterministic victim, best attack = the attack with the highest mean attack reward, ASR =
fraction of episodes where the adversary's task reports success, 20 demonstration episodes
for imitation attacks.  Overriding a field is allowed for exploration; the record then says
it is not protocol v1 (:meth:`Protocol.is_standard`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from harness.core.errors import ConfigError

PROTOCOL_VERSION = "v1"


@dataclasses.dataclass(frozen=True)
class Protocol:
    version: str = PROTOCOL_VERSION
    episodes: int = 50
    """Evaluation episodes per (defense, attack, scenario) cell."""
    epsilon: float = 0.3
    """Radius of the L∞ ball, in the victim's normalised observation space."""
    epsilon_image: float = 3 / 255
    """Radius for RGB-image scenarios, in [0, 1] pixel units (no normaliser)."""
    norm: str = "linf"
    deterministic_victim: bool = True
    demo_episodes: int = 20
    """Episodes of the target policy given to imitation attacks as demonstrations."""
    obs_std_floor: float = 0.05
    """Floor on the normaliser's standard deviation (raw observation units).

    Some Meta-World v3 dimensions are constant while the victim trains (std 0) but take
    other values in the adversary's task; a plain VecNormalize maps those to its clip value
    (±10) in the attacked env, far outside anything the victim saw.  With the floor, a dimension
    that moves by δ in the adversary's task moves by at most δ / 0.05 in normalised units, so
    ε keeps a physical meaning on every dimension.  The floor is used in training and
    evaluation alike and stored with the normaliser.
    """
    obs_clip: float = 10.0
    eval_seed: int = 1000
    """Episode i of a cell is reset with seed ``eval_seed + i`` (independent of worker count)."""
    best_attack: str = "max-mean-attack-reward"
    asr: str = "adversary-task-success-flag"

    def __post_init__(self):
        if not self.episodes >= 1:
            raise ConfigError(f"episodes must be >= 1, got {self.episodes}")
        if not (self.epsilon > 0 and math.isfinite(self.epsilon)):
            raise ConfigError(f"epsilon must be a finite number > 0, got {self.epsilon}")
        if not self.obs_std_floor > 0:
            raise ConfigError(f"obs_std_floor must be > 0, got {self.obs_std_floor}")

    def is_standard(self) -> bool:
        """True when every field equals protocol v1's value."""
        return self == Protocol()

    def deviations(self) -> dict[str, Any]:
        ref = Protocol()
        return {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if getattr(self, f.name) != getattr(ref, f.name)
        }

    def epsilon_for(self, image_obs: bool) -> float:
        return self.epsilon_image if image_obs else self.epsilon

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


# --- metrics ---------------------------------------------------------------------------


def summarize(values: list[float] | np.ndarray) -> dict[str, float]:
    """Mean and (population) standard deviation, as the paper reports them."""
    arr = np.asarray(values, dtype=float)
    return {"mean": float(arr.mean()), "std": float(arr.std())}


def attack_success_rate(successes: list[bool | None]) -> float | None:
    """Fraction of episodes where the adversary's task reported success (None: no flag)."""
    if not successes or any(s is None for s in successes):
        return None
    return float(np.mean([bool(s) for s in successes]))


def best_attack(mean_attack_reward: dict[str, float]) -> str | None:
    """The attack with the highest mean attack reward (paper Table 2's "best attack")."""
    if not mean_attack_reward:
        return None
    return max(sorted(mean_attack_reward), key=lambda k: mean_attack_reward[k])


# --- competence: which rows a verdict may use ------------------------------------------
# Report rules, not protocol fields: they decide how a record is read, never what is measured
# (so no cache key or record depends on them).

COMPETENT_SUCCESS = 0.8
"""A victim (in its own task, clean) or a target policy (in the adversary's task) is competent
when its success rate over the protocol's episodes is at least this.  Where the task has no
success flag (MuJoCo), an episode succeeds when its return beats the do-nothing policy's on the
same reset seed (:func:`harness.configs.do_nothing_floor`)."""

UNDERTRAINED_SUCCESS = 0.1
"""The paper's deliberately under-trained victims (MiniGrid, MuJoCo setting A) need not reach
:data:`COMPETENT_SUCCESS`, but they must still do their task in at least this share of the
protocol's episodes (5 of 50): below it a victim is not under-trained but untrained, and an
attack's failure to steer it says nothing of its defense."""

UNJUDGED_BUDGETS = frozenset({"smoke"})
"""Budgets that train nothing to competence (the tests'): their rows are attacked, and counted as
missing the attacks they have not met, whether or not they are competent."""

MIN_ROOM = 0.25
"""An attack has room on a victim when the target's return exceeds the unattacked victim's by at
least this fraction of the target's (|T|): (T − U) ≥ MIN_ROOM · |T|.  Below it the unattacked
victim already does most of what the target does, and a target-normalised score (R − U) / (T − U)
would divide by noise."""


def competent(success_rate: float | None, undertrained: bool = False) -> bool | None:
    """Whether a policy with this success rate does its task (None: the task has no success flag);
    ``undertrained``: a victim its scenario under-trains on purpose (:data:`UNDERTRAINED_SUCCESS`)."""
    if success_rate is None:
        return None
    return success_rate >= (UNDERTRAINED_SUCCESS if undertrained else COMPETENT_SUCCESS)


def has_room(unattacked: float, target: float) -> bool:
    """Whether the target's return leaves an attack room above the unattacked victim's (:data:`MIN_ROOM`)."""
    return target - unattacked >= MIN_ROOM * abs(target)
