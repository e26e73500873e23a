"""Pictures of a reference path: the base path top-down over a scene map, and every planning
joint over arc length."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from mpahrl import atomic_io
from mpahrl.planning.reference_path import ReferencePath
from mpahrl.robot.fetch_spec import PLANNING_JOINTS


def save_path_png(
    path: ReferencePath, out: Path | str, background: Callable | None = None, region=None, title: str = ""
) -> None:
    """``background(ax)`` draws the scene map; ``region`` (a RegionGoal) is shaded under the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dense = path.densify(0.05)
    q, s = dense.planning_q, dense.arc_length
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(14, 6), gridspec_kw={"width_ratios": [1.1, 1]})
    if background is not None:
        background(ax)
    if region is not None and not region.empty:
        g = region.grid
        x0, y0 = g.origin
        frac = region.yaw_fraction()
        ax.imshow(
            np.ma.masked_equal(frac.T, 0),
            origin="lower",
            extent=(x0, x0 + 2 * g.half_size, y0, y0 + 2 * g.half_size),
            cmap="viridis",
            alpha=0.6,
            zorder=4,
        )
    ax.plot(q[:, 0], q[:, 1], "-", color="crimson", lw=2, zorder=6, label="base path")
    for k, (label, m) in enumerate((("start", "o"), ("goal", "s"))):
        p = q[0] if k == 0 else q[-1]
        ax.plot(p[0], p[1], marker=m, ms=9, color="crimson", mec="k", zorder=7, label=label)
        ax.arrow(p[0], p[1], 0.35 * np.cos(p[2]), 0.35 * np.sin(p[2]), width=0.02, color="k", zorder=8)
    lo, hi = q[:, :2].min(0) - 1.5, q[:, :2].max(0) + 1.5
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(title or "reference path (top-down)", fontsize=9)
    for j, name in enumerate(PLANNING_JOINTS):
        bx.plot(s, q[:, j], label=name.replace("_joint", ""))
    bx.set_xlabel("arc length s (planning metric: m + rad)")
    bx.set_ylabel("joint value (m or rad)")
    bx.legend(fontsize=7, ncol=2)
    bx.grid(alpha=0.3)
    bx.set_title(f"joints over arc length; L_path = {path.length:.2f}, {len(path.waypoints)} waypoints", fontsize=9)
    fig.tight_layout()
    atomic_io.save_figure(fig, out, dpi=100)
    plt.close(fig)


def save_path_html(twin, meshcat, path: ReferencePath, out: Path | str, seconds: float = 6.0, fps: int = 30) -> None:
    """A self-contained HTML page (Meshcat's static export) of the robot moving along ``path``
    in the scene; ``twin`` must have been built with ``meshcat``."""
    from pydrake.math import RigidTransform

    dense = path.densify(max(path.length / (seconds * fps), 1e-3))
    xy = dense.planning_q[:, :2]
    c = (xy.min(0) + xy.max(0)) / 2
    span = float(np.max(xy.max(0) - xy.min(0))) + 2.0
    meshcat.SetProperty("/Grid", "visible", False)
    # the static page keeps scene-tree properties only: place the default camera through them
    # (three.js is y-up: world (x, y, z) -> (x, z, -y); the camera looks at its parent's origin)
    meshcat.SetTransform("/Cameras/default", RigidTransform([float(c[0]), float(c[1]), 0.6]))
    meshcat.SetProperty("/Cameras/default/rotated/<object>", "position", [-0.5 * span, 0.9 * span, 0.7 * span])
    meshcat.StartRecording(frames_per_second=fps, set_visualizations_while_recording=False)
    for i, q in enumerate(dense.waypoints):
        twin.set_robot_q(q, validate=False)
        twin.publish(time=i / fps)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    with atomic_io.atomic_path(out) as tmp:
        Path(tmp).write_text(meshcat.StaticHtml())
