"""Top-down map of a layout: walls, furniture footprints, receptacles, objects, articulations
and their swept areas, plus the navigable area of the base."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from sims.scenes.layout import GRID_RES, Layout, check_navigable, occupancy_grid


def draw_layout(ax, layout: Layout, navigable: bool = True, labels: bool = True) -> None:
    """Draw ``layout`` on a matplotlib axes (world metres)."""
    from matplotlib.patches import Circle, Rectangle, Wedge

    W, H = layout.size
    if navigable:
        occ = occupancy_grid(layout.walls, layout.fixtures)
        ax.imshow(
            np.where(occ.T, np.nan, 1.0), origin="lower", extent=(0, W, 0, H), cmap="Greens", vmin=0, vmax=4, alpha=0.6
        )
    for w in layout.walls:
        (cx, cy, _), (hx, hy, _) = w.center, w.half_size
        ax.add_patch(Rectangle((cx - hx, cy - hy), 2 * hx, 2 * hy, color="0.25"))
    for f in layout.fixtures:
        x0, y0, x1, y1 = f.footprint()
        face = {"chair": "0.7", "sofa": "#8a9bc2"}.get(f.category, "#c8a97e")
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, facecolor=face, edgecolor="0.3", lw=0.8))
        for r in f.receptacles:
            hx, hy = r.half_extent
            rx0, ry0, rx1, ry1 = f.world_rect(r.center[0] - hx, r.center[1] - hy, r.center[0] + hx, r.center[1] + hy)
            ax.add_patch(Rectangle((rx0, ry0), rx1 - rx0, ry1 - ry0, fill=False, ls="--", ec="tab:blue", lw=0.9))
            if labels:
                ax.text(
                    (rx0 + rx1) / 2, (ry0 + ry1) / 2, r.name, fontsize=5.5, ha="center", va="center", color="tab:blue"
                )
        for link in f.links:
            j = link.joint
            if j.type == "prismatic":  # swept volume: the link's footprint over its travel
                lo = np.min([np.subtract(p.center, p.half_size) for p in link.parts], axis=0)
                hi = np.max([np.add(p.center, p.half_size) for p in link.parts], axis=0)
                ext = np.array(j.axis) * j.upper
                corners = [f.world_rect(lo[0], lo[1], hi[0] + max(ext[0], 0), hi[1])]
                for cx0, cy0, cx1, cy1 in corners:
                    ax.add_patch(
                        Rectangle((cx0, cy0), cx1 - cx0, cy1 - cy0, fc="tab:orange", alpha=0.25, ec="tab:orange")
                    )
            else:  # revolute door: the wedge it sweeps about its hinge
                hinge = f.to_world(j.origin[:2])
                pts = np.array(
                    [
                        [p.center[0] + sx * p.half_size[0], p.center[1] + sy * p.half_size[1]]
                        for p in link.parts
                        for sx in (-1, 1)
                        for sy in (-1, 1)
                    ]
                )
                radius = float(np.max(np.linalg.norm(pts - np.array(j.origin[:2]), axis=1)))
                closed_dir = f.yaw + math.pi / 2  # the closed door runs from the hinge along local +y
                sign = -1.0 if j.axis[2] < 0 else 1.0
                a0, a1 = closed_dir, closed_dir + sign * j.upper
                ax.add_patch(
                    Wedge(
                        hinge,
                        radius,
                        math.degrees(min(a0, a1)),
                        math.degrees(max(a0, a1)),
                        fc="tab:red",
                        alpha=0.2,
                        ec="tab:red",
                    )
                )
        if f.handle is not None:
            hx, hy = f.to_world(f.handle.center[:2])
            ax.plot(hx, hy, marker="s", ms=3, color="k")
        if labels:
            cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
            ax.text(cx, cy - 0.15, f.name, fontsize=5.5, ha="center", va="top", color="0.15")
    specs = {o.name: o for o in layout.objects}
    for p in layout.placements:
        o = specs[p.object]
        ax.add_patch(Circle(p.position[:2], max(o.radius_xy, 0.03), color=o.color[:3], ec="k", lw=0.4))
        if labels:
            ax.text(p.position[0], p.position[1] + 0.07, p.object, fontsize=5, ha="center", color="darkred")
    ax.set_xlim(-0.2, W + 0.2)
    ax.set_ylim(-0.2, H + 0.2)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def save_layout_map(layout: Layout, path: Path | str, title: str | None = None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mpahrl import atomic_io

    nav = check_navigable(layout.walls, layout.fixtures)
    fig, ax = plt.subplots(figsize=(10, 7))
    draw_layout(ax, layout)
    for name, pos in nav.reachable.items():
        if pos is not None:
            ax.plot(*pos, marker="x", color="green", ms=5)
    ax.set_title(
        title
        or f"layout {layout.index} ({layout.split}); green: navigable base centres (r = grid {GRID_RES} m), x: approach poses"
    )
    fig.tight_layout()
    atomic_io.save_figure(fig, path, dpi=130)
    plt.close(fig)
    return Path(path)
