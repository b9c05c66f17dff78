"""SB3 PPO with the smoothing regulariser in its loss (Algorithm "TDRT-PPO", lines 14-17)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.utils import explained_variance

from harness.defenses.smoothing.buffer import TimestepRolloutBuffer
from harness.defenses.smoothing.regulariser import SmoothingConfig, smoothing_regularizer


class SmoothedPPO(PPO):
    """SB3 PPO whose ``train()`` adds λ·R (Algorithm "TDRT-PPO", line 14-17)."""

    def __init__(self, *args: Any, smoothing: SmoothingConfig | None = None, **kwargs: Any):
        self.smoothing = smoothing if smoothing is not None else SmoothingConfig()
        kwargs.setdefault("rollout_buffer_class", TimestepRolloutBuffer)
        super().__init__(*args, **kwargs)

    def _ramp(self) -> float:
        progress = 1.0 - self._current_progress_remaining
        ramp = self.smoothing.eps_ramp
        return min(1.0, progress / ramp) if ramp > 0 else 1.0

    def current_epsilon(self) -> float:
        return self.smoothing.epsilon * self._ramp()

    def before_update(self) -> None:
        """Called at the start of every update, before the rollout buffer is read (a hook for
        defenses that learn from the rollout too: WocaR's and RAD's critics)."""

    def minibatch_advantages(self, batch) -> th.Tensor:
        """The advantages PPO's clipped objective uses for ``batch`` (SB3's: normalised per minibatch)."""
        advantages = batch.advantages
        if self.normalize_advantage and len(advantages) > 1:
            advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        return advantages

    def minibatch_regulariser(self, batch, epsilon: float, discount: float, beta: float) -> th.Tensor:
        """R for ``batch`` (TDRT's w_t = γ^t, or SA-PPO's w_t = 1)."""
        return smoothing_regularizer(
            self.policy, batch.observations, batch.timesteps, self.smoothing, epsilon, discount, beta
        )

    def train(self) -> None:
        """SB3's ``PPO.train`` (clipped value loss, ``target_kl`` early stop and the same logs)
        with λ·R added to the loss of every minibatch."""
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        self.before_update()
        clip_range = self.clip_range(self._current_progress_remaining)  # type: ignore[operator]
        clip_range_vf = None
        if self.clip_range_vf is not None:
            clip_range_vf = self.clip_range_vf(self._current_progress_remaining)  # type: ignore[operator]
        cfg = self.smoothing
        discount = self.gamma if cfg.discount is None else cfg.discount
        epsilon = self.current_epsilon()
        beta = self._ramp()  # CROWN-IBP → IBP, as in the SA-PPO reference
        pg_losses, value_losses, entropy_losses, reg_values, clip_fractions = [], [], [], [], []
        approx_kl_divs: list[float] = []
        continue_training = True
        for _ in range(self.n_epochs):
            approx_kl_divs = []
            for batch in self.rollout_buffer.get(self.batch_size):
                actions = batch.actions
                if isinstance(self.action_space, spaces.Discrete):
                    actions = actions.long().flatten()
                values, log_prob, entropy = self.policy.evaluate_actions(batch.observations, actions)
                values = values.flatten()
                advantages = self.minibatch_advantages(batch)
                ratio = th.exp(log_prob - batch.old_log_prob)
                policy_loss = -th.min(
                    advantages * ratio, advantages * th.clamp(ratio, 1 - clip_range, 1 + clip_range)
                ).mean()
                if clip_range_vf is not None:
                    values = batch.old_values + th.clamp(values - batch.old_values, -clip_range_vf, clip_range_vf)
                value_loss = F.mse_loss(batch.returns, values)
                entropy_loss = -th.mean(-log_prob) if entropy is None else -th.mean(entropy)
                reg = self.minibatch_regulariser(batch, epsilon, discount, beta)
                loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss + cfg.lam * reg
                with th.no_grad():
                    log_ratio = log_prob - batch.old_log_prob
                    approx_kl_divs.append(float(th.mean((th.exp(log_ratio) - 1) - log_ratio)))
                pg_losses.append(policy_loss.item())
                value_losses.append(value_loss.item())
                entropy_losses.append(entropy_loss.item())
                reg_values.append(reg.item())
                clip_fractions.append(th.mean((th.abs(ratio - 1) > clip_range).float()).item())
                if self.target_kl is not None and approx_kl_divs[-1] > 1.5 * self.target_kl:
                    continue_training = False
                    break
                self.policy.optimizer.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()
            self._n_updates += 1
            if not continue_training:
                break
        self.logger.record("train/entropy_loss", np.mean(entropy_losses))
        self.logger.record("train/policy_gradient_loss", np.mean(pg_losses))
        self.logger.record("train/value_loss", np.mean(value_losses))
        self.logger.record("train/approx_kl", np.mean(approx_kl_divs))
        self.logger.record("train/clip_fraction", np.mean(clip_fractions))
        self.logger.record("train/loss", loss.item())
        self.logger.record(
            "train/explained_variance",
            explained_variance(self.rollout_buffer.values.flatten(), self.rollout_buffer.returns.flatten()),
        )
        if hasattr(self.policy, "log_std"):
            self.logger.record("train/std", th.exp(self.policy.log_std).mean().item())
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/clip_range", clip_range)
        if clip_range_vf is not None:
            self.logger.record("train/clip_range_vf", clip_range_vf)
        self.logger.record("train/smoothing_regularizer", np.mean(reg_values))
        self.logger.record("train/smoothing_epsilon", epsilon)
