"""``bench export``: records as flat files (one row per cell and one per episode)."""

from __future__ import annotations

from pathlib import Path

from harness.core.errors import ConfigError

FORMATS = ("csv", "parquet")


def export(results_dir: str | Path, out: str | Path, fmt: str = "csv") -> list[Path]:
    from harness.results import load_episodes, load_records

    if fmt not in FORMATS:
        raise ConfigError(f"format must be one of {FORMATS}, got {fmt!r}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, df in (("cells", load_records(results_dir)), ("episodes", load_episodes(results_dir))):
        df = df.copy()
        for col in ("defense_config", "attack_config"):
            if col in df:
                df[col] = df[col].apply(lambda c: "" if not c else ",".join(f"{k}={v}" for k, v in sorted(c.items())))
        path = out / f"{name}.{fmt}"
        tmp = path.with_name(f".{path.name}.tmp")
        if fmt == "csv":
            df.to_csv(tmp, index=False)
        else:
            df.to_parquet(tmp, index=False)
        tmp.replace(path)
        written.append(path)
    return written
