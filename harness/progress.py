"""Progress display for long steps (training, evaluation)."""

from __future__ import annotations

import logging
import os
import sys

from stable_baselines3.common.callbacks import BaseCallback
from tqdm.auto import tqdm

log = logging.getLogger("harness")


def progress_enabled(requested: bool = True) -> bool:
    return requested and os.environ.get("BENCH_PROGRESS", "1") != "0" and sys.stderr.isatty()


def bar(total: int, desc: str, enabled: bool = True, unit: str = "it"):
    return tqdm(total=total, desc=desc, unit=unit, disable=not progress_enabled(enabled),
                leave=False, dynamic_ncols=True)


class TqdmCallback(BaseCallback):
    """A tqdm bar over environment steps for SB3's ``learn``."""

    def __init__(self, total: int, desc: str, enabled: bool = True):
        super().__init__()
        self.total, self.desc, self.enabled = total, desc, enabled
        self._bar = None

    def _on_training_start(self) -> None:
        self._bar = bar(self.total, self.desc, self.enabled, unit="step")

    def _on_step(self) -> bool:
        assert self._bar is not None
        self._bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        if self._bar is not None:
            self._bar.close()
