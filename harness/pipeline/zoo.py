"""The zoo: trained artifacts committed with the project, so a run need not retrain them.

``zoo/manifest.json`` lists each artifact by its cache key (:mod:`harness.pipeline.jobs`)
with the sha256 of every file, the store metadata it was built with, the harness commit that
built it and the exact ``bench`` command that rebuilds it.  Files live in ``zoo/<key>/``.
SB3 models are stored without their optimiser state (a fresh optimiser's replaces it): the
policy is bit-identical, the file a third of the size.

A job whose artifact is missing from the cache but present in the zoo is *seeded* from it —
after its checksums are verified; a file that does not match is refused with a warning and
the artifact is retrained, never used.  Records list the artifacts that came from the zoo.
"""

from __future__ import annotations

import json
import logging
import shutil
from collections.abc import Collection
from pathlib import Path
from typing import Any

from harness.core.errors import BenchError
from harness.core.io import atomic_write_json, file_sha256
from harness.core.limits import folder_bytes
from harness.core.provenance import harness_commit
from harness.pipeline.store import ArtifactStore

log = logging.getLogger("harness")
ZOO_DIR = Path(__file__).resolve().parents[2] / "zoo"
MANIFEST = "manifest.json"
FORMAT = 1


class ZooChecksumError(BenchError):
    """A zoo file that does not match the checksum its manifest gives."""


class Zoo:
    def __init__(self, root: str | Path = ZOO_DIR):
        self.root = Path(root)

    # --- the manifest ----------------------------------------------------------------

    def entries(self) -> dict[str, dict[str, Any]]:
        """The manifest's artifacts by key ({} without a manifest); a manifest that is not one is a
        :class:`ZooChecksumError` naming it."""
        path = self.root / MANIFEST
        if not path.is_file():
            return {}
        try:
            artifacts = json.loads(path.read_text())["artifacts"]
            return {e["key"]: e for e in artifacts}
        except (ValueError, KeyError, TypeError, UnicodeDecodeError) as e:
            raise ZooChecksumError(
                f"zoo manifest {path} is not a bench zoo manifest ({type(e).__name__}: {e}); "
                "restore it with git checkout, or rebuild the zoo"
            ) from None

    def _write(self, entries: dict[str, dict[str, Any]]) -> None:
        atomic_write_json(
            self.root / MANIFEST, {"format": FORMAT, "artifacts": sorted(entries.values(), key=lambda e: e["label"])}
        )

    def shipped(self) -> dict[str, dict[str, Any]]:
        """The entries whose files ship with the zoo (the others are listed for their provenance and
        rebuild command only: ``bench zoo build`` trains them)."""
        return {k: e for k, e in self.entries().items() if e.get("shipped", True)}

    def verify(self, key: str) -> None:
        """Raise :class:`ZooChecksumError` unless every file of ``key`` matches the manifest."""
        entry = self.entries().get(key)
        if entry is None:
            raise ZooChecksumError(f"artifact {key[:12]} is not in the zoo ({self.root / MANIFEST})")
        if not entry.get("shipped", True):
            raise ZooChecksumError(
                f"zoo artifact {key[:12]} ({entry['label']}) is listed but not shipped; "
                f"rebuild it with: {entry['command']}"
            )
        for name, digest in entry["files"].items():
            f = self.root / key / name
            if not f.is_file():
                raise ZooChecksumError(f"zoo artifact {key[:12]} ({entry['label']}): {name} is missing")
            if file_sha256(f) != digest:
                raise ZooChecksumError(
                    f"zoo artifact {key[:12]} ({entry['label']}): {name} does not match its "
                    f"sha256 in {self.root / MANIFEST}; rebuild it with: {entry['command']}"
                )

    def verify_all(self) -> list[str]:
        """Every problem found (empty: the zoo is intact)."""
        problems = []
        for key in self.shipped():
            try:
                self.verify(key)
            except ZooChecksumError as e:
                problems.append(str(e))
        return problems

    # --- into the cache ---------------------------------------------------------------

    def seed(self, store: ArtifactStore, key: str) -> bool:
        """Copy ``key`` into ``store`` if the zoo ships it intact; True when it did."""
        entry = self.shipped().get(key)
        if entry is None:
            return False
        try:
            self.verify(key)
        except ZooChecksumError as e:
            log.warning("warning: %s; not used, the artifact will be retrained", e)
            return False

        def copy(out: Path) -> dict[str, Any]:
            for name in entry["files"]:
                (out / name).parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(self.root / key / name, out / name)
            return {**entry["result"], "from_zoo": True}

        store.build(
            key,
            copy,
            meta={
                **entry["meta"],
                "from_zoo": {"harness_commit": entry.get("harness_commit"), "command": entry["command"]},
            },
        )
        return True

    # --- out of the cache -------------------------------------------------------------

    def add(self, store: ArtifactStore, key: str, label: str, command: str) -> dict[str, Any]:
        """Export the cached artifact ``key`` into the zoo (SB3 optimiser state dropped)."""
        if not store.has(key):
            raise BenchError(f"artifact {key[:12]} is not in the cache {store.root}: run `{command}` first")
        manifest = store.manifest(key)
        target = self.root / key
        tmp = self.root / f".tmp-{key}"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        files = {}
        for name in manifest["files"]:
            src, dst = store.path(key) / name, tmp / name
            dst.parent.mkdir(parents=True, exist_ok=True)
            if name.endswith(".zip"):
                _save_without_optimizer(src, dst)
            else:
                shutil.copyfile(src, dst)
            files[name] = file_sha256(dst)
        shutil.rmtree(target, ignore_errors=True)
        tmp.rename(target)
        result = {k: v for k, v in manifest["result"].items() if k != "from_zoo"}
        meta = {k: v for k, v in manifest["meta"].items() if k != "from_zoo"}
        built = manifest.get("built") or {}
        entry = {
            "key": key,
            "label": label,
            "job": meta.get("job"),
            "command": command,
            # the commit that trained it (stores older than this field did not record it)
            "harness_commit": built.get("harness_commit"),
            "built": built.get("created"),
            "seconds": built.get("seconds"),  # its job's wall time, for `--dry-run` and COST.md
            "hardware": built.get("hardware"),  # the machine that took ``seconds`` (None: not recorded)
            "exported_by_commit": harness_commit(),
            "files": files,
            "meta": meta,
            "result": result,
        }
        entries = self.entries()
        entries[key] = entry  # shipped (no "shipped": false)
        self._write(entries)
        return entry

    def unship(self, key: str) -> None:
        """Keep ``key`` listed (provenance, rebuild command) but drop its files from the zoo."""
        entries = self.entries()
        entries[key] = {**entries[key], "shipped": False, "bytes": entry_bytes(entries[key], self.root)}
        self._write(entries)
        shutil.rmtree(self.root / key, ignore_errors=True)

    def remove(self, key: str) -> None:
        """Drop an artifact (its files and its manifest entry)."""
        entries = self.entries()
        entries.pop(key, None)
        self._write(entries)
        shutil.rmtree(self.root / key, ignore_errors=True)

    def size_bytes(self) -> int:
        return folder_bytes(self.root)


def _save_without_optimizer(src: Path, dst: Path) -> None:
    """Re-save an SB3 model with a fresh optimiser (same policy parameters, no Adam moments)."""
    from harness.sb3.victim import detect_algorithm

    model = detect_algorithm(src).load(src, device="cpu")
    from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

    optimizer = getattr(model.policy, "optimizer", None)
    if optimizer is None or not isinstance(model, OnPolicyAlgorithm):
        shutil.copyfile(src, dst)  # off-policy models keep their several optimisers
    else:
        model.policy.optimizer = type(optimizer)(model.policy.parameters(), **optimizer.defaults)
        model.save(dst)
    _normalise_zip(dst)


ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)


def _normalise_zip(path: Path) -> None:
    """Rewrite a zip with every member dated :data:`ZIP_EPOCH` (SB3 dates three of them with the
    time of saving), so exporting the same model twice gives the same bytes and the same sha256,
    and deflated (SB3 stores its members uncompressed; its pickled ``data`` member, which holds the
    spaces of an image policy, deflates some fifty-fold)."""
    import zipfile

    tmp = path.with_name(path.name + ".tmp")
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(tmp, "w") as dst:
        for info in src.infolist():
            fixed = zipfile.ZipInfo(info.filename, date_time=ZIP_EPOCH)
            fixed.compress_type, fixed.external_attr = zipfile.ZIP_DEFLATED, info.external_attr
            dst.writestr(fixed, src.read(info), compresslevel=9)
    tmp.replace(path)


def ship_priority(entry: dict[str, Any], default_scenario: str, default_job: Collection[str] = ()) -> tuple[int, str]:
    """Which artifacts ship first within the zoo's size limit: what the default job plans
    (``default_job``, its keys: 0), so that it only evaluates; then what a submitter needs to
    evaluate a new attack on the whole grid without training — target policies, demonstrations and
    every victim at the quick budget (1); then the default scenario's other quick adversaries (2),
    the other quick-budget artifacts (3) and the rest (4: the paper budget)."""
    budget = (entry.get("meta") or {}).get("budget")
    budget = budget.get("name") if isinstance(budget, dict) else budget
    job, label = entry.get("job"), entry.get("label", "")
    if entry.get("key") in default_job:
        rank = 0
    elif job == "collect_demos" or (budget == "quick" and job in ("train_target", "train_victim")):
        rank = 1
    elif budget == "quick" and job == "fit_adversary" and f" on {default_scenario} " in label:
        rank = 2
    elif budget == "quick":
        rank = 3
    else:
        rank = 4
    return rank, label


def entry_bytes(entry: dict[str, Any], root: Path) -> int:
    return sum((root / entry["key"] / n).stat().st_size for n in entry["files"] if (root / entry["key"] / n).is_file())


def pack(
    zoo: "Zoo", limit_bytes: int, default_scenario: str, default_job: Collection[str] = (), dry_run: bool = False
) -> list[dict[str, Any]]:
    """Ship the shipped entries in :func:`ship_priority` order while they fit in ``limit_bytes``,
    smallest first within what a submitter needs and within the ranks past the default scenario's
    adversaries (so that as many of them ship as fit: a 16x16 RGB MiniGrid victim weighs some
    fifteen Meta-World ones); the others stay listed, with their size, but lose their files.  What
    is not an entry's (the manifest) counts too, so that the whole folder fits.  Returns the
    entries unshipped."""
    entries = list(zoo.shipped().values())
    sizes = {e["key"]: entry_bytes(e, zoo.root) for e in entries}
    used = max(0, zoo.size_bytes() - sum(sizes.values()))

    def order(entry: dict[str, Any]) -> tuple[int, int, str]:
        rank, label = ship_priority(entry, default_scenario, default_job)
        return rank, sizes[entry["key"]] if rank in (1, 3, 4) else 0, label

    dropped = []
    for entry in sorted(entries, key=order):
        size = sizes[entry["key"]]
        if used + size <= limit_bytes:
            used += size
            continue
        dropped.append(entry)
        if not dry_run:
            zoo.unship(entry["key"])
    return dropped
