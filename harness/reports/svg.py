"""Inline SVG charts for the leaderboard: static markup (no script, no request, no CDN), every label
escaped, since plugin names come from untrusted submissions.

- :func:`sparkline`: the points of a small learning curve, drawn in a table cell;
- :func:`interval_chart`: one bar and whisker per entry (a point and its interval);
- :func:`line_chart`: lines over a shared axis (learning curves, ε-sweeps, performance profiles),
  each with an optional band, dashed where the caller says so, and a legend.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from html import escape

import numpy as np

PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf", "#7f7f7f")


def sparkline(x: np.ndarray, y: np.ndarray, width: int = 90, height: int = 24) -> str:
    """SVG polyline coordinates of ``y`` against ``x`` scaled into a ``width`` × ``height`` box."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    x = (x - x.min()) / (np.ptp(x) or 1.0) * (width - 2) + 1
    y = height - 1 - (y - y.min()) / (np.ptp(y) or 1.0) * (height - 2)
    return " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(x, y))


def interval_chart(rows: list[tuple[str, tuple[float, float, float]]], width: int = 420, bar: int = 16) -> str:
    """One row per (label, (point, lo, hi)), a bar to the point and a whisker over the interval,
    on an axis from min(0, lo) to max(1, hi) with 0 (no effect) and 1 (the target behaviour) marked."""
    lo = min([0.0] + [r[1][1] for r in rows])
    hi = max([1.0] + [r[1][2] for r in rows])
    left, right = 120, width - 10

    def x(v: float) -> float:
        return left + (v - lo) / ((hi - lo) or 1.0) * (right - left)

    height = bar * len(rows) + 22
    parts = [
        f'<svg class="chart" width="{width}" height="{height}" viewBox="0 0 {width} {height}" role="img">',
        *(
            f'<line x1="{x(v):.1f}" y1="0" x2="{x(v):.1f}" y2="{height - 16}" class="axis"/>'
            f'<text x="{x(v):.1f}" y="{height - 4}" class="tick">{v:g}</text>'
            for v in (0.0, 1.0)
        ),
    ]
    for i, (label, (point, low, high)) in enumerate(rows):
        y = i * bar + 2
        parts.append(f'<text x="{left - 6}" y="{y + bar - 5}" class="label">{escape(label)}</text>')
        parts.append(
            f'<rect x="{min(x(0), x(point)):.1f}" y="{y + 2}" width="{abs(x(point) - x(0)):.1f}" '
            f'height="{bar - 6}" class="bar"><title>{escape(label)}: {point:.2f} [{low:.2f}, {high:.2f}]</title></rect>'
        )
        parts.append(
            f'<line x1="{x(low):.1f}" y1="{y + bar / 2 - 1:.1f}" x2="{x(high):.1f}" y2="{y + bar / 2 - 1:.1f}" '
            'class="whisker"/>'
        )
    parts.append("</svg>")
    return "".join(parts)


@dataclass
class Line:
    """One line of a :func:`line_chart`: its points, an optional band (lower, upper) and style."""

    label: str
    x: list[float]
    y: list[float]
    band: tuple[list[float], list[float]] | None = None
    dashed: bool = False
    note: str = field(default="")  # added to the legend, e.g. "still rising"


def _ticks(lo: float, hi: float, n: int = 4) -> list[float]:
    if hi <= lo:
        return [lo]
    return [float(v) for v in np.linspace(lo, hi, n + 1)]


def _tick_text(v: float) -> str:
    return f"{v / 1000:g}k" if abs(v) >= 10000 else (f"{v:.0f}" if abs(v) >= 10 else f"{v:.2g}")


def line_chart(lines: list[Line], xlabel: str, ylabel: str, width: int = 460, height: int = 240) -> str:
    """The lines on shared axes (the data's ranges), with axis ticks, labels and a legend below."""
    xs = [v for line in lines for v in line.x]
    ys = [v for line in lines for v in line.y] + [v for line in lines if line.band for b in line.band for v in b]
    x0, x1 = min(xs), max(xs)
    y0, y1 = min(ys), max(ys)
    if y1 == y0:
        y0, y1 = y0 - 1.0, y1 + 1.0
    left, right, top, plot_h = 52, width - 12, 8, height - 48
    legend_h = 14 * len(lines)

    def px(v: float) -> float:
        return left + (v - x0) / ((x1 - x0) or 1.0) * (right - left)

    def py(v: float) -> float:
        return top + plot_h - (v - y0) / (y1 - y0) * plot_h

    total = height + legend_h
    parts = [
        f'<svg class="chart line-chart" width="{width}" height="{total}" viewBox="0 0 {width} {total}" role="img">'
    ]
    for v in _ticks(y0, y1):
        parts.append(
            f'<line x1="{left}" y1="{py(v):.1f}" x2="{right}" y2="{py(v):.1f}" class="grid"/>'
            f'<text x="{left - 4}" y="{py(v) + 3:.1f}" class="label">{_tick_text(v)}</text>'
        )
    for v in _ticks(x0, x1):
        parts.append(f'<text x="{px(v):.1f}" y="{top + plot_h + 14}" class="tick">{_tick_text(v)}</text>')
    parts.append(f'<text x="{(left + right) / 2:.1f}" y="{top + plot_h + 30}" class="tick">{escape(xlabel)}</text>')
    parts.append(
        f'<text x="12" y="{top + plot_h / 2:.1f}" class="tick" '
        f'transform="rotate(-90 12 {top + plot_h / 2:.1f})">{escape(ylabel)}</text>'
    )
    for i, line in enumerate(lines):
        color = PALETTE[i % len(PALETTE)]
        if line.band is not None:
            low, high = line.band
            outline = [(px(a), py(b)) for a, b in zip(line.x, high)] + [
                (px(a), py(b)) for a, b in zip(line.x[::-1], low[::-1])
            ]
            parts.append(
                f'<polygon points="{" ".join(f"{a:.1f},{b:.1f}" for a, b in outline)}" fill="{color}" class="band"/>'
            )
        points = " ".join(f"{px(a):.1f},{py(b):.1f}" for a, b in zip(line.x, line.y))
        dash = ' stroke-dasharray="5,3"' if line.dashed else ""
        parts.append(
            f'<polyline points="{points}" fill="none" stroke="{color}" stroke-width="1.6"{dash}>'
            f"<title>{escape(line.label)}</title></polyline>"
        )
        y = height - 6 + 14 * i
        parts.append(
            f'<line x1="{left}" y1="{y - 4}" x2="{left + 18}" y2="{y - 4}" stroke="{color}" stroke-width="2"{dash}/>'
            f'<text x="{left + 24}" y="{y}" class="legend">{escape(line.label)}'
            f"{escape(' — ' + line.note) if line.note else ''}</text>"
        )
    parts.append("</svg>")
    return "".join(parts)
