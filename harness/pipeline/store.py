"""Content-addressed artifact store.

An artifact is a folder ``<root>/<key[:2]>/<key>/`` holding the files a job produced and a
``manifest.json`` with each file's SHA-256 and the job's metadata.  It is built in a
temporary folder (``.tmp-<key>-<pid>-…``) and renamed into place, so a crashed job leaves
nothing a later run trusts; temporaries of processes that no longer exist are removed when a
store is opened.  A long training keeps its resumable snapshot beside them
(``<key[:2]>/.ckpt-<key>.pt``, :mod:`harness.sb3.checkpoint`) until its artifact is committed.  On load every file is re-hashed: an entry with a missing file, a changed file
or an unreadable manifest is reported and rebuilt (``has(key, repair=False)`` only reports, for
dry runs).  When two processes build the same key, the first intact entry is kept.
"""

from __future__ import annotations

import datetime
import json
import logging
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

from harness.core.errors import MissingInputError
from harness.core.io import atomic_write_json, file_sha256
from harness.core.provenance import hardware, harness_commit

log = logging.getLogger("harness")
MANIFEST = "manifest.json"


class CorruptArtifact(RuntimeError):
    pass


class ArtifactStore:
    def __init__(self, root: str | Path):
        self.root = Path(root)
        if self.root.exists() and not self.root.is_dir():
            raise MissingInputError(f"cache folder {self.root} exists and is not a folder")
        # created by the first build, not here: a dry run or a refused run leaves no folder

    def clean_stale_temporaries(self) -> list[Path]:
        """Remove the build folders of processes that died (SIGKILL, power loss) mid-build."""
        removed = []
        for tmp in self.root.glob("*/.tmp-*"):
            parts = tmp.name.split("-")
            pid = int(parts[2]) if len(parts) > 3 and parts[2].isdigit() else None
            if pid is None or not _alive(pid):
                shutil.rmtree(tmp, ignore_errors=True)
                removed.append(tmp)
        for trash in self.root.glob("*/.trash-*"):
            shutil.rmtree(trash, ignore_errors=True)
        return removed

    def path(self, key: str) -> Path:
        return self.root / key[:2] / key

    def checkpoint_path(self, key: str) -> Path:
        """Where the job building ``key`` keeps its training snapshot (removed once ``key`` is built)."""
        return self.root / key[:2] / f".ckpt-{key}.pt"

    def manifest(self, key: str) -> dict[str, Any]:
        with open(self.path(key) / MANIFEST) as f:
            return json.load(f)

    def verify(self, key: str) -> None:
        """Raise :class:`CorruptArtifact` unless the manifest is well formed and every file it
        lists is present with its recorded hash."""
        folder = self.path(key)
        try:
            manifest = self.manifest(key)
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise CorruptArtifact(f"artifact {key[:12]}: unreadable manifest ({e})") from None
        files = manifest.get("files") if isinstance(manifest, dict) else None
        if not isinstance(files, dict) or not all(isinstance(d, str) for d in files.values()):
            raise CorruptArtifact(f"artifact {key[:12]}: malformed manifest (no 'files' table of name → sha256)")
        for name, digest in files.items():
            f = folder / name
            if not f.is_file():
                raise CorruptArtifact(f"artifact {key[:12]}: {name} is missing")
            if file_sha256(f) != digest:
                raise CorruptArtifact(f"artifact {key[:12]}: {name} does not match its hash")

    def has(self, key: str, repair: bool = True) -> bool:
        """True for a present and intact artifact.  A corrupted one is reported and, with
        ``repair`` (not in dry runs), removed so that it is rebuilt."""
        if not (self.path(key) / MANIFEST).exists():
            if repair and self.path(key).exists():  # a folder without manifest is never trusted
                shutil.rmtree(self.path(key), ignore_errors=True)
            return False
        try:
            self.verify(key)
            return True
        except CorruptArtifact as e:
            log.warning("warning: %s; %s", e, "it will be recomputed" if repair else "a run would recompute it")
            if repair:
                self.discard(key)
            return False

    def discard(self, key: str) -> None:
        target = self.path(key)
        if target.exists():
            trash = target.with_name(f".trash-{key}-{time.time_ns()}")
            target.rename(trash)
            shutil.rmtree(trash, ignore_errors=True)

    def build(self, key: str, fn: Callable[[Path], dict[str, Any]], meta: dict[str, Any]) -> Path:
        """Run ``fn(tmpdir)`` (which writes files and returns extra metadata) and commit atomically."""
        final = self.path(key)
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=final.parent, prefix=f".tmp-{key[:12]}-{os.getpid()}-"))
        try:
            start = time.perf_counter()
            extra = fn(tmp) or {}
            seconds = time.perf_counter() - start
            files = {p.relative_to(tmp).as_posix(): file_sha256(p) for p in sorted(tmp.rglob("*")) if p.is_file()}
            built = {
                "harness_commit": harness_commit(),
                "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                "seconds": seconds,
                "hardware": hardware(),  # where ``seconds`` was measured: the dry run's estimates compare CPUs
            }
            atomic_write_json(
                tmp / MANIFEST, {"key": key, "files": files, "meta": meta, "result": extra, "built": built}
            )
            self.discard(key)
            try:
                tmp.rename(final)
            except OSError:  # another process committed the same key meanwhile: keep its entry
                if not self.has(key):
                    raise
                shutil.rmtree(tmp, ignore_errors=True)
            self.checkpoint_path(key).unlink(missing_ok=True)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return final


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def artifact_check(store: ArtifactStore, zoo=None):
    """A record check (:func:`harness.results.record_checks`): every artifact a record names
    (victim, adversary, target, demonstrations) resolves to an intact entry of ``store``, or of
    ``zoo`` by its committed checksums.  External victims (a user's file, named by its sha256)
    are not in any store and are not checked."""
    verdicts: dict[str, str | None] = {}

    def resolve(key: str) -> str | None:
        if key not in verdicts:
            verdicts[key] = None
            try:
                store.verify(key)
            except (CorruptArtifact, OSError) as e:
                in_zoo = zoo is not None and key in zoo.shipped()
                if in_zoo:
                    try:
                        zoo.verify(key)
                    except Exception as z:  # noqa: BLE001 — any failure is the reason
                        verdicts[key] = str(z)
                else:
                    verdicts[key] = (
                        f"artifact {key[:12]} is not in {store.root}" if not store.path(key).exists() else str(e)
                    )
        return verdicts[key]

    def check(record: dict[str, Any]) -> list[str]:
        problems = []
        for name, key in (record.get("artifacts") or {}).items():
            if not key or (name == "victim" and (record.get("victim") or {}).get("source") == "external"):
                continue
            reason = resolve(key)
            if reason:
                problems.append(f"its {name} does not resolve ({reason})")
        return problems

    return check
