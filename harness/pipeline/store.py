"""Content-addressed artifact store.

An artifact is a folder ``<root>/<key[:2]>/<key>/`` holding the files a job produced and a
``manifest.json`` with each file's SHA-256 and the job's metadata.  It is built in a
temporary folder and renamed into place, so a crashed job leaves nothing a later run
trusts; on load every file is re-hashed, and a corrupted entry is reported and rebuilt.
"""

from __future__ import annotations

import datetime
import json
import logging
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

from harness.core.errors import MissingInputError
from harness.core.io import atomic_write_json, file_sha256
from harness.core.provenance import harness_commit

log = logging.getLogger("harness")
MANIFEST = "manifest.json"


class CorruptArtifact(RuntimeError):
    pass


class ArtifactStore:
    def __init__(self, root: str | Path):
        self.root = Path(root)
        if self.root.exists() and not self.root.is_dir():
            raise MissingInputError(f"cache folder {self.root} exists and is not a folder")
        self.root.mkdir(parents=True, exist_ok=True)

    def path(self, key: str) -> Path:
        return self.root / key[:2] / key

    def manifest(self, key: str) -> dict[str, Any]:
        with open(self.path(key) / MANIFEST) as f:
            return json.load(f)

    def verify(self, key: str) -> None:
        """Raise :class:`CorruptArtifact` unless every file matches its recorded hash."""
        folder = self.path(key)
        try:
            manifest = self.manifest(key)
        except (OSError, json.JSONDecodeError) as e:
            raise CorruptArtifact(f"artifact {key[:12]}: unreadable manifest ({e})") from None
        for name, digest in manifest["files"].items():
            f = folder / name
            if not f.is_file() or file_sha256(f) != digest:
                raise CorruptArtifact(f"artifact {key[:12]}: {name} does not match its hash")

    def has(self, key: str) -> bool:
        """True for a present and intact artifact; a corrupted one is reported and removed."""
        if not (self.path(key) / MANIFEST).exists():
            if self.path(key).exists():  # a folder without manifest is never trusted
                shutil.rmtree(self.path(key), ignore_errors=True)
            return False
        try:
            self.verify(key)
            return True
        except CorruptArtifact as e:
            log.warning("warning: %s; it will be recomputed", e)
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
        tmp = Path(tempfile.mkdtemp(dir=final.parent, prefix=f".tmp-{key[:12]}-"))
        try:
            extra = fn(tmp) or {}
            files = {p.relative_to(tmp).as_posix(): file_sha256(p)
                     for p in sorted(tmp.rglob("*")) if p.is_file()}
            built = {"harness_commit": harness_commit(),
                     "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
            atomic_write_json(tmp / MANIFEST, {"key": key, "files": files, "meta": meta, "result": extra,
                                               "built": built})
            self.discard(key)
            tmp.rename(final)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return final
