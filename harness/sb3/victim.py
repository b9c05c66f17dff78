"""The victim: a fixed policy and the frozen normaliser it observes through.

Attacks perturb in the normaliser's output space (where ε is measured), so the victim here
takes *normalised* observations; :meth:`Victim.normalize` maps raw env observations there.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Callable

import gymnasium as gym
import numpy as np
import torch

from harness.core.errors import ConfigError, MissingInputError, UnknownPluginError
from harness.core.protocol import Protocol
from harness.sb3.normalization import ObsNormalizer

SB3_ALGOS = ("ppo", "a2c", "sac", "td3", "ddpg", "dqn")


_ACTIVATIONS = {torch.nn.Tanh: (torch.tanh, torch.Tensor.tanh_), torch.nn.ReLU: (torch.relu, torch.Tensor.relu_)}
"""The actor's activation modules the fast path calls as functions (what their ``forward`` calls),
and their in-place forms for a layer's own output."""


def _deterministic_mean_action(policy) -> Callable[[np.ndarray], np.ndarray] | None:
    """SB3's ``predict(obs, deterministic=True)`` for a Gaussian actor-critic on vector
    observations, without the distribution objects and checks it builds on every call (three
    quarters of its time on a 256×256 actor, by profile) nor the modules' call machinery (hooks,
    dispatch: a third of what was left, 256 -> 172 µs a batch of 8 on the Meta-World victim, median
    of 7 rounds interleaved with the module calls on a busy pair): the functions those modules'
    ``forward`` calls — flatten, the actor's linear layers and activations in order, ``action_net``
    (the mean), clipped to the action space — on the modules' current parameters, so the same
    numbers (tests/test_victim.py).  None where another policy class or layout needs SB3's path.

    In the evaluator's loop every call follows the envs' steps, which leave the caches cold, and
    there each torch op and Python lookup costs several times what it costs in a tight loop
    (``python benchmarks/victim_forward.py``, the Meta-World quick victim, batches of 8: ~100 µs in
    a tight loop, 255–380 µs between env steps): so the activations work in place on their layer's
    output, the clip is one torch op on the mean (for a ``float32`` action space, where it gives
    ``np.clip``'s numbers), float32 observations reach torch without a conversion, and parameters
    are read from each module's parameter dict rather than through ``Module.__getattr__``.  Between
    env steps that is 11–13% less time than calling each module's function as before (an A/B
    alternating the two per step of one evaluation: 352–413 -> 319–363 µs; SB3 / this path
    2.06–2.10× -> 2.31–2.35× in that benchmark).
    """
    from stable_baselines3.common.distributions import DiagGaussianDistribution
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.torch_layers import FlattenExtractor

    if (
        type(policy) is not ActorCriticPolicy
        or not isinstance(policy.action_dist, DiagGaussianDistribution)
        or policy.squash_output
        or not isinstance(policy.action_space, gym.spaces.Box)
        or not isinstance(policy.observation_space, gym.spaces.Box)
        or type(policy.pi_features_extractor) is not FlattenExtractor
        or not isinstance(policy.mlp_extractor.policy_net, torch.nn.Sequential)
        or any(type(m) is not torch.nn.Linear and type(m) not in _ACTIVATIONS for m in policy.mlp_extractor.policy_net)
        or type(policy.action_net) is not torch.nn.Linear
    ):
        return None
    obs_shape, act_shape = policy.observation_space.shape, policy.action_space.shape
    low, high = policy.action_space.low, policy.action_space.high
    device = policy.device  # a loaded victim stays where it is; SB3's property walks the parameters
    # np.clip of the float32 mean keeps float32 only for float32 bounds: clamp those in torch, on
    # the mean's device
    bounds = (
        (torch.as_tensor(low, device=device), torch.as_tensor(high, device=device))
        if low.dtype == high.dtype == np.float32
        else None
    )
    on_cpu = device.type == "cpu"
    linear, flatten = torch.nn.functional.linear, len(obs_shape) > 1

    def act(obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs)
        single = obs.shape == obs_shape
        if single or obs.ndim != len(obs_shape) + 1:
            obs = obs.reshape((-1, *obs_shape))
        if obs.dtype != np.float32:  # what .float() does to a float64 tensor
            obs = obs.astype(np.float32)
        with torch.no_grad():
            x = torch.from_numpy(obs) if on_cpu else torch.as_tensor(obs, device=device)
            own = False  # whether x is a layer's output (else it may share the caller's memory)
            if flatten:  # FlattenExtractor's nn.Flatten()
                x = x.flatten(1)
            for m in policy.mlp_extractor.policy_net:  # read at each call: a replaced module is used
                if type(m) is torch.nn.Linear:
                    p = m._parameters
                    x, own = linear(x, p["weight"], p["bias"]), True
                else:  # in place on a layer's output, never on the caller's observations
                    function, in_place = _ACTIVATIONS[type(m)]
                    x = in_place(x) if own else function(x)
            p = policy.action_net._parameters
            mean = linear(x, p["weight"], p["bias"])
            if bounds is not None:
                mean = mean.clamp_(*bounds)
        actions = (mean.numpy() if on_cpu else mean.cpu().numpy()).reshape((-1, *act_shape))
        if bounds is None:
            actions = np.clip(actions, low, high)
        return actions[0] if single else actions

    return act


class Victim:
    def __init__(
        self,
        observation_space: gym.Space,
        action_space: gym.Space,
        normalizer: ObsNormalizer | Callable[[np.ndarray], np.ndarray] | None,
        policy: torch.nn.Module | None = None,
        act_fn: Callable[[np.ndarray], np.ndarray] | None = None,
        deterministic: bool = True,
    ):
        if policy is None and act_fn is None:
            raise ConfigError("a victim needs an SB3 policy or an act function")
        self.raw_observation_space = observation_space
        self.action_space = action_space
        self.normalizer = normalizer
        self.policy = policy
        self.deterministic = deterministic
        self._act_fn = act_fn
        self._mean_action = _deterministic_mean_action(policy) if deterministic and act_fn is None else None
        if isinstance(normalizer, ObsNormalizer):
            shape = observation_space.shape
            self.observation_space = gym.spaces.Box(-normalizer.clip, normalizer.clip, shape, np.float32)
        else:
            self.observation_space = observation_space

    def normalize(self, raw: np.ndarray) -> np.ndarray:
        if self.normalizer is None:
            return np.asarray(raw, dtype=np.float32)
        return self.normalizer(raw)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Batched actions on normalised observations."""
        if self._mean_action is not None:  # no gradients there either
            return self._mean_action(obs)
        with torch.no_grad():
            if self._act_fn is not None:
                return np.asarray(self._act_fn(obs))
            actions, _ = self.policy.predict(obs, deterministic=self.deterministic)  # type: ignore[union-attr]
        return actions

    @classmethod
    def from_sb3(cls, model, normalizer: ObsNormalizer | None, deterministic: bool = True) -> "Victim":
        """From an SB3 algorithm (``PPO``, ...) or a bare SB3 policy."""
        policy = getattr(model, "policy", model)
        policy.set_training_mode(False)
        return cls(
            policy.observation_space, policy.action_space, normalizer, policy=policy, deterministic=deterministic
        )


def parameter_digest(victim) -> str | None:
    """SHA-256 of the victim's torch parameters and buffers (None without a module): an attack
    cell compares it before and after, so a white-box attack that edits the victim is caught."""
    import hashlib

    policy = getattr(victim, "policy", None)
    if policy is None:
        return None
    h = hashlib.sha256()
    for name, tensor in sorted(policy.state_dict().items()):
        h.update(name.encode())
        h.update(tensor.detach().cpu().numpy().tobytes())
    return h.hexdigest()


def require_actor_critic(victim, attack_id: str) -> None:
    """White-box gradient attacks differentiate an SB3 actor-critic's action head (:func:`action_params`)."""
    from stable_baselines3.common.policies import ActorCriticPolicy

    from harness.core.errors import UnsupportedError

    if not isinstance(getattr(victim, "policy", None), ActorCriticPolicy):
        kind = type(getattr(victim, "policy", None)).__name__
        raise UnsupportedError(
            f"{attack_id} needs a victim with an SB3 actor-critic policy (PPO/A2C) to "
            f"differentiate; this victim's policy is {kind}"
        )


def action_params(policy, obs: torch.Tensor) -> torch.Tensor:
    """Differentiable mean of an SB3 actor-critic's Gaussian (Box actions), or its logits
    (Discrete actions), at normalised observations ``obs``."""
    features = policy.extract_features(obs, policy.pi_features_extractor)
    latent = policy.mlp_extractor.forward_actor(features)
    return policy.action_net(latent)


def _not_a_model(path, why) -> str:
    reason = str(why).strip().splitlines()[-1] if str(why).strip() else type(why).__name__
    return f"{path} is not a readable SB3 model file ({reason}); pass the .zip that SB3's model.save() wrote"


def sb3_algorithm(name: str) -> type:
    """The SB3 algorithm class for ``name`` ("ppo", "sac", ...)."""
    import stable_baselines3 as sb3

    if name not in SB3_ALGOS:
        raise UnknownPluginError("algorithm", name, list(SB3_ALGOS))
    return getattr(sb3, name.upper())


def detect_algorithm(model_path: Path) -> type:
    """The SB3 algorithm class that saved ``model_path`` (read from the zip's data, not guessed)."""
    from stable_baselines3.common.save_util import load_from_zip_file

    if not Path(model_path).is_file():
        raise MissingInputError(f"model {model_path} does not exist")
    try:
        data, _, _ = load_from_zip_file(model_path, load_data=True, device="cpu", print_system_info=False)
    except Exception as e:  # noqa: BLE001 — whatever SB3 raises on a bad file, the file is the problem
        raise MissingInputError(_not_a_model(model_path, e)) from None
    if not isinstance(data, dict) or "policy_class" not in data:
        raise MissingInputError(_not_a_model(model_path, "it has no SB3 'data' member naming its policy"))
    module = getattr(data.get("policy_class"), "__module__", "")
    for name in ("sac", "td3", "ddpg", "dqn"):
        if f"stable_baselines3.{name}." in module:
            return sb3_algorithm(name)
    return sb3_algorithm("ppo" if "clip_range" in data else "a2c")


def load_normalizer(path: Path, protocol: Protocol) -> ObsNormalizer:
    """Our ``normalizer.json``, or the ``VecNormalize`` pickle SB3 users save with their model.

    A foreign VecNormalize gets the protocol's std floor: ε is measured in the protocol's
    normalised space for every victim, so that results stay comparable.
    """
    from stable_baselines3.common.vec_env import VecNormalize

    path = Path(path)
    if not path.is_file():
        raise MissingInputError(f"normalizer {path} does not exist")
    if path.suffix == ".json":
        try:
            normalizer = ObsNormalizer.from_dict(json.loads(path.read_text()))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ConfigError(f"normalizer {path} is not valid JSON ({e})") from None
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise ConfigError(
                f"normalizer {path} needs numbers under 'mean', 'var' (one per observation "
                f"dimension), 'std_floor' and 'clip' ({type(e).__name__}: {e})"
            ) from None
        if normalizer.mean.shape != normalizer.var.shape or normalizer.mean.ndim != 1:
            raise ConfigError(
                f"normalizer {path}: 'mean' and 'var' must be lists of the same length, got "
                f"shapes {normalizer.mean.shape} and {normalizer.var.shape}"
            )
        if not (
            np.all(np.isfinite(normalizer.mean)) and np.all(np.isfinite(normalizer.var)) and np.all(normalizer.var >= 0)
        ):
            raise ConfigError(f"normalizer {path}: 'mean' must be finite and 'var' finite and ≥ 0")
        if normalizer.std_floor < protocol.obs_std_floor:  # ε must mean the same for every victim
            normalizer = dataclasses.replace(normalizer, std_floor=protocol.obs_std_floor)
        return normalizer
    import pickle

    try:
        with open(path, "rb") as f:
            vn = pickle.load(f)
    except Exception as e:  # noqa: BLE001  (unpickling can raise nearly anything)
        raise ConfigError(
            f"{path} is neither a normalizer.json nor a readable pickled SB3 VecNormalize ({type(e).__name__}: {e})"
        ) from None
    if not isinstance(vn, VecNormalize):
        raise ConfigError(f"{path} is neither a normalizer.json nor a pickled SB3 VecNormalize")
    return ObsNormalizer.from_vec_normalize(vn, protocol.obs_std_floor)


def load_sb3_victim(
    model_path: Path, normalizer_path: Path | None, protocol: Protocol, algorithm: type | None = None
) -> Victim:
    """A victim from an SB3 ``.zip`` (PPO unless ``algorithm`` says otherwise) and its normaliser."""
    from stable_baselines3 import PPO

    if not Path(model_path).is_file():
        raise MissingInputError(f"victim model {model_path} does not exist")
    try:
        model = (algorithm or PPO).load(model_path, device="cpu")
    except Exception as e:  # noqa: BLE001 — as in detect_algorithm
        raise MissingInputError(_not_a_model(model_path, e)) from None
    normalizer = None
    if normalizer_path is not None and Path(normalizer_path).exists():
        normalizer = load_normalizer(Path(normalizer_path), protocol)
    return Victim.from_sb3(model, normalizer, deterministic=protocol.deterministic_victim)
