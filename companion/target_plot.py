"""The target-centred figure: the pursuer's path in the frame its enclosing shape is defined in.

In the inertial frame a moving target smears the enclosing curve along its
track; seen from the target, north-up or turning with its course as the shape
is defined, the path should lie on the drawn curve once the range error has
converged. It is the clearest view of a circle too. Plotting reads result
series only; it computes no guidance.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

__all__ = ["target_frame_path", "plot_target_frame"]


def target_frame_path(series: Mapping[str, np.ndarray], frame: str) -> tuple[np.ndarray, np.ndarray]:
    """Pursuer minus target (m), rotated into the shape's frame (x along the course for ``"course"``)."""
    dx = np.asarray(series["pursuer_x"], float) - np.asarray(series["target_x"], float)
    dy = np.asarray(series["pursuer_y"], float) - np.asarray(series["target_y"], float)
    if frame != "course":
        return dx, dy
    psi = np.asarray(series["target_heading"], float)
    c, s = np.cos(psi), np.sin(psi)
    return c * dx + s * dy, -s * dx + c * dy


def plot_target_frame(series: Mapping[str, np.ndarray], out_dir: str | Path, name: str, reference=None,
                      title: str | None = None) -> Path:
    """Write ``<name>_target_frame.png``; ``reference`` (a circle of the recorded r_d if None) is drawn."""
    from companion.plots import _pyplot

    plt = _pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = np.asarray(series["t"], float)
    frame = getattr(reference, "frame", "fixed")
    x, y = target_frame_path(series, frame)
    fig, ax = plt.subplots(figsize=(6, 5.5))
    half = t >= t[0] + 0.5 * (t[-1] - t[0])
    ax.plot(x, y, lw=0.8, color="C0", alpha=0.5, label="pursuer (first half)")
    ax.plot(np.where(half, x, np.nan), np.where(half, y, np.nan), lw=1.2, color="C0",
            label="pursuer (second half)")
    ax.plot(x[0], y[0], "o", color="C0", ms=5)
    ax.plot(x[-1], y[-1], "s", color="C0", ms=5)
    ax.plot(0.0, 0.0, "*", color="C1", ms=10, label="target")
    if reference is not None and hasattr(reference, "outline"):
        cx, cy = reference.outline(float(t[-1]))
        if frame == "course":
            ax.annotate("", xy=(0.25 * float(np.max(cx)), 0.0), xytext=(0.0, 0.0),
                        arrowprops={"arrowstyle": "->", "color": "C1"})
    else:
        phi = np.linspace(0.0, 2.0 * np.pi, 361)
        r_end = float(np.asarray(series["r_d"])[-1])
        cx, cy = r_end * np.cos(phi), r_end * np.sin(phi)
    ax.plot(cx, cy, "k--", lw=0.9, label=f"desired curve at t = {t[-1]:.0f} s")
    ax.set_aspect("equal", adjustable="datalim")
    if frame == "course":
        ax.set_xlabel("along the target's course [m]")
        ax.set_ylabel("left of the course [m]")
        where = "course-up"
    else:
        ax.set_xlabel("east of the target [m]")
        ax.set_ylabel("north of the target [m]")
        where = "north-up"
    ax.set_title(f"{title or name}: seen from the target, {where}", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=7, framealpha=0.7)
    path = out / f"{name}_target_frame.png"
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path
