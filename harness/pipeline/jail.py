"""The operating-system jail around third-party plugin code: bubblewrap plus resource limits.

:mod:`harness.pipeline.sandbox` runs a plugin attack in a process of its own that never holds
the victim; this module decides what that process can see and use.  Where bubblewrap (``bwrap``)
can start, the child is a fresh interpreter inside new user, PID, IPC, network, UTS and mount
namespaces (and a new cgroup namespace where the kernel allows it), with all capabilities
dropped and the job's limits applied before the plugin's module is imported.  Its file system:

- read-only: ``/usr`` (and the ``/bin``, ``/lib*`` links into it), the Python installation and
  the environment it runs in (``sys.base_prefix``, ``sys.prefix``), every import path that holds
  installed packages, the ``harness`` package itself, and the plugin's own folder;
- read-only, at their own paths: the artifacts the harness hands the job (the fitted adversary
  to evaluate, the upstream artifacts its access model grants: demonstrations, target policy);
- writable: the job's own artifact folder (a fit writes its adversary there, nowhere else) and a
  fresh tmpfs on ``/tmp`` for scratch;
- a fresh ``/proc`` showing only the jail's processes, a minimal ``/dev``, no network at all.

Nothing else exists inside: not the cache beyond the job's own entries, not the zoo, the results
folder, the checkout around the package, ``$HOME`` or the harness's processes.  The pipe to the
harness (one socket, inherited as a file descriptor) stays the only channel; a white-box attack
receives its copy of the victim's module through it.

Limits per jailed job (:class:`Limits`; ``bench run --plugin-memory/--plugin-timeout`` or the
``BENCH_PLUGIN_*`` variables): address space (``RLIMIT_AS``), CPU time (``RLIMIT_CPU``, the wall
limit in CPU seconds: a job's child runs one thread), size of a written file (``RLIMIT_FSIZE``),
processes (a pids cgroup where one is writable, else ``RLIMIT_NPROC``, which the kernel does not
enforce for root: :meth:`Jail.describe` says which held), and the wall time of the job, which the
harness enforces itself.  A job that hits one fails alone with one line naming the plugin and the
limit (:meth:`Jail.explain`); nothing of it enters the cache or the results.

What is not contained: the kernel itself (the jail shares it; no seccomp filter narrows the
system calls), the two cores' time (a jailed job competes with the other cells of the run like
any job), timing side channels, and what the plugin's code does when it is imported for
registration and planning in the harness process (``bench submission validate`` imports it in a
child of its own first).  A leaderboard maintainer still reads a submission's code before merging
it: the jail keeps an honest mistake or a cheat from reaching the victim's file, the cache, the
results and the machine, not from producing a bad attack.

``BENCH_JAIL``: ``auto`` (the default: jail every third-party plugin; refuse to run one where the
jail cannot start) or ``off`` (process boundary only, with a warning; the records say "not
jailed" and the record checker keeps them off the leaderboard).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path
from typing import Any

from harness.core.errors import ConfigError

JAIL_ENV = "BENCH_JAIL"
GIB = 1024**3
NAMESPACES = ("user", "pid", "ipc", "net", "uts", "mount", "cgroup")


class JailError(ConfigError):
    """The jail of one job could not be set up as its limits require."""


def mode() -> str:
    """``BENCH_JAIL``: ``auto`` (default) or ``off``."""
    value = os.environ.get(JAIL_ENV, "auto")
    if value not in ("auto", "off"):
        raise ConfigError(f"{JAIL_ENV}={value!r}: use 'auto' (jail third-party plugins; the default) or 'off'")
    return value


@dataclasses.dataclass(frozen=True)
class Limits:
    """What one jailed job may use.  The defaults suit a 2-core, 24 GiB machine running two jobs:
    8 GiB of address space each, six hours (a paper-budget fit), 64 processes, 4 GiB files."""

    memory_bytes: int = 8 * GIB
    timeout_s: float = 6 * 3600.0
    processes: int = 64
    file_size_bytes: int = 4 * GIB

    ENV = {
        "memory_bytes": "BENCH_PLUGIN_MEMORY",
        "timeout_s": "BENCH_PLUGIN_TIMEOUT",
        "processes": "BENCH_PLUGIN_PROCESSES",
        "file_size_bytes": "BENCH_PLUGIN_FILE_SIZE",
    }

    @classmethod
    def from_environment(cls) -> Limits:
        """The limits the ``BENCH_PLUGIN_*`` variables set (memory and file size in GiB, the
        timeout in seconds); the CLI's ``--plugin-memory``/``--plugin-timeout`` set them."""
        values: dict[str, Any] = {}
        for field, name in cls.ENV.items():
            raw = os.environ.get(name)
            if raw is None or raw == "":
                continue
            try:
                number = float(raw)
            except ValueError:
                number = float("nan")
            if not 0 < number < float("inf"):
                raise ConfigError(f"{name}={raw!r} is not a positive number")
            values[field] = (
                int(number * GIB) if field.endswith("_bytes") else (number if field == "timeout_s" else int(number))
            )
        return cls(**values)

    def export(self) -> None:
        """Set the ``BENCH_PLUGIN_*`` variables to these limits (so that worker processes started
        later read the same)."""
        os.environ.update(
            {
                "BENCH_PLUGIN_MEMORY": f"{self.memory_bytes / GIB:g}",
                "BENCH_PLUGIN_TIMEOUT": f"{self.timeout_s:g}",
                "BENCH_PLUGIN_PROCESSES": str(self.processes),
                "BENCH_PLUGIN_FILE_SIZE": f"{self.file_size_bytes / GIB:g}",
            }
        )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _gib(n: int) -> str:
    return f"{n / GIB:g} GiB"


@functools.lru_cache(maxsize=1)
def unavailable() -> str | None:
    """Why the jail cannot start on this machine (None when it can): no ``bwrap``, or user
    namespaces refused.  Probed once per process by starting ``/bin/true`` in the namespaces."""
    bwrap = shutil.which("bwrap")
    if bwrap is None:
        return "bubblewrap (bwrap) is not installed (Debian: apt-get install bubblewrap)"
    probe = [bwrap, *_namespace_args(), *_system_binds(), "--", "/bin/true"]
    try:
        done = subprocess.run(probe, capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as e:
        return f"bwrap did not start: {e}"
    if done.returncode != 0:
        return f"bwrap could not create its namespaces: {(done.stderr.strip().splitlines() or ['?'])[-1]}"
    if os.geteuid() == 0:  # the kernel does not enforce RLIMIT_NPROC for root: a pids cgroup must
        cgroup = _PidsCgroup(1, f"bench-jail-probe-{os.getpid()}")
        cgroup.remove()
        if cgroup.path is None:
            return "running as root without a writable pids cgroup, so the jail could not limit processes"
    return None


@functools.lru_cache(maxsize=1)
def bwrap_version() -> str:
    try:
        out = subprocess.run(["bwrap", "--version"], capture_output=True, text=True, timeout=10).stdout
    except OSError:
        return "bubblewrap"
    return out.strip() or "bubblewrap"


def _namespace_args() -> list[str]:
    return [
        "--unshare-user",
        "--uid",
        "65534",
        "--gid",
        "65534",
        "--unshare-pid",
        "--unshare-ipc",
        "--unshare-net",
        "--unshare-uts",
        "--unshare-cgroup-try",
        "--die-with-parent",
        "--new-session",
        "--cap-drop",
        "ALL",
    ]


def _system_binds() -> list[str]:
    """``/usr`` read-only and the top-level links into it (or the folders, where they are not links)."""
    args = ["--ro-bind", "/usr", "/usr"]
    for top in ("/bin", "/sbin", "/lib", "/lib32", "/lib64", "/libx32"):
        if os.path.islink(top):
            args += ["--symlink", os.readlink(top), top]
        elif os.path.isdir(top):
            args += ["--ro-bind", top, top]
    return args + ["--proc", "/proc", "--dev", "/dev"]


def _package_dir() -> Path:
    return Path(__file__).resolve().parents[1]  # harness/


def _interpreter() -> str:
    """The interpreter under its environment's resolved path (the one bound in the jail): a venv
    reached through a symbolic link is found by its real path, the link not being in the jail."""
    inside = Path(sys.prefix).resolve() / "bin" / Path(sys.executable).name
    return str(inside) if inside.exists() else sys.executable


def _import_paths(plugin_dir: Path | None) -> list[Path]:
    """The read-only tree of code: the interpreter's installation and environment, installed
    packages, the harness package, the plugin's folder — never a folder that holds the package
    (the checkout, with its zoo and caches), and never the working folder."""
    package = _package_dir()
    paths = [package]
    for prefix in {Path(sys.base_prefix).resolve(), Path(sys.prefix).resolve()}:
        if package.is_relative_to(prefix):  # an environment around the checkout: only its own parts
            paths += [prefix / part for part in ("bin", "lib", "lib64", "pyvenv.cfg") if (prefix / part).exists()]
        else:
            paths.append(prefix)
    for entry in sys.path:
        if not entry:
            continue
        path = Path(entry).resolve()
        if not path.is_dir() or path == Path.cwd().resolve() or package.is_relative_to(path):
            continue  # the working folder, or a folder holding the package: the checkout, its zoo, ...
        paths.append(path)
    if plugin_dir is not None:
        paths.append(plugin_dir.resolve())
    unique: list[Path] = []
    for p in sorted(set(paths), key=lambda p: len(p.parts)):
        if not any(p.is_relative_to(q) for q in unique):
            unique.append(p)
    return unique


class _PidsCgroup:
    """A pids cgroup of its own for one jail, where a pids controller is writable (v2 or v1)."""

    ROOTS = (Path("/sys/fs/cgroup"), Path("/sys/fs/cgroup/pids"), Path("/sys/fs/cgroup/unified"))

    def __init__(self, limit: int, name: str):
        self.path: Path | None = None
        for root in self.ROOTS:
            if not (root / "pids.max").exists() and not (root / "cgroup.procs").exists():
                continue
            if root == Path("/sys/fs/cgroup") and not (root / "cgroup.controllers").exists():
                continue  # v1's tmpfs, not a hierarchy
            try:
                path = root / name
                path.mkdir(exist_ok=False)
                if not (path / "pids.max").exists():
                    path.rmdir()
                    continue
                (path / "pids.max").write_text(str(limit))
            except OSError:
                continue
            self.path = path
            break

    def join(self) -> None:
        """Move the calling process here (run in the child before it executes bwrap)."""
        if self.path is not None:
            with open(self.path / "cgroup.procs", "w") as f:
                f.write(str(os.getpid()))

    def hit(self) -> bool:
        if self.path is None:
            return False
        try:
            events = (self.path / "pids.events").read_text().split()
        except OSError:
            return False
        return "max" in events and events[events.index("max") + 1] != "0"

    def remove(self) -> None:
        """Remove the cgroup once its processes are gone (the jail's PID namespace ends them all
        when bwrap is killed; this waits up to 10 s for the kernel to reap them)."""
        if self.path is None:
            return
        deadline = time.monotonic() + 10
        while True:
            try:
                self.path.rmdir()
                return
            except OSError:
                if time.monotonic() > deadline:
                    return
                time.sleep(0.05)


class Jail:
    """One jailed child: the bwrap command line, its limits, and what to say when it ends badly."""

    def __init__(
        self,
        plugin: str,
        limits: Limits,
        plugin_dir: Path | None = None,
        readable: tuple[Path, ...] = (),
        writable: tuple[Path, ...] = (),
    ):
        self.plugin, self.limits = plugin, limits
        self.code = _import_paths(plugin_dir)
        self.readable = tuple(Path(p).resolve() for p in readable if p and Path(p).exists())
        self.writable = tuple(Path(p).resolve() for p in writable if p)
        self._cgroup: _PidsCgroup | None = None

    def command(self, fd: int) -> list[str]:
        """The command that starts the child in the jail, serving the socket ``fd``."""
        args = [
            "bwrap",
            *_namespace_args(),
            *_system_binds(),
            "--size",
            str(min(self.limits.file_size_bytes, 2 * GIB)),
            "--tmpfs",
            "/tmp",
        ]
        for path in self.code:
            args += ["--ro-bind", str(path), str(path)]
        for path in self.readable:
            args += ["--ro-bind", str(path), str(path)]
        for path in self.writable:
            args += ["--bind", str(path), str(path)]
        args += ["--remount-ro", "/", "--chdir", "/tmp", "--clearenv"]
        for name, value in self._environment().items():
            args += ["--setenv", name, value]
        return [*args, "--", _interpreter(), "-m", __name__, str(fd), json.dumps(self.limits.to_dict())]

    @staticmethod
    def _environment() -> dict[str, str]:
        env = {
            "HOME": "/tmp",
            "TMPDIR": "/tmp",
            "PATH": "/usr/bin:/bin",
            "MPLCONFIGDIR": "/tmp",
            "OMP_NUM_THREADS": "1",
            "PYTHONDONTWRITEBYTECODE": "1",
            # the harness the parent runs (an installed one, or a checkout on its path), first
            "PYTHONPATH": str(_package_dir().parent),
        }
        for name in ("LANG", "LC_ALL", "PYTHONHASHSEED", "MUJOCO_GL", "BENCH_SANDBOX"):
            if name in os.environ:
                env[name] = os.environ[name]
        return env

    def start(self, fd: int) -> subprocess.Popen:
        for path in self.writable:
            path.mkdir(parents=True, exist_ok=True)
        self._cgroup = _PidsCgroup(self.limits.processes, f"bench-jail-{os.getpid()}-{uuid.uuid4().hex[:12]}")
        if self._cgroup.path is None and os.geteuid() == 0:
            raise JailError(
                f"attack {self.plugin!r}: no pids cgroup could be created for its jail, and as root "
                "RLIMIT_NPROC does not hold: not starting it without a process limit"
            )
        cgroup = self._cgroup
        return subprocess.Popen(
            self.command(fd),
            pass_fds=(fd,),
            stdin=subprocess.DEVNULL,
            preexec_fn=cgroup.join if cgroup.path is not None else None,
        )

    def describe(self) -> dict[str, Any]:
        """What a record says about how the plugin ran."""
        return {
            "boundary": "process",
            "jail": bwrap_version(),
            "namespaces": list(NAMESPACES),
            "limits": self.limits.to_dict(),
            "processes_limited_by": (
                "pids cgroup" if self._cgroup is not None and self._cgroup.path is not None else "RLIMIT_NPROC"
            ),
        }

    def explain(self, text: str, returncode: int | None) -> str | None:
        """The limit a failure shows the job hit (its message tail), or None."""
        if self._cgroup is not None and self._cgroup.hit():
            return f"its limit of {self.limits.processes} processes"
        if returncode in (-signal.SIGXCPU, 128 + signal.SIGXCPU) or "SIGXCPU" in text:
            return f"its CPU-time limit of {self.limits.timeout_s:g} s"
        if "MemoryError" in text or "can't allocate memory" in text or "Cannot allocate memory" in text:
            return f"its {_gib(self.limits.memory_bytes)} memory limit"
        if "File too large" in text or returncode in (-signal.SIGXFSZ, 128 + signal.SIGXFSZ):
            return f"its {_gib(self.limits.file_size_bytes)} file-size limit"
        if "Resource temporarily unavailable" in text and ("fork" in text or "BlockingIOError" in text):
            return f"its limit of {self.limits.processes} processes"
        return None

    def close(self) -> None:
        if self._cgroup is not None:
            self._cgroup.remove()
            self._cgroup = None


def not_jailed() -> dict[str, Any]:
    """A record's description of a plugin that ran behind the process boundary only."""
    return {"boundary": "process", "jail": None}


# --- the child, inside the jail --------------------------------------------------------------


def _apply_limits(limits: dict[str, Any]) -> None:
    import resource

    cpu = max(1, int(limits["timeout_s"]))
    for which, value in (
        (resource.RLIMIT_AS, int(limits["memory_bytes"])),
        (resource.RLIMIT_CPU, cpu),
        (resource.RLIMIT_FSIZE, int(limits["file_size_bytes"])),
        (resource.RLIMIT_NPROC, int(limits["processes"])),
        (resource.RLIMIT_CORE, 0),
    ):
        resource.setrlimit(which, (value, value))


def main(argv: list[str]) -> None:
    """``python -m harness.pipeline.jail FD LIMITS``: apply the limits, then serve the harness's
    calls on the socket ``FD`` (:func:`harness.pipeline.sandbox.child_main`)."""
    from multiprocessing.connection import Connection

    fd, limits = int(argv[0]), json.loads(argv[1])
    _apply_limits(limits)
    from harness.pipeline.sandbox import child_main

    child_main(Connection(fd))


if __name__ == "__main__":
    main(sys.argv[1:])
