"""Policy smoothing defenses: TDRT-PPO (the paper's defense) and SA-PPO.

Paper §Defense method and appendix "TDRT-PPO Algorithm": each PPO minibatch adds

    λ · R,   R = mean_i  w_{t_i} · max_{ŝ ∈ B_ε(s_i)} D_KL(π(·|s_i) ‖ π(·|ŝ)),

where t_i is the timestep of s_i within its episode.  TDRT weights w_t = γ^t favour early
timesteps (the adversary steers the victim early; late states matter less for the clean
return); SA-PPO is the same with w_t = 1.  The clean branch π(·|s) is detached, so gradients
flow only through the perturbed branch.  For the Gaussian policies here (state-independent
σ) the KL is closed-form, Σ_j (μ_j(ŝ) − μ_j(s))² / (2σ_j²); σ is detached with the clean
branch, so the regulariser cannot be lowered by inflating the exploration noise.

Minibatch averaging (not the paper's plain sum) follows the SA-PPO reference code, so λ has
the scale of that code (the paper uses λ = 0.3 on Meta-World).  Like SB3, one Adam optimiser
and gradient clipping (max_grad_norm) serve policy and value; the reference PPO uses two
optimisers and no clipping.

The inner maximisation is selectable: ``pgd`` (SA-PPO's "SGLD": a random corner start, then
K sign-gradient steps of ε/K inside the ball), ``ibp`` (a differentiable upper bound by
interval bound propagation through the policy MLP) or ``crown-ibp`` (IBP intermediate bounds
and a CROWN backward pass, mixed with IBP by β ramped 0 → 1), written natively because
auto_LiRPA cannot be installed beside torch 2.13.  The defender's ε ramps linearly from 0 over the
first ``eps_ramp`` fraction of training.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from harness.core.errors import ConfigError
from harness.defenses.ppo import PPODefense
from harness.defenses.smoothing.algorithm import SmoothedPPO
from harness.defenses.smoothing.bounds import bound_kl, crown_ibp_action_bounds, ibp_action_bounds, ibp_kl_bound  # noqa: F401
from harness.defenses.smoothing.buffer import TimestepRolloutBuffer  # noqa: F401
from harness.defenses.smoothing.regulariser import (  # noqa: F401
    SmoothingConfig,
    pgd_max_kl,
    policy_kl,
    smoothing_regularizer,
    smoothing_weights,
)


class SmoothingDefense(PPODefense):
    """Shared by ``tdrt`` and ``sa-ppo``; they differ only in the weighting of R."""

    algorithm = SmoothedPPO
    weighting = "discounted"

    def __init__(self, spec, **config: Any):
        super().__init__(spec, **config)
        try:
            self.smoothing_config()  # typed and range-checked before any job runs
        except ConfigError as e:
            raise ConfigError(f"{spec.id}: {e}") from None

    def smoothing_config(self) -> SmoothingConfig:
        """``configs/smoothing.toml`` [default], overridden by this defense's config."""
        from harness.configs import smoothing_defaults

        fields = self.settings()
        values = {**smoothing_defaults(), **{k: v for k, v in self.config.items() if k in fields}}
        return SmoothingConfig(weighting=self.weighting, **values)

    @classmethod
    def settings(cls) -> set[str]:
        return {f.name for f in dataclasses.fields(SmoothingConfig)} - {"weighting"}

    def cache_config(self, scenario) -> dict[str, Any]:
        return {**super().cache_config(scenario), "smoothing": dataclasses.asdict(self.smoothing_config())}

    def algorithm_kwargs(self, ctx) -> dict[str, Any]:
        return {"smoothing": self.smoothing_config()}


class TDRTDefense(SmoothingDefense):
    weighting = "discounted"


class SAPPODefense(SmoothingDefense):
    weighting = "uniform"
