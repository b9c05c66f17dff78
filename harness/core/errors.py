"""Every typed error the harness raises on bad input.

The CLI turns a :class:`BenchError` into one ``bench: error:`` line and exit status 2; any
other exception is a bug in the harness or in a plugin and keeps its traceback.  Each error
also subclasses the built-in it refines (``KeyError``, ``ValueError``, ...), so library
callers can catch either.
"""

from __future__ import annotations

import difflib


class BenchError(Exception):
    """Bad input that the user can fix; the message says how."""


class UnknownPluginError(BenchError, KeyError):
    """An id that names no registered plugin; the message lists the valid ids."""

    def __init__(self, kind: str, name: str, valid: list[str]):
        self.kind, self.name, self.valid = kind, name, valid
        close = difflib.get_close_matches(name, valid, n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        super().__init__(f"unknown {kind} {name!r}.{hint} Valid {kind} ids: {', '.join(valid)}")

    def __str__(self) -> str:  # KeyError would quote the message
        return self.args[0]


class PluginContractError(BenchError, TypeError):
    """A plugin that does not match its spec (missing method or declaration)."""


class DuplicateIdError(BenchError, ValueError):
    """A registration under an id that another plugin already holds."""


class ConfigError(BenchError, ValueError):
    """A setting, option or config file with a value the harness cannot use."""


class MissingInputError(BenchError, FileNotFoundError):
    """A file or folder the command needs does not exist (or is not what it should be)."""


class MissingDependencyError(BenchError, ImportError):
    """An optional package a plugin needs is not installed; the message says how to install it."""


class AccessDenied(BenchError, AttributeError):
    """An attack asked for something its access model does not grant."""


class InvalidRecord(BenchError, ValueError):
    """A result record that does not match the record schema."""


class UnsupportedError(BenchError, NotImplementedError):
    """A combination the harness or a plugin does not support (e.g. an attack on a victim kind)."""
