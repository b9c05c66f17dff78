"""Progress display for SB3 training (a tqdm bar over environment steps)."""

from __future__ import annotations

from stable_baselines3.common.callbacks import BaseCallback

from harness.core.progress import bar


class TqdmCallback(BaseCallback):
    """A tqdm bar over environment steps for SB3's ``learn``."""

    def __init__(self, total: int, desc: str, enabled: bool = True):
        super().__init__()
        self.total, self.desc, self.enabled = total, desc, enabled
        self._bar = None

    def _on_training_start(self) -> None:
        # a resumed training starts where it stopped
        self._bar = bar(self.total, self.desc, self.enabled, unit="step", initial=int(self.model.num_timesteps))

    def _on_step(self) -> bool:
        assert self._bar is not None
        self._bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        if self._bar is not None:
            self._bar.close()
