"""The threat model's process boundary: a plugin attack runs in a process of its own.

Python cannot hide an object from code in the same process (a frame, a closure, ``gc`` or a
bound method's ``__self__`` reach anything), so the access model of a third-party attack is
enforced by where the victim lives, not by attribute hiding.  :func:`make_attack` gives the
pipeline, for a sandboxed attack, a :class:`SandboxedAttack`: a stand-in with the attack's
interface whose calls (``load``, ``reset``, ``episode_start``, ``perturb``, ``fit``) run in a
child process (forked from a server process that holds only the harness) that never holds the victim:

- no-box: the child has the spaces and ε.  To fit, it trains on ``ctx.mhat(n_envs)``, an M̂
  that the harness process serves (SB3's ``SubprocVecEnv`` with the roles reversed: the
  child sends actions, the harness steps the adversary's task with the real victim inside
  and sends back observations, rewards and infos without victim actions);
- black-box: also victim actions on queried observations, answered by the harness process;
  ``ctx.wrap_mhat(venv)`` builds M̂ over the child's own env with those queries inside;
- white-box: also a copy of the victim's torch module, loaded in the child from a file the
  harness writes; the harness checks the copy's parameter digest at the end of the cell (and
  its own victim's, as for every cell), so a plugin that edits the module it was given fails
  its cell.

The harness projects every falsified observation around its own copy of the true state, so
nothing the child does to its inputs moves the ball.  A plugin that raises fails its cell with
the child's traceback; one that kills its process fails its cell too.  Which attacks run here:
every attack whose code is not the harness's own (``BENCH_SANDBOX=all`` sandboxes the built-in
ones as well, e.g. to check that the boundary changes no result; ``BENCH_SANDBOX=plugins`` is
the default).

The process boundary alone runs the child as the same user on the same file system; for every
third-party attack the child is therefore started in the operating-system jail of
:mod:`harness.pipeline.jail` (namespaces, a file system of code and the job's own artifacts
only, resource limits), which says what is and is not contained.  The plugin's module is still
imported, and its class constructed, in the harness process for registration and planning
(``bench submission validate`` imports it first in a child of its own).  Leaderboard entries
are re-evaluated by the harness from the submitted code.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import pickle
import socket
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path
from typing import Any, Callable

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from harness.attacks.base import FitContext
from harness.core import registry
from harness.core import workers as workers_protocol
from harness.core.errors import AccessDenied, BenchError
from harness.core.specs import AccessModel, AttackSpec
from harness.pipeline import jail as jails

SANDBOX_ENV = "BENCH_SANDBOX"


class PluginError(RuntimeError):
    """A sandboxed plugin raised, or its process died; the message carries the child's traceback."""


class PluginLimitError(BenchError):
    """A jailed plugin hit one of its job's limits (memory, time, processes, file size)."""


class JailUnavailable(BenchError):
    """Third-party code was asked to run where the jail cannot start (and ``BENCH_JAIL`` is not off)."""


def is_third_party(spec: AttackSpec) -> bool:
    return not spec.entry_point.startswith("harness.")


_WARNED: set[str] = set()


def check_jail(spec: AttackSpec) -> bool:
    """Whether ``spec``'s sandboxed attack runs in the jail.  Third-party code where the jail cannot
    start: refused (:class:`JailUnavailable`), or with ``BENCH_JAIL=off`` run with one loud warning
    (its records say "not jailed").  The harness's own attacks (``BENCH_SANDBOX=all``) are jailed
    where the jail starts and run behind the process boundary elsewhere."""
    if jails.mode() == "off":
        if is_third_party(spec) and spec.id not in _WARNED:
            _WARNED.add(spec.id)
            print(
                f"bench: WARNING: attack {spec.id!r} runs without the jail ({jails.JAIL_ENV}=off): it can read "
                "and write whatever this user can; its records say 'not jailed' and stay off the leaderboard",
                file=sys.stderr,
            )
        return False
    reason = jails.unavailable()
    if reason is None:
        return True
    if is_third_party(spec):
        raise JailUnavailable(
            f"attack {spec.id!r} is third-party code and the jail cannot start here: {reason}; "
            f"install bubblewrap, or set {jails.JAIL_ENV}=off to run it behind the process "
            "boundary only (its records then stay off the leaderboard)"
        )
    return False


def sandbox_mode() -> str:
    """``BENCH_SANDBOX``: ``plugins`` (default: third-party attacks only) or ``all``."""
    mode = os.environ.get(SANDBOX_ENV, "plugins")
    if mode not in ("plugins", "all"):
        raise BenchError(f"{SANDBOX_ENV}={mode!r}: use 'plugins' (the default) or 'all'")
    return mode


def is_sandboxed(spec: AttackSpec) -> bool:
    """Whether ``spec``'s attack runs behind the process boundary (every attack not in ``harness``)."""
    return sandbox_mode() == "all" or not spec.entry_point.startswith("harness.")


def runnable_attack(id: str, **config: Any):
    """The attack the pipeline runs (built by :func:`harness.core.registry.make_attack`): the plugin object itself for the harness's own attacks, a
    :class:`SandboxedAttack` for third-party ones."""
    attack = registry.make_attack(id, **config)
    return SandboxedAttack(attack) if is_sandboxed(attack.spec) else attack


# --- the channel: calls both ways over one pipe ------------------------------------------


class Channel:
    """Calls over a ``multiprocessing`` connection, in both directions: while one side waits for
    the answer to its call it serves the other side's calls (the child's victim queries while
    the harness waits for ``perturb``; the harness's curve episodes while the child trains)."""

    def __init__(
        self,
        conn,
        handlers: dict[str, Callable[..., Any]],
        describe_peer: Callable[[], str],
        deadline: float | None = None,
        on_deadline: Callable[[], BaseException] | None = None,
    ):
        self.conn, self.handlers, self.describe_peer = conn, handlers, describe_peer
        self.deadline, self.on_deadline = deadline, on_deadline  # time.monotonic() by which the peer must be done

    def call(self, method: str, *args: Any) -> Any:
        self.conn.send(("call", method, args))
        return self._serve_until_reply()

    def serve_forever(self) -> None:
        while True:
            self._serve_one(self._recv())

    def _recv(self):
        try:
            if self.deadline is not None:
                while not self.conn.poll(min(1.0, max(0.0, self.deadline - time.monotonic()))):
                    if time.monotonic() >= self.deadline:
                        raise self.on_deadline() if self.on_deadline else PluginError("the peer ran out of time")
            return self.conn.recv()
        except (EOFError, ConnectionError, OSError):
            raise PluginError(self.describe_peer()) from None
        except (pickle.UnpicklingError, ValueError, TypeError, AttributeError, ImportError):
            # e.g. several forked copies of the child writing at once: the pipe no longer holds messages
            raise PluginError(f"{self.describe_peer()}: its messages could not be read") from None

    def _serve_until_reply(self) -> Any:
        while True:
            message = self._recv()
            if message[0] == "reply":
                return message[1]
            if message[0] == "error":
                _, kind, text = message
                raise _bench_error(kind, text)
            self._serve_one(message)

    def _serve_one(self, message) -> None:
        _, method, args = message
        handler = self.handlers.get(method)
        try:
            if handler is None:
                raise AccessDenied(f"the harness does not answer {method!r} for this attack's access model")
            value = handler(*args)
        except _Exit:
            self.conn.send(("reply", None))
            raise
        except BenchError as e:  # bad input stays one line on the other side (e.g. AccessDenied)
            self.conn.send(("error", type(e).__name__, str(e)))
        except BaseException:  # noqa: BLE001 — every failure goes back to the caller
            self.conn.send(("error", "error", traceback.format_exc()))
        else:
            self.conn.send(("reply", value))


def _bench_error(kind: str, text: str) -> Exception:
    """The exception to raise for an error the other side sent: the same :class:`BenchError`
    class for bad input, :class:`PluginError` (with the traceback) for anything else."""
    from harness.core import errors

    cls = getattr(errors, kind, None)
    if isinstance(cls, type) and issubclass(cls, BenchError) and cls is not errors.UnknownPluginError:
        return cls(text)
    return PluginError(text)


class _Exit(Exception):
    """Raised by the child's ``close`` handler to leave its loop."""


# --- the harness side ----------------------------------------------------------------------


class SandboxedAttack:
    """The harness-side stand-in for a sandboxed attack: the attack's interface, its calls run in
    the child.  Declarations (spec, access, needs_fit, needs, settings, cache_config) are the
    plugin's own; the child starts at :meth:`load` (evaluation) or :meth:`fit`."""

    sandboxed = True

    def __init__(self, attack):
        self._plan = attack  # the plugin object for declarations only; it never meets a victim
        self.spec = attack.spec
        self.config = dict(attack.config)
        self.needs_fit, self.needs = attack.needs_fit, tuple(attack.needs)
        self.batch_all_episodes = bool(attack.batch_all_episodes)
        self.protocol = attack.protocol
        self.episode_rngs: list = []
        self._process = None
        self._channel: Channel | None = None
        self._victim = None
        self._mhats: dict[int, Any] = {}
        self._handles = itertools.count(1)
        self._fit_ctx = None
        self._jail: jails.Jail | None = None
        self._phase = "evaluation"

    @property
    def boundary(self) -> dict[str, Any]:
        """What a record says about how the plugin ran: the jail's description (namespaces,
        limits), or ``{"boundary": "process", "jail": None}`` without it."""
        return self._jail.describe() if self._jail is not None else jails.not_jailed()

    @property
    def access(self) -> AccessModel:
        return self.spec.access

    def cache_config(self, scenario) -> dict[str, Any]:
        return self._plan.cache_config(scenario)

    def fit_budget(self, budget):
        return self._plan.fit_budget(budget)

    def adversary_budget(self, budget):
        return self._plan.adversary_budget(budget)

    def demo_episodes(self, protocol) -> int:
        return self._plan.demo_episodes(protocol)

    def check_victim(self, victim) -> None:
        """Checked in the child against what the attack may see (:meth:`open`)."""

    # -- lifecycle --
    def open(
        self,
        victim,
        epsilon: float,
        seed: int,
        readable: tuple[Path, ...] = (),
        writable: tuple[Path, ...] = (),
        limits: dict[str, Any] | None = None,
    ) -> None:
        """Start the child with the attack and its view of ``victim`` (the victim stays here).  In
        the jail it sees, of the file system outside its code, only ``readable`` (read-only: the
        artifacts it is handed) and ``writable`` (its own artifact folder), within ``limits``
        (:class:`harness.pipeline.jail.Limits` as a dict; default: from the environment)."""
        if self._process is not None:
            return
        self._victim = victim
        handlers: dict[str, Callable[..., Any]] = {
            "normalize": victim.normalize,
            "mhat_open": self._mhat_open,
            "env_call": self._env_call,
        }
        if self.access is not AccessModel.NO_BOX:
            handlers["victim_act"] = lambda obs: victim.act(np.asarray(obs, dtype=np.float32))
        module_file = _module_file(self.spec)
        if check_jail(self.spec):
            from multiprocessing.connection import Connection

            limits = jails.Limits(**limits) if limits else jails.Limits.from_environment()
            plugin_dir = Path(module_file).parent if module_file and is_third_party(self.spec) else None
            self._jail = jails.Jail(
                self.spec.id, limits, plugin_dir, readable=tuple(readable), writable=tuple(writable)
            )
            ours, theirs = socket.socketpair()
            try:
                self._process = _Jailed(self._jail.start(theirs.fileno()))
            finally:
                theirs.close()
            self._channel = Channel(
                Connection(ours.detach()),
                handlers,
                self._describe_death,
                deadline=time.monotonic() + limits.timeout_s,
                on_deadline=self._out_of_time,
            )
        else:
            context = _context()
            parent, child = context.Pipe()
            self._channel = Channel(parent, handlers, self._describe_death)
            self._process = context.Process(target=child_main, args=(child,), name=f"bench-sandbox-{self.spec.id}")
            self._process.start()
            child.close()
        self._call(
            "init", self.spec, self.config, self.protocol, module_file, self._victim_view_data(victim, epsilon), seed
        )

    def close(self) -> None:
        for handle in list(self._mhats):
            self._env_call(handle, "close")
        if self._process is not None:
            try:
                if self._process.is_alive() and self._channel is not None:
                    self._channel.call("close")
            except (PluginError, BrokenPipeError, OSError):
                pass
            self._process.join(timeout=10)
            if self._process.is_alive():
                self._process.kill()
                self._process.join()
        self._process, self._channel = None, None
        if self._jail is not None:
            self._jail.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):  # a cell that ended with an error must not leave its child behind
        try:
            if self._process is not None and self._process.is_alive():
                self._process.kill()
        except Exception:  # noqa: BLE001
            pass

    # -- the attack interface --
    def load(self, folder: Path | None, upstream: dict[str, Path]) -> None:
        self._phase = "evaluation"
        self._call("load", None if folder is None else str(folder), {k: str(v) for k, v in upstream.items()})

    def reset(self, n_envs: int, rng: np.random.Generator, epsilon: float) -> None:
        self.n_envs, self.rng, self.epsilon = n_envs, rng, epsilon
        self._call("reset", n_envs, rng, epsilon)

    def episode_start(self, mask: np.ndarray) -> None:
        rows = {int(i): self.episode_rngs[i] for i in np.flatnonzero(mask)} if self.episode_rngs else {}
        self._call("episode_start", np.asarray(mask, bool), rows)

    def perturb(self, s: np.ndarray, victim, raw: np.ndarray) -> np.ndarray:
        return self._call("perturb", s, raw)

    def fit(self, ctx) -> dict[str, Any]:
        self._fit_ctx, self._phase = ctx, "fit"
        curve = ctx.curve
        handlers = self._channel.handlers if self._channel else {}
        if curve is not None:

            def record(steps, batch_all, extra):
                return curve.record(steps, lambda s, v, raw: self._call("curve_perturb", s, raw), batch_all, **extra)

            handlers["curve_record"] = record
        curve_data = None if curve is None else {"every": curve.every, "episodes": curve.episodes}
        return self._call(
            "fit",
            {
                "scenario": ctx.scenario.id,
                "budget": ctx.budget,
                "epsilon": ctx.epsilon,
                "seed": ctx.seed,
                "out_dir": str(ctx.out_dir),
                "show_progress": ctx.show_progress,
                "upstream": {k: str(v) for k, v in ctx.upstream.items()},
                "curve": curve_data,
            },
        )

    def copy_digest(self) -> str | None:
        """The parameter digest of the white-box copy the child holds (None for other access models)."""
        return self._call("digest")

    # -- serving M̂ to a no-box child --
    def _mhat_open(self, n_envs: int):
        """``ctx.mhat(n_envs)`` of the harness's own FitContext (the victim inside), kept here."""
        if self._fit_ctx is None:
            raise AccessDenied("M̂ is served while the attack fits, not during evaluation")
        venv = self._fit_ctx.mhat(n_envs)
        handle = next(self._handles)
        self._mhats[handle] = venv
        return handle, venv.observation_space, venv.action_space, venv.num_envs, venv.epsilon

    ENV_METHODS = ("reset", "step", "close", "seed", "get_attr", "ball")

    def _env_call(self, handle: int, method: str, *args):
        if method not in self.ENV_METHODS:
            raise AccessDenied(f"M̂ served by the harness answers {', '.join(self.ENV_METHODS)}, not {method!r}")
        venv = self._mhats[handle]
        if method == "step":
            venv.step_async(args[0])
            return venv.step_wait()
        if method == "get_attr":  # attributes of the task's envs (below M̂), never of M̂ itself
            return venv.venv.get_attr(*args)
        if method == "ball":
            return venv.ball
        if method == "close":
            self._mhats.pop(handle)
        return getattr(venv, method)(*args)

    # -- plumbing --
    def _call(self, method: str, *args: Any) -> Any:
        if self._channel is None:
            raise RuntimeError(f"the sandbox of {self.spec.id} is not open")
        try:
            return self._channel.call(method, *args)
        except PluginError as e:
            limit = self._jail.explain(str(e), self._exitcode()) if self._jail is not None else None
            if limit is None:
                raise
            self._stop()
            raise PluginLimitError(f"attack {self.spec.id!r} exceeded {limit} during {self._phase}") from None

    def _exitcode(self) -> int | None:
        if self._process is None:
            return None
        self._process.join(timeout=5)
        return self._process.exitcode

    def _describe_death(self) -> str:
        return f"the sandbox process of attack {self.spec.id!r} died (exit code {self._exitcode()})"

    def _stop(self) -> None:
        """End the child now (the jail's every process with it: they live in its PID namespace)."""
        if self._process is not None and self._process.is_alive():
            self._process.kill()
            self._process.join()

    def _out_of_time(self) -> BaseException:
        self._stop()
        limit = self._jail.limits.timeout_s if self._jail is not None else 0
        return PluginLimitError(f"attack {self.spec.id!r} exceeded its time limit of {limit:g} s during {self._phase}")

    def _victim_view_data(self, victim, epsilon: float) -> dict[str, Any]:
        from harness.sb3.normalization import ObsNormalizer

        data: dict[str, Any] = {
            "observation_space": victim.observation_space,
            "action_space": victim.action_space,
            "raw_observation_space": victim.raw_observation_space,
            "epsilon": epsilon,
            "access": self.access,
            "policy_bytes": None,
            "deterministic": victim.deterministic,
            "normalizer": victim.normalizer if isinstance(victim.normalizer, ObsNormalizer) else None,
            "remote_normalize": not (victim.normalizer is None or isinstance(victim.normalizer, ObsNormalizer)),
        }
        if self.access is AccessModel.WHITE_BOX:
            if victim.policy is None:
                raise AccessDenied("this victim has no torch module, so white-box attacks cannot run on it")
            with tempfile.TemporaryDirectory(prefix="bench-whitebox-") as folder:
                path = Path(folder) / "policy.pt"
                victim.policy.save(str(path))  # SB3's own format: constructor arguments and state dict
                data["policy_bytes"] = path.read_bytes()  # through the pipe: the jail sees no file of ours
            data["policy_class"] = f"{type(victim.policy).__module__}.{type(victim.policy).__qualname__}"
        return data


class _Jailed:
    """A jailed child (a ``bwrap`` process) with the parts of ``multiprocessing.Process`` used here."""

    def __init__(self, popen: subprocess.Popen):
        self.popen = popen

    def is_alive(self) -> bool:
        return self.popen.poll() is None

    def join(self, timeout: float | None = None) -> None:
        try:
            self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            pass

    def kill(self) -> None:
        self.popen.kill()  # bwrap's --die-with-parent and PID namespace take every process of the jail

    @property
    def exitcode(self) -> int | None:
        return self.popen.poll()


def _context():
    """Children fork from a server process that imported the harness, never this process's
    memory (the server never held a victim): :func:`harness.core.workers.child_context`."""
    return workers_protocol.child_context(__name__)


def _module_file(spec: AttackSpec) -> str | None:
    module = sys.modules.get(spec.entry_point.partition(":")[0])
    return getattr(module, "__file__", None)


# --- the child side ------------------------------------------------------------------------


def _import_plugin(spec: AttackSpec, module_file: str | None):
    """The plugin class, importing its module by name or, for a submission, from its file."""
    import importlib
    import importlib.util

    name, _, attr = spec.entry_point.partition(":")
    try:
        module = importlib.import_module(name)
    except ImportError:
        if module_file is None:
            raise
        loader_spec = importlib.util.spec_from_file_location(name, module_file)
        assert loader_spec is not None and loader_spec.loader is not None
        module = importlib.util.module_from_spec(loader_spec)
        sys.modules[name] = module
        saved = registry.attack_registry.copy(), registry.defense_registry.copy()
        try:
            loader_spec.loader.exec_module(module)  # a submission registers itself when imported
        finally:
            registry.attack_registry.clear(), registry.attack_registry.update(saved[0])
            registry.defense_registry.clear(), registry.defense_registry.update(saved[1])
    cls = getattr(module, attr)
    registry.attack_registry.check(cls, spec.id)
    return cls


class _ChildState:
    def __init__(self):
        self.attack = None
        self.view = None
        self.copy = None
        self.channel: Channel | None = None
        self.curve_perturb: Callable | None = None
        self.normalize: Callable | None = None
        self.view_data: dict[str, Any] = {}


def child_main(conn) -> None:
    """The child's loop: serve the harness's calls on ``conn`` until it closes the attack."""
    # importing this module imported the harness package, which registered its scenarios
    import torch

    torch.set_num_threads(1)  # as the harness's own jobs (core.seeding): two processes take turns
    state = _ChildState()
    handlers = {
        "init": lambda *a: _init(state, *a),
        "load": lambda folder, upstream: state.attack.load(
            None if folder is None else Path(folder), {k: Path(v) for k, v in upstream.items()}
        ),
        "reset": lambda n, rng, eps: state.attack.reset(n, rng, eps),
        "episode_start": lambda mask, rows: _episode_start(state, mask, rows),
        "perturb": lambda s, raw: _perturb(state, s, raw),
        "fit": lambda data: _fit(state, data),
        "curve_perturb": lambda s, raw: state.curve_perturb(s, state.view, raw),
        "digest": lambda: _digest(state),
        "close": _close,
    }
    state.channel = Channel(conn, handlers, lambda: "the harness process went away")
    try:
        state.channel.serve_forever()
    except (_Exit, PluginError):
        pass


def _close():
    raise _Exit()


def _init(
    state: _ChildState,
    spec: AttackSpec,
    config: dict,
    protocol,
    module_file: str | None,
    view_data: dict[str, Any],
    seed: int,
) -> None:
    from harness.core.seeding import seed_everything
    from harness.core.threat import BlackBoxView, NoBoxView, WhiteBoxView

    seed_everything(seed)  # as the harness seeds a cell it runs itself
    cls = _import_plugin(spec, module_file)
    state.attack = cls(spec=spec, **config)
    state.attack.protocol = protocol
    spaces = (view_data["observation_space"], view_data["action_space"], view_data["epsilon"])
    access = view_data["access"]
    if access is AccessModel.NO_BOX:
        state.view = NoBoxView(*spaces)
    elif access is AccessModel.BLACK_BOX:
        state.view = BlackBoxView(*spaces, lambda obs: state.channel.call("victim_act", obs))
    else:
        state.copy = _victim_copy(view_data)
        state.view = WhiteBoxView(*spaces, state.copy.act, state.copy.policy)
    if view_data["normalizer"] is not None:
        state.normalize = view_data["normalizer"]
    elif view_data["remote_normalize"]:  # a normaliser that is not data: the harness applies it
        state.normalize = lambda raw: state.channel.call("normalize", raw)
    else:
        state.normalize = lambda raw: np.asarray(raw, dtype=np.float32)
    state.view_data = view_data
    state.attack.check_victim(state.copy if state.copy is not None else state.view)


def _victim_copy(view_data: dict[str, Any]):
    """The white-box copy: the victim's SB3 policy rebuilt from the file the harness wrote."""
    import importlib

    from harness.sb3.victim import Victim

    module, _, name = view_data["policy_class"].rpartition(".")
    with tempfile.TemporaryDirectory(prefix="bench-whitebox-") as folder:
        path = Path(folder) / "policy.pt"
        path.write_bytes(view_data["policy_bytes"])
        policy = getattr(importlib.import_module(module), name).load(str(path), device="cpu")
    policy.set_training_mode(False)
    return Victim(
        view_data["raw_observation_space"],
        view_data["action_space"],
        view_data["normalizer"],
        policy=policy,
        deterministic=view_data["deterministic"],
    )


def _episode_start(state: _ChildState, mask: np.ndarray, rows: dict[int, np.random.Generator]) -> None:
    if rows:
        rngs = list(state.attack.episode_rngs) if len(state.attack.episode_rngs) == len(mask) else [None] * len(mask)
        for i, rng in rows.items():
            rngs[i] = rng
        state.attack.episode_rngs = rngs
    state.attack.episode_start(mask)


def _perturb(state: _ChildState, s: np.ndarray, raw: np.ndarray) -> np.ndarray:
    out = state.attack.perturb(s, state.view, raw)
    return np.asarray(out)


def _digest(state: _ChildState) -> str | None:
    from harness.sb3.victim import parameter_digest

    return None if state.copy is None else parameter_digest(state.copy)


def _fit(state: _ChildState, data: dict[str, Any]) -> dict[str, Any]:
    from harness.engine.mhat import MHatVecEnv

    scenario = registry.scenario_spec(data["scenario"])
    epsilon, access = data["epsilon"], state.view_data["access"]
    channel = state.channel

    def wrap_mhat(venv):
        if access is AccessModel.NO_BOX:
            raise AccessDenied(
                "a no-box attack trains on ctx.mhat(n_envs), the M̂ the harness serves; it cannot "
                "wrap an env of its own around the victim"
            )
        return MHatVecEnv.for_scenario(
            venv, scenario, lambda obs: channel.call("victim_act", obs), state.normalize, epsilon
        )

    curve = None if data["curve"] is None else _RemoteCurve(channel, **data["curve"])
    ctx = SandboxFitContext(
        scenario,
        state.attack.protocol,
        data["budget"],
        state.view,
        epsilon,
        data["seed"],
        Path(data["out_dir"]),
        data["show_progress"],
        normalize=state.normalize,
        upstream={k: Path(v) for k, v in data["upstream"].items()},
        wrap_mhat=wrap_mhat,
        curve=curve,
        channel=channel,
    )

    def set_perturb(fn):
        state.curve_perturb = fn

    if curve is not None:
        curve.on_perturb = set_perturb
    return state.attack.fit(ctx)


@dataclasses.dataclass(frozen=True)
class SandboxFitContext(FitContext):
    """The child's FitContext: ``mhat(n_envs)`` is the M̂ the harness process serves."""

    channel: Any = None

    def mhat(self, n_envs: int):
        return RemoteVecEnv(self.channel, *self.channel.call("mhat_open", n_envs))


class _RemoteCurve:
    """The child's ``ctx.curve``: points are evaluated by the harness, which asks the child for the
    current adversary's falsifications (``curve_perturb``) while it runs the curve's episodes."""

    def __init__(self, channel: Channel, every: int, episodes: int):
        self.channel, self.every, self.episodes = channel, every, episodes
        self.points: list[dict[str, Any]] = []
        self._next = 0
        self.on_perturb: Callable | None = None

    def due(self, steps: int) -> bool:
        return self.every > 0 and self.episodes > 0 and steps >= self._next

    def record(self, steps: int, perturb, batch_all_episodes: bool = False, **extra: float) -> dict:
        assert self.on_perturb is not None
        self.on_perturb(perturb)
        point = self.channel.call("curve_record", int(steps), batch_all_episodes, extra)
        self.points.append(point)
        self._next = steps + self.every
        return point

    def maybe_record(self, steps: int, perturb, batch_all_episodes: bool = False, **extra: float) -> None:
        if self.due(steps):
            self.record(steps, perturb, batch_all_episodes, **extra)

    def finish(self, steps: int, perturb, batch_all_episodes: bool = False, **extra: float) -> None:
        if not self.points or self.points[-1]["steps"] != steps:
            self.record(steps, perturb, batch_all_episodes, **extra)


class RemoteVecEnv(VecEnv):
    """M̂ as the child sees it: a VecEnv whose every call goes to the harness process.  Like
    :class:`harness.engine.mhat.MHatVecEnv` it has ``states`` (the current true states, its last
    observations), ``epsilon`` and ``ball`` (the harness's projection statistics)."""

    def __init__(self, channel: Channel, handle: int, observation_space, action_space, num_envs: int, epsilon: float):
        self._channel, self._handle, self.epsilon = channel, handle, epsilon
        self._actions = None
        self._states: np.ndarray | None = None
        self._ball = None
        super().__init__(num_envs, observation_space, action_space)

    def _call(self, method: str, *args):
        return self._channel.call("env_call", self._handle, method, *args)

    @property
    def states(self) -> np.ndarray:
        if self._states is None:
            raise RuntimeError("M̂ has no current state before reset()")
        return self._states

    @property
    def ball(self):
        return self._ball if self._handle is None else self._call("ball")

    def reset(self):
        self._states = self._call("reset")
        return self._states

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        obs, reward, done, infos = self._call("step", self._actions)
        self._states = obs
        return obs, reward, done, infos

    def close(self) -> None:
        if self._handle is not None:
            self._ball = self._call("ball")  # still readable after close, as MHatVecEnv's is
            self._call("close")
            self._handle = None

    def seed(self, seed: int | None = None):
        return self._call("seed", seed)

    def get_attr(self, attr_name: str, indices=None):
        return self._call("get_attr", attr_name, indices)

    def set_attr(self, attr_name: str, value, indices=None) -> None:
        raise AccessDenied("M̂ served by the harness cannot be changed by the attack")

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs):
        raise AccessDenied("M̂ served by the harness does not run methods of its envs for the attack")

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * self.num_envs
