"""Figures of the engagement's entry: a_P and sigma_P over its first 20 s, before and after the entry phase.

    python benchmarks/entry_figure.py --before DIR --after DIR [--out docs/figures]

Each DIR is the output folder of ``enclose demo --profile arducopter --out DIR`` (or of ``enclose run
--record``): the companion's CSV of guidance internals (``companion.csv`` or ``guidance.csv``) is read,
time is counted from its first guidance step, and ``entry_before.png`` and ``entry_after.png`` are
written with one style and one pair of axes limits so that they compare at a glance. The number of
saturated reversals in the window (:func:`companion.metrics.saturated_reversals`) is printed and shown
in each title.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from companion.metrics import ENTRY_WINDOW_S, saturated_reversals  # noqa: E402
from companion.observers import by_symbol  # noqa: E402
from companion.plots import _pyplot  # noqa: E402


def read_series(folder: Path) -> dict[str, np.ndarray]:
    """The companion's guidance series of a run folder, time from the first step, first 20 s only."""
    for name in ("companion.csv", "guidance.csv"):
        path = folder / name
        if path.exists():
            break
    else:
        raise SystemExit(f"{folder}: no companion.csv or guidance.csv")
    with path.open(newline="") as fh:
        rows = [by_symbol(r) for r in csv.DictReader(fh)]  # older records have the bare names already
    if len(rows) < 2:
        raise SystemExit(f"{path}: fewer than two guidance steps")
    keys = ("t", "a_P", "sigma", "saturated", "range")
    series = {k: np.array([float(r[k]) for r in rows]) for k in keys}
    series["entry"] = np.array([float(r.get("entry", 0) or 0) for r in rows])
    series["t"] = series["t"] - series["t"][0]
    keep = series["t"] < ENTRY_WINDOW_S
    return {k: v[keep] for k, v in series.items()}


def plot(series: dict[str, np.ndarray], path: Path, title: str, a_lim: float) -> int:
    plt = _pyplot()
    t, a_p, sigma = series["t"], series["a_P"], series["sigma"]
    sat = series["saturated"] > 0.5
    reversals = saturated_reversals(t, a_p, sat)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
    entry = series["entry"] > 0.5
    for ax in (ax1, ax2):
        if entry.any():
            # Shade the steps the entry phase (or its hand-over blend) commanded.
            ax.fill_between(t, 0, 1, where=entry, transform=ax.get_xaxis_transform(), color="C1",
                            alpha=0.15, lw=0, label="entry phase")
        ax.grid(True, alpha=0.3)
    ax1.step(t, a_p, where="post", lw=0.9, color="C3", label=r"$a_P$ (held)")
    ax1.plot(t[sat], a_p[sat], ".", ms=3, color="k", label="saturated")
    ax1.set_ylim(-1.15 * a_lim, 1.15 * a_lim)
    ax1.set_ylabel(r"$a_P$ [m/s$^2$]")
    ax1.set_title(f"{title}: {reversals} saturated reversals", fontsize=11)
    ax1.legend(loc="upper right", fontsize=8)
    ax2.plot(t, sigma, lw=1.0, color="C2")
    ax2.axhline(0.0, color="k", lw=0.6)
    ax2.set_ylim(-np.pi, np.pi)
    ax2.set_ylabel(r"$\sigma_P$ [rad]")
    ax2.set_xlabel("t since the first guidance step [s]")
    ax2.set_xlim(0.0, ENTRY_WINDOW_S)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return reversals


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--before", type=Path, required=True, help="demo folder of the law without entry phase")
    ap.add_argument("--after", type=Path, required=True, help="demo folder of the law with it")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "figures")
    args = ap.parse_args()
    before, after = read_series(args.before), read_series(args.after)
    a_lim = float(max(np.max(np.abs(before["a_P"])), np.max(np.abs(after["a_P"]))))
    for name, series, title in (("entry_before", before, "without the entry phase"),
                                ("entry_after", after, "with the entry phase")):
        path = args.out / f"{name}.png"
        n = plot(series, path, f"fake ArduCopter, {title}", a_lim)
        print(f"wrote {path}: {n} saturated reversals in the first {ENTRY_WINDOW_S:g} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
