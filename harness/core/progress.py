"""Progress display for long steps (training, evaluation)."""

from __future__ import annotations

import os
import sys

from tqdm.auto import tqdm


def progress_enabled(requested: bool = True) -> bool:
    return requested and os.environ.get("BENCH_PROGRESS", "1") != "0" and sys.stderr.isatty()


def bar(total: int, desc: str, enabled: bool = True, unit: str = "it"):
    return tqdm(total=total, desc=desc, unit=unit, disable=not progress_enabled(enabled),
                leave=False, dynamic_ncols=True)
