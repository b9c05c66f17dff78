"""Artifacts and records carried through Ray's object store, for nodes that do not share the head's
file system (a cloud cluster whose nodes each have their own disk).

How it is chosen: the head writes a token naming its run into its cache and results folders
(:func:`mark_head`); a task that reads the same token at the same paths shares the head's files and
runs as on one machine (no copies).  Elsewhere the task runs against a node-local cache and
results folder (:func:`node_context`):

- the head sends the job's upstream artifacts (each artifact's folder, its manifest included, as one
  tar in the object store: :func:`pack_artifact`, put once per run and key);
- the node unpacks what its local cache lacks and verifies every file against its manifest's
  sha256 before the job uses it (:func:`receive`);
- the job's own artifact, or its record, comes back the same way (:func:`output_of`), and the head
  verifies it and commits it to its cache or results folder (:func:`commit_output`), exactly where
  a serial run would have written it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import shutil
import tarfile
import tempfile
import time
from pathlib import Path
from typing import Any

from harness.pipeline.jobs import Job
from harness.pipeline.runners import JobContext
from harness.pipeline.store import ArtifactStore, CorruptArtifact

TOKEN_FILE = ".bench-head"
NODE_ROOT_ENV = "BENCH_NODE_CACHE"
"""Where a node keeps its local copies (default: ``$TMPDIR/bench-node``)."""


@dataclasses.dataclass
class Transfer:
    """What one job moved: bytes to the node (upstream artifacts) and back (its output), and the
    seconds spent packing, unpacking and verifying them on either side."""

    bytes_in: int = 0
    bytes_out: int = 0
    seconds: float = 0.0
    shipped: bool = False

    def add(self, other: Transfer) -> None:
        self.bytes_in += other.bytes_in
        self.bytes_out += other.bytes_out
        self.seconds += other.seconds


def mark_head(ctx: JobContext) -> str:
    """Write this run's token into the head's cache and results folders; returns it."""
    token = os.urandom(16).hex()
    for folder in (ctx.store_root, ctx.results_dir):
        Path(folder).mkdir(parents=True, exist_ok=True)
        (Path(folder) / TOKEN_FILE).write_text(token)
    return token


def shares_files(ctx: JobContext, token: str) -> bool:
    """Whether this process sees the head's cache and results folders (the token is there)."""
    try:
        return all((Path(f) / TOKEN_FILE).read_text() == token for f in (ctx.store_root, ctx.results_dir))
    except OSError:
        return False


def node_context(ctx: JobContext) -> JobContext:
    """The job context on a node without the head's files: a local cache and results folder, kept
    across the run's jobs on that node (one per head folder pair), and no zoo (the head seeds from
    the zoo before it submits)."""
    head = hashlib.sha256(f"{ctx.store_root}\0{ctx.results_dir}".encode()).hexdigest()[:16]
    root = Path(os.environ.get(NODE_ROOT_ENV) or Path(tempfile.gettempdir()) / "bench-node") / head
    return dataclasses.replace(ctx, store_root=str(root / "cache"), results_dir=str(root / "results"), zoo=None)


def _tar(folder: Path, arcname: str) -> bytes:
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w") as tar:
        tar.add(folder, arcname=arcname)
    return buffer.getvalue()


def pack_artifact(store: ArtifactStore, key: str) -> bytes:
    """One artifact's folder (its files and manifest) as a tar."""
    return _tar(store.path(key), key)


def unpack_artifact(store: ArtifactStore, key: str, data: bytes) -> None:
    """Commit a packed artifact into ``store`` after checking every file against its manifest;
    raises :class:`CorruptArtifact` (and leaves nothing) when one does not match."""
    final = store.path(key)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=final.parent, prefix=f".tmp-{key[:12]}-{os.getpid()}-"))
    try:
        with tarfile.open(fileobj=io.BytesIO(data)) as tar:
            tar.extractall(tmp, filter="data")
        staged = ArtifactStore(tmp)
        os.makedirs(tmp / key[:2], exist_ok=True)
        (tmp / key).rename(staged.path(key))
        staged.verify(key)
        if staged.manifest(key).get("key") != key:
            raise CorruptArtifact(f"artifact {key[:12]}: its manifest names another key")
        store.discard(key)
        try:
            staged.path(key).rename(final)
        except OSError:  # committed meanwhile by another job of this node: keep that one if intact
            if not store.has(key):
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def receive(ctx: JobContext, upstream: list[tuple[str, bytes]]) -> Transfer:
    """Unpack into the node's cache the upstream artifacts it does not hold intact."""
    start, store, moved = time.perf_counter(), ctx.store, 0
    for key, data in upstream:
        if not store.has(key):
            unpack_artifact(store, key, data)
        moved += len(data)
    return Transfer(bytes_in=moved, seconds=time.perf_counter() - start, shipped=True)


def output_of(job: Job, ctx: JobContext) -> bytes:
    """The job's output in the node's folders: its record (an evaluation) or its artifact, packed."""
    if job.kind == "evaluate":
        from harness.results import RECORDS_DIR

        (path,) = [
            p
            for p in (Path(ctx.results_dir) / RECORDS_DIR).glob(f"*__{job.key[:12]}.json")
            if json.loads(p.read_text()).get("key") == job.key
        ]
        return json.dumps({"name": path.name, "record": json.loads(path.read_text())}).encode()
    return pack_artifact(ctx.store, job.key)


def commit_output(job: Job, ctx: JobContext, data: bytes) -> None:
    """Write a job's output, shipped back from a node, where this (the head's) run keeps it."""
    if job.kind == "evaluate":
        from harness.results import write_record

        write_record(ctx.results_dir, json.loads(data)["record"])  # validated and checked, as on the node
    else:
        unpack_artifact(ctx.store, job.key, data)


def run_on_node(job: Job, ctx: JobContext, threads: int, token: str, keys: list[str], *packed: bytes) -> Any:
    """The Ray task: run ``job`` where the head's files are (``token`` found), or against the node's
    own cache after receiving its upstream artifacts (``keys``, their tars in ``packed``, resolved
    by Ray from the object store).  Returns (outcome, output tar or None, :class:`Transfer`)."""
    from harness.pipeline.backends.base import run_one

    if shares_files(ctx, token):
        return run_one(job, ctx, threads), None, Transfer()
    local = node_context(ctx)
    try:
        transfer = receive(local, list(zip(keys, packed)))
    except (CorruptArtifact, OSError, tarfile.TarError) as e:
        from harness.pipeline.backends.base import lost

        return lost(job.key, f"TransferError: an upstream artifact did not arrive intact ({e})"), None, Transfer()
    outcome = run_one(job, local, threads)
    data = None
    if outcome.state != "failed":
        start = time.perf_counter()
        data = output_of(job, local)
        transfer.bytes_out, transfer.seconds = len(data), transfer.seconds + time.perf_counter() - start
    return outcome, data, transfer
