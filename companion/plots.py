"""Paper-style figures from result objects (three panels per case, like the paper's figures).

Panels: (a) trajectories of pursuer and target with the desired enclosing
curve around the target's final position; (b) range error rho(t) with the
lateral acceleration a_P(t); (c) look angle sigma_P(t) with the sliding
manifold S(t). Plotting reads result series only; it computes no guidance.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

__all__ = ["plot_engagement"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_engagement(series: Mapping[str, np.ndarray], out_dir: str | Path, name: str,
                    title: str | None = None, reference=None) -> list[Path]:
    """Write ``<name>_trajectory.png``, ``<name>_rho_aP.png``, ``<name>_sigma_S.png`` and
    ``<name>_target_frame.png`` (:mod:`companion.target_plot`).

    ``series`` needs ``t, pursuer_x, pursuer_y, target_x, target_y, r_d, rho,
    a_P, sigma`` and optionally ``S`` (and ``target_heading`` for a shape
    turning with the target's course). ``reference``: the enclosing shape; a
    circle of the recorded ``r_d`` when None. Returns the paths written.
    """
    plt = _pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = np.asarray(series["t"])
    title = title or name
    paths = []

    fig, ax = plt.subplots(figsize=(6, 5.5))
    ax.plot(series["pursuer_x"], series["pursuer_y"], lw=1.2, label="pursuer")
    ax.plot(series["target_x"], series["target_y"], lw=1.2, label="target")
    ax.plot(series["pursuer_x"][0], series["pursuer_y"][0], "o", color="C0", ms=5)
    ax.plot(series["target_x"][0], series["target_y"][0], "o", color="C1", ms=5)
    # The desired curve is r_d(t) about the target: draw it at the final instant.
    phi = np.linspace(0.0, 2.0 * np.pi, 361)
    r_end = float(series["r_d"][-1])
    cx, cy = r_end * np.cos(phi), r_end * np.sin(phi)
    if reference is not None and hasattr(reference, "profile"):
        cx, cy = reference.outline(float(t[-1]))
        if reference.frame == "course":
            c, s = np.cos(series["target_heading"][-1]), np.sin(series["target_heading"][-1])
            cx, cy = c * cx - s * cy, s * cx + c * cy
    ax.plot(series["target_x"][-1] + cx, series["target_y"][-1] + cy,
            "k--", lw=0.9, label=f"desired curve at t = {t[-1]:.0f} s")
    ax.plot(series["pursuer_x"][-1], series["pursuer_y"][-1], "s", color="C0", ms=5)
    ax.plot(series["target_x"][-1], series["target_y"][-1], "s", color="C1", ms=5)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (east) [m]")
    ax.set_ylabel("y (north) [m]")
    ax.set_title(f"{title}: trajectories (o start, \u25a1 end)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    paths.append(out / f"{name}_trajectory.png")
    fig.tight_layout()
    fig.savefig(paths[-1], dpi=130)
    plt.close(fig)

    fig, (ax1, ax_log, ax2) = plt.subplots(
        3, 1, figsize=(7, 7), sharex=True, gridspec_kw={"height_ratios": [2, 1.2, 2]})
    ax1.plot(t, series["rho"], lw=1.0)
    ax1.axhline(0.0, color="k", lw=0.6)
    ax1.set_ylabel(r"$\rho = r - r_d$ [m]")
    ax1.set_title(f"{title}: range error and lateral acceleration")
    ax1.grid(True, alpha=0.3)
    # Convergence "to near zero" is invisible on a linear axis once rho is below a centimetre.
    ax_log.semilogy(t, np.maximum(np.abs(series["rho"]), 1e-6), lw=0.8, color="C0")
    ax_log.set_ylabel(r"$|\rho|$ [m]")
    ax_log.grid(True, which="both", alpha=0.3)
    ax2.plot(t, series["a_P"], lw=1.0, color="C3")
    ax2.set_ylabel(r"$a_P$ [m/s$^2$]")
    ax2.set_xlabel("t [s]")
    ax2.grid(True, alpha=0.3)
    paths.append(out / f"{name}_rho_aP.png")
    fig.tight_layout()
    fig.savefig(paths[-1], dpi=130)
    plt.close(fig)

    has_s = "S" in series
    fig, axes = plt.subplots(2 if has_s else 1, 1, figsize=(7, 5.5 if has_s else 3.2), sharex=True)
    axes = np.atleast_1d(axes)
    axes[0].plot(t, series["sigma"], lw=1.0, color="C2")
    for level in (np.pi / 2, -np.pi / 2):
        axes[0].axhline(level, color="k", lw=0.6, ls=":")
    axes[0].set_ylabel(r"$\sigma_P$ [rad]")
    axes[0].set_title(f"{title}: look angle" + (" and sliding manifold" if has_s else ""))
    axes[0].grid(True, alpha=0.3)
    if has_s:
        axes[1].plot(t, series["S"], lw=1.0, color="C4")
        axes[1].set_ylabel("S [m/s]")
        axes[1].grid(True, alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    paths.append(out / f"{name}_sigma_S.png")
    fig.tight_layout()
    fig.savefig(paths[-1], dpi=130)
    plt.close(fig)
    from companion.target_plot import plot_target_frame

    paths.append(plot_target_frame(series, out, name, reference, title))
    return paths
