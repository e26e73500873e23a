"""Pictures of region goals: top-down heatmap of the feasible-yaw fraction per cell, the target,
and the paper's 16 ring candidates marked feasible / infeasible."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from mpahrl import atomic_io
from mpahrl.region_goal.region import RegionGoal


def save_region_png(
    region: RegionGoal, path: Path | str, background: Callable | None = None, ring=None, title: str = ""
) -> None:
    """``background(ax)`` draws the scene map underneath; ``ring`` is a RingChoice or None."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = region.grid
    fig, ax = plt.subplots(figsize=(8, 6))
    if background is not None:
        background(ax)
    frac = region.yaw_fraction()
    x0, y0 = g.origin
    im = ax.imshow(
        np.ma.masked_equal(frac.T, 0),
        origin="lower",
        extent=(x0, x0 + 2 * g.half_size, y0, y0 + 2 * g.half_size),
        cmap="viridis",
        vmin=0,
        vmax=max(0.05, float(frac.max())),
        alpha=0.85,
        zorder=5,
    )
    fig.colorbar(im, ax=ax, label="fraction of feasible base yaws")
    t = region.target["position"]
    ax.plot(t[0], t[1], marker="*", ms=14, color="red", mec="k", zorder=7, label="target")
    if ring is not None:
        for c in ring.candidates:
            ax.plot(
                c.pose[0],
                c.pose[1],
                marker="o" if c.feasible else "x",
                ms=6,
                color="white" if c.feasible else "magenta",
                mec="k",
                zorder=8,
            )
        if ring.best is not None:
            ax.plot(ring.best.pose[0], ring.best.pose[1], marker="o", ms=10, mfc="none", mec="red", mew=2, zorder=9)
    ax.set_xlim(x0 - 0.2, x0 + 2 * g.half_size + 0.2)
    ax.set_ylim(y0 - 0.2, y0 + 2 * g.half_size + 0.2)
    ax.set_aspect("equal")
    ax.set_title(
        title or f"G_r of {region.target['name']} ({region.n_poses} poses); o/x: ring candidates feasible/infeasible",
        fontsize=9,
    )
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    atomic_io.save_figure(fig, path, dpi=110)
    plt.close(fig)
