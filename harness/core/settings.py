"""Checks of a plugin's settings (``--attack-set`` / ``--defense-set`` and the plugins' own data),
in one place, with one message shape: ``<plugin>: <name> must be <what>, got <value>``.

An attack or defense calls :func:`check_known` with the names it takes, then one check per value
(:func:`check_number`, :func:`check_choice`, or :func:`check` with a predicate of its own).  Each
raises :class:`~harness.core.errors.ConfigError`, which the CLI prints as one ``bench: error:`` line.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Iterable

from harness.core.errors import ConfigError


def _prefix(plugin: str | None) -> str:
    return f"{plugin}: " if plugin else ""


def check_known(plugin: str, config: dict[str, Any], valid: Iterable[str]) -> None:
    """Refuse settings the plugin does not take, listing those it does."""
    valid = set(valid)
    unknown = set(config) - valid
    if unknown:
        raise ConfigError(f"unknown {plugin} setting(s) {sorted(unknown)}; valid: {sorted(valid) or 'none'}")


def check(plugin: str | None, name: str, value: Any, ok: Callable[[Any], bool], what: str) -> None:
    """Refuse ``value`` unless ``ok(value)``; ``what`` completes "must be …"."""
    try:
        fine = bool(ok(value))
    except (TypeError, ValueError):
        fine = False
    if not fine:
        raise ConfigError(f"{_prefix(plugin)}{name} must be {what}, got {value!r}")


def is_number(value: Any) -> bool:
    """A finite int or float (not a bool)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def is_whole(value: Any) -> bool:
    """An int (not a bool)."""
    return isinstance(value, int) and not isinstance(value, bool)


def check_number(
    plugin: str | None,
    name: str,
    value: Any,
    low: float | None = None,
    high: float | None = None,
    *,
    integer: bool = False,
    optional: bool = False,
    note: str = "",
) -> None:
    """Refuse ``value`` unless it is a finite number (a whole one with ``integer``) in
    [``low``, ``high``] (either bound may be absent); ``optional`` also allows None."""
    if value is None and optional:
        return
    if low is not None and high is not None:
        span = f" in [{low:g}, {high:g}]"
    elif low is not None:
        span = f" ≥ {low:g}"
    elif high is not None:
        span = f" ≤ {high:g}"
    else:
        span = ""
    what = ("a whole number" if integer else "a number") + span + note + (" (or absent)" if optional else "")
    check(
        plugin,
        name,
        value,
        lambda v: (
            (is_whole(v) if integer else is_number(v)) and (low is None or v >= low) and (high is None or v <= high)
        ),
        what,
    )


def check_choice(plugin: str | None, name: str, value: Any, choices: Iterable[Any]) -> None:
    """Refuse ``value`` unless it is one of ``choices``."""
    choices = list(choices)
    listed = " or ".join(repr(c) for c in choices) if len(choices) <= 2 else ", ".join(map(repr, choices[:-1]))
    if len(choices) > 2:
        listed += f" or {choices[-1]!r}"
    check(plugin, name, value, lambda v: v in choices, listed)
