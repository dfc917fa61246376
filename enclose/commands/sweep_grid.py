"""``enclose sweep`` on a sweep file with a ``[grid]`` table: a sub-sweep per cell, a table, heat maps."""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path

import numpy as np

from sim.grid import SweepGrid

# The two figures a grid answers with: how often a law fails, and how far off its bad runs fly.
# The last number is the least top of the colour scale: a map of zeros stays readable.
HEAT_MAPS = (("failure_rate", "failure rate", "{:.1%}", 0.01),
             ("rho_rms_m_p95", "RMS |rho| p95 [m]", "{:.3g}", 1e-3))


def run_grid_command(args, grid: SweepGrid, laws: list[str], runner) -> int:
    from sim.sweep import summarise

    start = time.perf_counter()
    outcome = runner(list(grid.cells), args.n, args.seed, laws)
    cells = [(values, {law.name: summarise(law) for law in runs})
             for values, (_, runs) in zip(grid.values, outcome, strict=True)]
    wall = time.perf_counter() - start
    keys = [a.key for a in grid.axes]
    paths = []
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        paths = [write_grid_csv(out / "grid.csv", keys, cells)]
        paths += plot_grid(out, grid, laws, cells)
    if args.json:
        print(json.dumps({"axes": keys, "cells": [{"values": dict(zip(keys, values, strict=True)), **s}
                                                  for values, s in cells], "wall_time_s": wall}))
        return 0
    print(format_grid(grid, cells, args.n, args.seed, args.config))
    print(f"{len(cells)} cells, wall time {wall:.2f} s" + ("" if args.scheduler is None
                                                         else f" on {args.scheduler}"))
    for path in paths:
        print(f"wrote {path}")
    return 0


def _cell(value, fmt: str) -> str:
    return "n/a" if value is None else fmt.format(value)


def format_grid(grid: SweepGrid, cells, n: int, seed: int, config: str) -> str:
    keys = [a.key for a in grid.axes]
    widths = [max(len(k), 8) for k in keys]
    head = " ".join(f"{k:>{w}}" for k, w in zip(keys, widths, strict=True))
    head += f" {'law':<12} {'fail':>7} {'rms|rho| p50':>13} {'rms|rho| p95':>13} {'settle p50':>11}"
    lines = [f"grid {config}: {len(cells)} cells of {n} engagements, seed {seed}", head, "-" * len(head)]
    for values, summaries in cells:
        cols = " ".join(f"{v!s:>{w}}" for v, w in zip(values, widths, strict=True))
        for name, s in summaries.items():
            settle = "never" if s["settle_time_s_p50"] is None else f"{s['settle_time_s_p50']:.4g} s"
            lines.append(f"{cols} {name:<12} {100 * s['failure_rate']:>6.1f}%"
                         f" {_cell(s['rho_rms_m_p50'], '{:.4g} m'):>13}"
                         f" {_cell(s['rho_rms_m_p95'], '{:.4g} m'):>13} {settle:>11}")
    return "\n".join(lines)


def write_grid_csv(path: Path, keys: list[str], cells) -> Path:
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        summary_keys = None
        for values, summaries in cells:
            for name, s in summaries.items():
                if summary_keys is None:
                    summary_keys = list(s)
                    writer.writerow([*keys, "law", *summary_keys])
                writer.writerow([*values, name, *("" if s[k] is None else s[k] for k in summary_keys)])
    return path


def plot_grid(out: Path, grid: SweepGrid, laws: list[str], cells) -> list[Path]:
    """One figure per metric of :data:`HEAT_MAPS`: a panel per law (rows) and third-axis value (columns).

    Within a panel the first axis runs down and the second across; every panel of a figure shares
    one colour scale, so panels compare at a glance.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axes = list(grid.axes)
    rows_axis = axes[0]
    cols_axis = axes[1] if len(axes) > 1 else None
    page_axis = axes[2] if len(axes) > 2 else None
    pages = page_axis.values if page_axis is not None else (None,)
    lookup = {values: summaries for values, summaries in cells}

    def value(law: str, metric: str, r, c, p) -> float:
        key = (r,) + ((c,) if cols_axis is not None else ()) + ((p,) if page_axis is not None else ())
        got = lookup[key][law][metric]
        return np.nan if got is None else float(got)

    paths = []
    for metric, title, fmt, least in HEAT_MAPS:
        n_cols = len(cols_axis.values) if cols_axis is not None else 1
        data = {(law, p): np.array([[value(law, metric, r, c, p) for c in
                                     (cols_axis.values if cols_axis is not None else (None,))]
                                    for r in rows_axis.values])
                for law in laws for p in pages}
        finite = np.concatenate([d[np.isfinite(d)] for d in data.values()] or [np.array([0.0])])
        vmax = max(least, float(np.max(finite)) if finite.size else least)
        fig, panels = plt.subplots(len(laws), len(pages), squeeze=False, layout="constrained",
                                   figsize=(1.2 + (0.9 * n_cols + 0.8) * len(pages),
                                            0.8 + (0.55 * len(rows_axis.values) + 0.9) * len(laws)))
        image = None
        for i, law in enumerate(laws):
            for j, p in enumerate(pages):
                ax = panels[i][j]
                d = data[(law, p)]
                image = ax.imshow(d, cmap="viridis", vmin=0.0, vmax=vmax, aspect="auto")
                for (r, c), v in np.ndenumerate(d):
                    text = "n/a" if not np.isfinite(v) else fmt.format(v)
                    ax.text(c, r, text, ha="center", va="center", fontsize=7,
                            color="white" if not np.isfinite(v) or v < 0.6 * vmax else "black")
                ax.set_yticks(range(len(rows_axis.values)), [str(v) for v in rows_axis.values], fontsize=7)
                if cols_axis is not None:
                    ax.set_xticks(range(n_cols), [str(v) for v in cols_axis.values], fontsize=7)
                    ax.set_xlabel(cols_axis.key, fontsize=7)
                else:
                    ax.set_xticks([])
                if j == 0:
                    ax.set_ylabel(rows_axis.key, fontsize=7)
                head = law if page_axis is None else f"{law}\n{page_axis.key} = {p}"
                ax.set_title(head, fontsize=7)
        fig.suptitle(f"{grid.name}: {title}", fontsize=9)
        fig.colorbar(image, ax=panels, shrink=0.8, label=title)
        paths.append(out / f"grid_{metric}.png")
        fig.savefig(paths[-1], dpi=120)
        plt.close(fig)
    return paths
