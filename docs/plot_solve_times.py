#!/usr/bin/env python3
"""Draw docs/img/batch-solve-times.svg from docs/results/batch-solve-times.csv.

The CSV has one row per criterion measurement: `build` (a label), `samples`
(the fresh batch solve's sample count) and `time_ms` (criterion's point
estimate). Each build (in the order of its label) is drawn as a line through the median of its rounds
at each sample count, with a bar from the fastest to the slowest round.
Standard library only, so that the figure can be redrawn anywhere:

    python3 docs/plot_solve_times.py
"""

import csv
import math
import statistics
from pathlib import Path

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "results" / "batch-solve-times.csv"
TARGET = HERE / "img" / "batch-solve-times.svg"

WIDTH, HEIGHT = 720, 440
LEFT, RIGHT, TOP, BOTTOM = 70, 170, 40, 60
COLOURS = ["#d62728", "#1f77b4", "#2ca02c", "#9467bd"]


def read_rows():
    with SOURCE.open(newline="") as f:
        return [
            (row["build"], int(row["samples"]), float(row["time_ms"]))
            for row in csv.DictReader(f)
        ]


def nice_step(span):
    """A round tick step (1, 2 or 5 times a power of ten) giving about five ticks over `span`."""
    raw = span / 5
    magnitude = 10 ** math.floor(math.log10(raw))
    return next(f * magnitude for f in (1, 2, 5, 10) if f * magnitude >= raw)


def main():
    rows = read_rows()
    builds = sorted({b for b, _, _ in rows})
    samples = sorted({s for _, s, _ in rows})
    top_ms = max(t for _, _, t in rows) * 1.1
    max_samples = max(samples) * 1.05
    plot_w, plot_h = WIDTH - LEFT - RIGHT, HEIGHT - TOP - BOTTOM

    def x_of(n):
        return LEFT + n / max_samples * plot_w

    def y_of(ms):
        return TOP + plot_h - ms / top_ms * plot_h

    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{HEIGHT}" '
        f'font-family="sans-serif" font-size="13">',
        f'<rect width="{WIDTH}" height="{HEIGHT}" fill="white"/>',
        f'<text x="{LEFT + plot_w / 2}" y="22" text-anchor="middle" font-size="15">'
        "Fresh batch_ml solve time against samples (criterion)</text>",
        f'<line x1="{LEFT}" y1="{TOP + plot_h}" x2="{LEFT + plot_w}" y2="{TOP + plot_h}" stroke="black"/>',
        f'<line x1="{LEFT}" y1="{TOP}" x2="{LEFT}" y2="{TOP + plot_h}" stroke="black"/>',
    ]
    step = nice_step(top_ms)
    tick = 0.0
    while tick <= top_ms:
        y = y_of(tick)
        out.append(f'<line x1="{LEFT - 4}" y1="{y:.1f}" x2="{LEFT + plot_w}" y2="{y:.1f}" stroke="#ddd"/>')
        out.append(f'<text x="{LEFT - 8}" y="{y + 4:.1f}" text-anchor="end">{tick:g}</text>')
        tick += step
    for n in samples:
        x = x_of(n)
        out.append(f'<line x1="{x:.1f}" y1="{TOP + plot_h}" x2="{x:.1f}" y2="{TOP + plot_h + 4}" stroke="black"/>')
        out.append(f'<text x="{x:.1f}" y="{TOP + plot_h + 20}" text-anchor="middle">{n}</text>')
    out.append(
        f'<text x="{LEFT + plot_w / 2}" y="{HEIGHT - 15}" text-anchor="middle">samples</text>'
    )
    out.append(
        f'<text x="18" y="{TOP + plot_h / 2}" text-anchor="middle" '
        f'transform="rotate(-90 18 {TOP + plot_h / 2})">ms per solve</text>'
    )
    for k, build in enumerate(builds):
        colour = COLOURS[k % len(COLOURS)]
        points = []
        for n in samples:
            times = [t for b, s, t in rows if b == build and s == n]
            if not times:
                continue
            x = x_of(n)
            out.append(
                f'<line x1="{x:.1f}" y1="{y_of(min(times)):.1f}" x2="{x:.1f}" '
                f'y2="{y_of(max(times)):.1f}" stroke="{colour}" stroke-width="3"/>'
            )
            points.append(f"{x:.1f},{y_of(statistics.median(times)):.1f}")
        out.append(
            f'<polyline points="{" ".join(points)}" fill="none" stroke="{colour}" stroke-width="2"/>'
        )
        for p in points:
            cx, cy = p.split(",")
            out.append(f'<circle cx="{cx}" cy="{cy}" r="3.5" fill="{colour}"/>')
        ly = TOP + 20 + 22 * k
        lx = LEFT + plot_w + 15
        out.append(f'<line x1="{lx}" y1="{ly}" x2="{lx + 25}" y2="{ly}" stroke="{colour}" stroke-width="2"/>')
        out.append(f'<text x="{lx + 32}" y="{ly + 4}">{build}</text>')
    out.append("</svg>")
    TARGET.parent.mkdir(parents=True, exist_ok=True)
    TARGET.write_text("\n".join(out) + "\n")
    print(TARGET)


if __name__ == "__main__":
    main()
