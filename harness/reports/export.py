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
    written.append(_plugins(out, fmt))
    return written


def _plugins(out: Path, fmt: str) -> Path:
    """``plugins.<fmt>``: every registered attack and defense with its paper, BibTeX and licence."""
    import pandas as pd

    from harness.core import registry

    rows = []
    for kind, reg in (("attack", registry.attack_registry), ("defense", registry.defense_registry)):
        for spec in reg.values():
            meta = spec.metadata or {}
            rows.append(
                {
                    "kind": kind,
                    "id": spec.id,
                    "source": spec.source,
                    "version": spec.version,
                    "description": spec.description,
                    "name": meta.get("name"),
                    "authors": "; ".join(meta.get("authors") or []),
                    "title": meta.get("title"),
                    "venue": meta.get("venue"),
                    "year": meta.get("year"),
                    "paper_url": meta.get("paper_url"),
                    "license": meta.get("license"),
                    "bibtex": meta.get("bibtex"),
                }
            )
    path = out / f"plugins.{fmt}"
    df = pd.DataFrame(rows)
    df.to_csv(path, index=False) if fmt == "csv" else df.to_parquet(path, index=False)
    return path
