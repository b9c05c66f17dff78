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


class StorageError(BenchError, OSError):
    """A folder the run writes to is not writable or is full; nothing finished is lost."""


STORAGE_ERRNOS = (28, 122, 30, 13)  # ENOSPC, EDQUOT, EROFS, EACCES


def storage_error(error: BaseException, where: str | None = None) -> StorageError | None:
    """The one-line form of an error caused by a full disk or an unwritable folder (an OSError
    with such an errno, itself or anywhere in its chain of causes), else None."""
    seen = set()
    while error is not None and id(error) not in seen:
        seen.add(id(error))
        if isinstance(error, StorageError):
            return error
        if isinstance(error, OSError) and error.errno in STORAGE_ERRNOS:
            break
        error = error.__cause__ or error.__context__
    else:
        return None
    where = error.filename or where or "a results or cache folder"
    return StorageError(
        f"cannot write {where}: {error.strerror}; finished records and artifacts are kept "
        "(free space or fix the permissions, then re-run the command to resume)"
    )
