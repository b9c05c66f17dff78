"""Size limits of what the project commits, and how a folder is measured against them."""

from __future__ import annotations

from pathlib import Path

ZOO_LIMIT_BYTES = 100 * 2**20
"""The zoo folder's size limit (SPEC: the committed artifacts stay under 100 MB)."""


def folder_bytes(root: Path) -> int:
    """The bytes of every file under ``root`` (0 where it is not a folder)."""
    return sum(f.stat().st_size for f in root.rglob("*") if f.is_file()) if root.is_dir() else 0
