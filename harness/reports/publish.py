"""The published grid: committed records, and the pages generated from them, kept in step.

``published/records/`` holds the records the project ships (protocol v1, the quick budget);
``tables/generated/`` (the paper's tables, their figures, ``REPRODUCTION.md``; ``COST.md`` from
them and the zoo's manifest) and ``leaderboard/`` are generated from them and committed beside
them, so a fresh clone shows the results without running anything.  :func:`stale` regenerates
everything into a temporary folder and names every file that differs from what is committed;
``bench publish --check`` (in ``make test``) runs it after :func:`check_records`, so a record, a
template or a report rule cannot change without its pages.  Generation is deterministic: pages show what the records say
(their commits and dates), never when or where they were generated.
"""

from __future__ import annotations

import filecmp
import tempfile
from pathlib import Path

PUBLISHED = Path("published")
"""The committed results folder (relative to the checkout's root, where ``bench`` is run)."""
TABLES = Path("tables/generated")
LEADERBOARD = Path("leaderboard")
ZOO = Path("zoo")
"""The committed zoo, whose manifest times the artifacts the records name (``COST.md``)."""


def generate(
    results: Path, tables: Path, leaderboard: Path, cost: list[dict] | None = None, left: list[dict] | None = None
) -> list[Path]:
    """Write the tables, figures, reproduction report and leaderboard of ``results``, and with
    ``cost`` (:func:`harness.pipeline.estimate.recorded_cost`'s rows) ``COST.md``, with ``left``
    (:func:`harness.cli.grid.grid_left`'s parts) its "What is left"."""
    from harness.reports.cost import write_cost
    from harness.reports.leaderboard import write_leaderboard
    from harness.reports.plots import write_plots
    from harness.reports.reproduction import write_report
    from harness.reports.tables import write_tables

    written = write_tables(results, tables)
    written += write_plots(results, tables / "figures")
    written.append(write_report(results, tables / "REPRODUCTION.md"))
    written.append(write_leaderboard(results, leaderboard))
    if cost is not None:
        written.append(write_cost(cost, results, tables / "COST.md", left))
    return written


def check_records(results: Path) -> list[str]:
    """Every problem of the committed records: unreadable, not schema v1, metrics that are not
    their episodes', a protocol-v1 claim that does not hold, or a row whose records were measured
    on different victims or target policies (one line each)."""
    import json

    from harness.core.errors import InvalidRecord
    from harness.results import RECORDS_DIR, protocol_claim_problems, read_record

    problems, records = [], {}
    for path in sorted((results / RECORDS_DIR).glob("*.json")):
        try:
            record = read_record(path)
        except (OSError, json.JSONDecodeError, InvalidRecord) as e:
            problems.append(f"{path}: {e}")
            continue
        records[path] = record
        if not record.get("is_standard_protocol"):
            problems.append(f"{path}: not a protocol-v1 record (the published grid holds only those)")
        for problem in protocol_claim_problems(record):
            problems.append(f"{path}: {problem}")
    return problems + mixed_artifacts(records)


NEEDED_TO_EVALUATE = ("victim", "target", "demos")
"""What a submitter needs shipped to evaluate a new attack on the grid without training."""


def zoo_problems(results: Path, zoo: Path) -> list[str]:
    """The artifacts the records of ``results`` name that ``zoo``'s manifest does not list, and
    the victims, target policies and demonstrations it lists without shipping although they would
    fit in the zoo's free room (one line each, naming a record that uses it); none where there is no
    zoo."""
    import json

    from harness.core.limits import ZOO_LIMIT_BYTES, folder_bytes

    try:
        listed = {e["key"]: e for e in json.loads((zoo / "manifest.json").read_text())["artifacts"]}
    except FileNotFoundError:
        return []
    except (OSError, ValueError, KeyError, TypeError) as e:
        return [f"{zoo / 'manifest.json'}: not a zoo manifest ({e})"]
    room = ZOO_LIMIT_BYTES - folder_bytes(zoo)
    problems: dict[str, str] = {}
    for path, record in _readable(results):
        for role, key in sorted(((record or {}).get("artifacts") or {}).items()):
            if key in problems:
                continue
            entry = listed.get(key)
            if entry is None:
                problems[key] = f"{path}: its {role} {key[:12]} is not in {zoo / 'manifest.json'} (bench zoo add)"
            elif role in NEEDED_TO_EVALUATE and entry.get("shipped") is False and entry.get("bytes", 0) <= room:
                problems[key] = (
                    f"{path}: its {role} {key[:12]} is listed but not shipped in {zoo} (a submitter needs it to "
                    "evaluate a new attack without training; bench zoo pack ships it first)"
                )
    return list(problems.values())


def mixed_artifacts(records: dict[Path, dict]) -> list[str]:
    """Rows whose cells name more than one trained victim (scenario, victim variant, training seed)
    or target policy (scenario, training seed): a retrained victim's new cells published beside
    its predecessor's old ones, which the tables would read as one row."""
    seen: dict[tuple, dict[str, Path]] = {}
    for path, r in records.items():
        artifacts, seed = r.get("artifacts") or {}, r["seeds"]["train"]
        if artifacts.get("victim") and r["kind"] != "target":
            seen.setdefault(("victim", r["scenario"], r["variant"], seed), {}).setdefault(artifacts["victim"], path)
        if artifacts.get("target"):
            seen.setdefault(("target", r["scenario"], "target", seed), {}).setdefault(artifacts["target"], path)
    return [
        f"{what} {scenario} {variant} (seed {seed}): its records name {len(keys)} different {what}s "
        f"({', '.join(f'{k[:12]} in {p.name}' for k, p in sorted(keys.items()))}); publish one run's"
        for (what, scenario, variant, seed), keys in sorted(seen.items())
        if len(keys) > 1
    ]


PUBLISHED_BUDGET = "quick"
"""The training budget of the published grid's records (while it has none)."""


def _readable(folder: Path):
    """(path, record or None when it is not a readable schema-v1 record) for each record file."""
    import json

    from harness.core.errors import InvalidRecord
    from harness.results import RECORDS_DIR, read_record

    for path in sorted((folder / RECORDS_DIR).glob("*.json")):
        try:
            yield path, read_record(path)
        except (OSError, json.JSONDecodeError, InvalidRecord):
            yield path, None


def published_budget(published: Path) -> str:
    """The training budget most records of ``published`` have (:data:`PUBLISHED_BUDGET` without any)."""
    from collections import Counter

    budgets = Counter(r.get("budget") for _, r in _readable(published) if r)
    return budgets.most_common(1)[0][0] if budgets else PUBLISHED_BUDGET


def _cell(record: dict) -> tuple:
    return (
        record["scenario"],
        record["variant"],
        record.get("attack_variant"),
        record["kind"],
        record["seeds"]["train"],
        record.get("epsilon"),
    )


def merge(source: Path, published: Path) -> dict[str, int]:
    """Bring the records of ``source`` into ``published``: per cell (scenario, victim, attack
    variant, kind, training seed, ε) the newest protocol-v1 record of either folder at the
    published records' budget (the one most of them have; :data:`PUBLISHED_BUDGET` without any),
    and only the cells measured on their row's newest victim (its clean cell's) and the
    scenario's newest target policy (its target cell's) — so a retrained victim's new cells
    replace the old ones and never sit beside them.  Returns the counts: ``added`` (new cells),
    ``replaced`` (a newer record of a published cell), ``dropped`` (published cells of an older
    victim or target, removed), ``skipped`` (records of ``source`` not eligible or unreadable)."""
    import shutil

    from harness.results import RECORDS_DIR, protocol_claim_problems

    budget = published_budget(published)
    counts = {"added": 0, "replaced": 0, "dropped": 0, "skipped": 0}
    newest: dict[tuple, tuple[Path, dict]] = {}
    mine: dict[tuple, list[Path]] = {}  # the published records of each cell
    for folder, is_published in ((published, True), (source, False)):
        for path, record in _readable(folder):
            if record is None:
                counts["skipped"] += not is_published
                continue
            eligible = record.get("is_standard_protocol") and record.get("budget") == budget
            if not eligible or protocol_claim_problems(record):
                counts["skipped"] += not is_published
                continue
            cell = _cell(record)
            if is_published:
                mine.setdefault(cell, []).append(path)
            if cell not in newest or (record["created"], path.name) > (
                newest[cell][1]["created"],
                newest[cell][0].name,
            ):
                newest[cell] = (path, record)
    victim = {(c[0], c[1], c[4]): r["artifacts"].get("victim") for c, (_, r) in newest.items() if c[3] == "clean"}
    target = {(c[0], c[4]): r["artifacts"].get("target") for c, (_, r) in newest.items() if c[3] == "target"}

    def current(cell: tuple, record: dict) -> bool:
        artifacts = record.get("artifacts") or {}
        v, t = victim.get((cell[0], cell[1], cell[4])), target.get((cell[0], cell[4]))
        on_victim = cell[3] == "target" or not artifacts.get("victim") or v is None or artifacts["victim"] == v
        return on_victim and (not artifacts.get("target") or t is None or artifacts["target"] == t)

    (published / RECORDS_DIR).mkdir(parents=True, exist_ok=True)
    for cell, (path, record) in newest.items():
        keep = path if current(cell, record) else None
        old = [p for p in mine.get(cell, []) if p != keep]
        for p in old:
            p.unlink()
        if keep is None:
            counts["dropped"] += bool(old)
        elif keep not in mine.get(cell, []):
            shutil.copy2(keep, published / RECORDS_DIR / keep.name)
            counts["replaced" if old else "added"] += 1
    return counts


def _files(root: Path) -> set[Path]:
    return {p.relative_to(root) for p in root.rglob("*") if p.is_file()} if root.is_dir() else set()


def stale(
    results: Path, tables: Path, leaderboard: Path, cost: list[dict] | None = None, left: list[dict] | None = None
) -> list[str]:
    """The generated files that differ from a fresh generation (missing, extra or changed)."""
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        fresh_tables, fresh_board = Path(tmp) / "tables", Path(tmp) / "leaderboard"
        generate(results, fresh_tables, fresh_board, cost, left)
        for committed, fresh in ((tables, fresh_tables), (leaderboard, fresh_board)):
            have, want = _files(committed), _files(fresh)
            out += [f"{committed / p}: missing (run `bench publish`)" for p in sorted(want - have)]
            out += [
                f"{committed / p}: not generated from the records (run `bench publish`)" for p in sorted(have - want)
            ]
            out += [
                f"{committed / p}: out of date (run `bench publish`)"
                for p in sorted(want & have)
                if not filecmp.cmp(committed / p, fresh / p, shallow=False)
            ]
    return out
