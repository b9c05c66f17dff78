"""The paper's reported numbers, transcribed from its LaTeX source into data.

``python -m harness.reports.paper PAPER.tex`` (the paper's LaTeX source) parses the
tables listed in :data:`LAYOUTS` (mean ± std cells, plain numbers, bold marks, multirow
groups) and writes ``tables/reported.json``: one entry per number, naming the table label
and row it came from.  The parser reads the numbers; the layouts only name the columns, so
no reported value is typed by hand.  ``tests/test_reports.py`` checks the file's shape.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path
from typing import Any

from harness.reports.layouts import DEFENSE_NAMES, LAYOUTS

REPORTED = Path(__file__).resolve().parents[2] / "tables" / "reported.json"

_NUM = r"-?\d+(?:\.\d+)?"


def _strip(cell: str) -> str:
    cell = re.sub(r"\\textcolor\{[^}]*\}\{[^{}]*(?:\{[^{}]*\}[^{}]*)*\}", "", cell)  # (↑7.1%) annotations
    return cell.replace("\\,", " ").strip()


def parse_value(cell: str) -> dict[str, Any] | None:
    """``\\meanstd{a}{b}``, ``a $\\pm$ b``, ``2.2h``, ``28.2\\%`` or a plain number; None for text."""
    c = _strip(cell)
    bold = "\\textbf" in c
    m = re.search(rf"\\meanstd\{{({_NUM})\}}\{{({_NUM})\}}", c) or re.search(rf"({_NUM})\s*\$\\pm\$\s*({_NUM})", c)
    if m:
        return {"mean": float(m.group(1)), "std": float(m.group(2)), "bold": bold}
    plain = re.sub(r"\\textbf\{(.*)\}", r"\1", c).replace("{", "").replace("}", "").strip()
    m = re.fullmatch(rf"({_NUM})\s*(h|\\%)?", plain)
    if m:
        return {
            "mean": float(m.group(1)),
            "std": None,
            "bold": bold,
            **({"unit": "hours" if m.group(2) == "h" else "percent"} if m.group(2) else {}),
        }
    return None


def _text(cell: str) -> str:
    c = re.sub(r"\\multirow\{[^}]*\}\{[^}]*\}\{(.*)\}", r"\1", _strip(cell))
    c = re.sub(r"\\textbf\{(.*?)\}", r"\1", c)
    c = re.sub(r"\$(\d+) \\times (\d+)\$", r"\1x\2", c)
    return c.replace("{", "").replace("}", "").strip()


def _split(text: str, sep: str) -> list[str]:
    """Split at ``sep`` outside braces."""
    out, depth, cur = [], 0, []
    i = 0
    while i < len(text):
        ch = text[i]
        if ch == "{":
            depth += 1
        elif ch == "}":
            depth -= 1
        if depth == 0 and text.startswith(sep, i):
            out.append("".join(cur))
            cur = []
            i += len(sep)
            continue
        cur.append(ch)
        i += 1
    out.append("".join(cur))
    return out


def _tables(tex: str) -> dict[str, dict[str, str]]:
    found = {}
    for m in re.finditer(r"\\begin\{(table\*?|wraptable)\}(.*?)\\end\{\1\}", tex, re.S):
        body = m.group(2)
        label = re.search(r"\\label\{([^}]*)\}", body)
        caption = re.search(r"\\caption\{(.*?)\.", body, re.S)
        if label:
            found[label.group(1)] = {"body": body, "caption": caption.group(1).strip() if caption else ""}
    return found


def parse_table(body: str, layout: dict[str, Any]) -> list[dict[str, Any]]:
    lines = [ln for ln in body.splitlines() if not ln.strip().startswith("%")]
    body = "\n".join(lines)
    start = body.index("\\midrule") + len("\\midrule") if "\\midrule" in body else 0
    rows_tex = body[start : body.index("\\bottomrule")]
    rows_tex = re.sub(r"\\cmidrule(\([^)]*\))?\{[^}]*\}", "", rows_tex).replace("\\midrule", "")
    keys, columns = layout["keys"], layout["columns"]
    sticky: dict[str, str] = {}
    entries = []
    for row in _split(rows_tex, "\\\\"):
        cells = [c.strip() for c in _split(row, "&")]
        if not any(cells):
            continue
        if len(cells) != len(keys) + len(columns):
            continue  # e.g. the "avg. improvement" line; kept separately below
        labels: dict[str, Any] = {}
        for name, cell in zip(keys, cells[: len(keys)]):
            value = parse_value(cell) if name == "target" else None
            text = _text(cell)
            if text and not text.startswith("("):  # "(RGB image input)" continues the label above
                sticky[name] = json.dumps(value) if value else text
            labels[name] = sticky.get(name, "")
        if labels.get("scenario", "").lower().startswith("avg"):
            continue  # the average row of Table 3 is kept as average_improvement_percent
        if "defense" in labels:
            labels["defense"] = DEFENSE_NAMES.get(labels["defense"].lower().split(" (")[0], labels["defense"])
        if "target" in labels and labels["target"]:
            labels["target"] = json.loads(labels["target"])
        labels["scenario_id"] = layout["scenario"].format(labels["scenario"].lower())
        row_keys = labels
        for name, cell in zip(columns, cells[len(keys) :]):
            value = parse_value(cell)
            if value is not None:
                entries.append({**row_keys, "column": name, **value})
    return entries


def transcribe(paper: Path) -> dict[str, Any]:
    tex = paper.read_text()
    tables = _tables(tex)
    out: dict[str, Any] = {"source": paper.name, "tables": {}}
    for label, layout in LAYOUTS.items():
        if label not in tables:
            raise KeyError(f"table {label!r} not found in {paper}")
        entries = parse_table(tables[label]["body"], layout)
        out["tables"][layout["name"]] = {
            "label": label,
            "caption": tables[label]["caption"],
            "keys": layout["keys"],
            "columns": layout["columns"],
            "scenario": layout["scenario"],
            "entries": entries,
        }
    avg = re.search(r"avg\.\\ improvement.*?(" + _NUM + r")\\%", tables["tab:clean_performance_comparison"]["body"])
    if avg:
        out["tables"]["clean"]["average_improvement_percent"] = float(avg.group(1))
    return out


def load_reported(path: Path = REPORTED) -> dict[str, Any]:
    return json.loads(Path(path).read_text())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("paper", type=Path)
    p.add_argument("--out", type=Path, default=REPORTED)
    args = p.parse_args()
    from harness.core.io import atomic_write_json

    atomic_write_json(args.out, transcribe(args.paper))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
