"""Bound-based inner maximisation: IBP and CROWN-IBP upper bounds on max_ŝ KL over the ε-ball.

Written natively because auto_LiRPA cannot be installed beside torch 2.13 (SPEC §9).
"""

from __future__ import annotations

import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy

from harness.core.errors import UnsupportedError

_MONOTONE = (th.nn.Tanh, th.nn.ReLU, th.nn.Sigmoid, th.nn.LeakyReLU, th.nn.ELU, th.nn.Identity)


def _ibp_linear(layer: th.nn.Linear, lo: th.Tensor, hi: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    mid, rad = (hi + lo) / 2, (hi - lo) / 2
    mid = F.linear(mid, layer.weight, layer.bias)
    rad = F.linear(rad, layer.weight.abs())
    return mid - rad, mid + rad


def ibp_action_bounds(policy: ActorCriticPolicy, obs: th.Tensor, epsilon: float) -> tuple[th.Tensor, th.Tensor]:
    """Interval bounds of the action mean over the ε-ball, walking the actor in forward order.

    (The WocaR reference code walks modules in registration order, which bounds the wrong
    function; here the order is the forward pass: flatten → policy_net → action_net.)
    """
    from stable_baselines3.common.torch_layers import FlattenExtractor

    if not isinstance(policy.pi_features_extractor, FlattenExtractor):
        raise UnsupportedError("the IBP regulariser supports MLP policies only; use solver='pgd'")
    lo, hi = (obs - epsilon).flatten(1), (obs + epsilon).flatten(1)
    for layer in [*policy.mlp_extractor.policy_net, policy.action_net]:
        if isinstance(layer, th.nn.Linear):
            lo, hi = _ibp_linear(layer, lo, hi)
        elif isinstance(layer, _MONOTONE):
            lo, hi = layer(lo), layer(hi)
        else:
            raise UnsupportedError(f"no interval rule for {type(layer).__name__}")
    return lo, hi


def _tanh_relaxation(lo: th.Tensor, hi: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """Sound linear bounds a·z + b_lo ≤ tanh(z) ≤ a·z + b_hi on [lo, hi] (chord slope a).

    The intercepts are the extremes of tanh(z) − a·z over the interval: at its ends or
    where tanh'(z) = a, i.e. z = ±atanh(√(1 − a)).
    """
    width = (hi - lo).clamp_min(1e-9)
    a = ((th.tanh(hi) - th.tanh(lo)) / width).clamp(1e-9, 1.0)
    z_star = th.atanh(th.sqrt((1 - a).clamp(0, 1 - 1e-7)))
    candidates = [lo, hi]
    for z in (z_star, -z_star):
        candidates.append(th.where((z >= lo) & (z <= hi), z, lo))  # outside: a duplicate of an end
    g = th.stack([th.tanh(z) - a * z for z in candidates])
    return a, g.min(0).values, g.max(0).values


def crown_ibp_action_bounds(policy: ActorCriticPolicy, obs: th.Tensor, epsilon: float) -> tuple[th.Tensor, th.Tensor]:
    """CROWN-IBP: IBP bounds for the hidden pre-activations, then one backward linear pass
    from the action mean to the input, concretised over the ε-ball (tanh MLPs)."""
    linears = [m for m in [*policy.mlp_extractor.policy_net, policy.action_net] if isinstance(m, th.nn.Linear)]
    acts = [m for m in policy.mlp_extractor.policy_net if not isinstance(m, th.nn.Linear)]
    if not all(isinstance(m, th.nn.Tanh) for m in acts) or len(acts) != len(linears) - 1:
        raise UnsupportedError("CROWN-IBP is implemented for Linear/Tanh policy networks; use solver='ibp'")
    x0 = obs.flatten(1)
    lo, hi = x0 - epsilon, x0 + epsilon
    relax = []
    for layer in linears[:-1]:  # IBP through the hidden layers, keeping pre-activation bounds
        lo, hi = _ibp_linear(layer, lo, hi)
        relax.append(_tanh_relaxation(lo, hi))
        lo, hi = th.tanh(lo), th.tanh(hi)
    out = []
    for sign in (1.0, -1.0):  # upper bound of sign·μ
        lam = sign * linears[-1].weight.unsqueeze(0).expand(len(x0), -1, -1)  # B × out × hidden
        offset = sign * linears[-1].bias.unsqueeze(0).expand(len(x0), -1)
        for layer, (a, b_lo, b_hi) in zip(reversed(linears[:-1]), reversed(relax)):
            pos, neg = lam.clamp_min(0), lam.clamp_max(0)
            offset = offset + (pos * b_hi.unsqueeze(1) + neg * b_lo.unsqueeze(1)).sum(-1)
            lam = lam * a.unsqueeze(1)  # same slope for both lines
            offset = offset + lam @ layer.bias
            lam = lam @ layer.weight
        upper = (lam @ x0.unsqueeze(-1)).squeeze(-1) + epsilon * lam.abs().sum(-1) + offset
        out.append(sign * upper)
    return out[1], out[0]


def bound_kl(
    policy: ActorCriticPolicy, obs: th.Tensor, clean: th.Tensor, epsilon: float, method: str = "ibp", beta: float = 1.0
) -> th.Tensor:
    """Per-sample upper bound on max_ŝ KL: Σ max(|lb − μ|, |ub − μ|)² / (2σ²).

    ``method``: "ibp", or "crown-ibp" (bounds β·IBP + (1 − β)·CROWN-IBP, a convex combination
    of two sound bounds, hence sound).
    """
    if isinstance(policy.action_space, spaces.Discrete):
        raise UnsupportedError("bound-based regularisers are implemented for Gaussian policies; use solver='pgd'")
    lo, hi = ibp_action_bounds(policy, obs, epsilon)
    if method == "crown-ibp" and beta < 1:  # at β = 1 (end of the ramp) it is IBP: skip the backward pass
        c_lo, c_hi = crown_ibp_action_bounds(policy, obs, epsilon)
        lo, hi = beta * lo + (1 - beta) * c_lo, beta * hi + (1 - beta) * c_hi
    gap = th.max((lo - clean).abs(), (hi - clean).abs())
    return (gap**2 / (2 * th.exp(2 * policy.log_std.detach()))).sum(-1)


def ibp_kl_bound(policy: ActorCriticPolicy, obs: th.Tensor, clean: th.Tensor, epsilon: float) -> th.Tensor:
    return bound_kl(policy, obs, clean, epsilon, "ibp")
