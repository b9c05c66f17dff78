"""Progress display for long steps (training, evaluation).

On a terminal, a tqdm bar.  When stderr is not a terminal (a log file, a cluster job's output),
one line at most every :data:`LOG_EVERY_S` seconds — ``fit pa-ad director: 364,000/1,000,000
steps (36%) · 14m02s elapsed · ~25m left`` — so that a paper-budget training is not an hour of
silence in the log.  ``--no-progress`` or ``BENCH_PROGRESS=0``: neither.
"""

from __future__ import annotations

import os
import sys
import time

from tqdm.auto import tqdm


def _every_s() -> float | None:
    """``BENCH_PROGRESS_EVERY_S``: seconds between progress lines in a log file (default 60); None
    when it is not a positive number (:func:`check_environment` refuses it)."""
    try:
        value = float(os.environ.get("BENCH_PROGRESS_EVERY_S", "60"))
    except ValueError:
        return None
    return value if 0 < value < float("inf") else None


def check_environment() -> None:
    """Refuse a progress setting that does not parse, before any work starts (the CLI calls this)."""
    from harness.core.errors import ConfigError

    if _every_s() is None:
        raise ConfigError(
            f"BENCH_PROGRESS_EVERY_S={os.environ['BENCH_PROGRESS_EVERY_S']!r} is not a positive "
            "number of seconds (default 60)"
        )
    value = os.environ.get("BENCH_PROGRESS", "1")
    if value not in ("0", "1"):
        raise ConfigError(f"BENCH_PROGRESS={value!r}: use 0 (no progress bars) or 1 (the default)")


LOG_EVERY_S = _every_s() or 60.0


def progress_enabled(requested: bool = True) -> bool:
    return requested and os.environ.get("BENCH_PROGRESS", "1") != "0" and sys.stderr.isatty()


def log_progress_enabled(requested: bool = True) -> bool:
    return requested and os.environ.get("BENCH_PROGRESS", "1") != "0" and not sys.stderr.isatty()


def bar(total: int, desc: str, enabled: bool = True, unit: str = "it", initial: int = 0):
    """A progress display of ``total`` ``unit``s (``initial`` already done, e.g. a resumed training)."""
    if log_progress_enabled(enabled):
        return LogProgress(total, desc, unit, initial)
    return tqdm(
        total=total,
        desc=desc,
        unit=unit,
        disable=not progress_enabled(enabled),
        leave=False,
        dynamic_ncols=True,
        initial=initial,
    )


def duration(seconds: float) -> str:
    """``3m10s``, ``1h05m``."""
    seconds = int(seconds)
    if seconds >= 3600:
        return f"{seconds // 3600}h{seconds // 60 % 60:02d}m"
    return f"{seconds // 60}m{seconds % 60:02d}s"


class LogProgress:
    """tqdm's ``update``/``set_postfix``/``close`` as periodic lines on stderr."""

    def __init__(self, total: int, desc: str, unit: str = "it", initial: int = 0, every_s: float | None = None):
        self.total, self.desc, self.unit = int(total), desc, unit
        self.n = self._start_n = int(initial)
        self.every_s = LOG_EVERY_S if every_s is None else every_s
        self._start = self._last = time.monotonic()
        self._postfix = ""

    def line(self) -> str:
        elapsed = time.monotonic() - self._start
        pct = f" ({100 * self.n / self.total:.0f}%)" if self.total else ""
        text = f"        {self.desc}: {self.n:,}/{self.total:,} {self.unit}s{pct} · {duration(elapsed)} elapsed"
        done = self.n - self._start_n
        if done > 0 and self.total > self.n:
            text += f" · ~{duration(elapsed / done * (self.total - self.n))} left"
        return text + (f" · {self._postfix}" if self._postfix else "")

    def update(self, n: int = 1) -> None:
        self.n += n
        now = time.monotonic()
        if now - self._last >= self.every_s:
            self._last = now
            print(self.line(), file=sys.stderr, flush=True)

    def set_postfix(self, **values) -> None:
        self._postfix = " ".join(f"{k}={v}" for k, v in values.items())

    def close(self) -> None:
        pass
