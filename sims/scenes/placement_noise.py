"""Object placement noise for Pick: the object's start moved on its receptacle, as start-state
variants of the subtask.

MS-HAB's ``target_randomization`` jitters a Pick object uniformly by +-0.1 m in x and y with a
random yaw at every reset. Here a jittered start is a start-state variant like Close's
articulation levels: each has its own G_r, spawn set and reference paths (built once, cached
under the variant's name), and every reset draws one of them. A variant is kept only where the
object still stands on its receptacle (the layout's own placement rule: its centre inside the
surface shrunk by 0.7 of its footprint radius) and clear of every other object there by the
layout's spacing (footprint radii + 3 cm).
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import numpy as np

from sims.scenes.layout import Layout, object_spec

PLACEMENT_NOISE = 0.1
"""m: MS-HAB's Pick jitter, uniform in +-this in x and y (the receptacle's frame)."""
SPACING = 0.03
"""m kept between two objects' footprints (the layout's own placement rule)."""
SAME_SURFACE_DZ = 0.2
"""m: objects whose centres lie this close in height share a surface."""
TRIES = 50
"""Draws per variant before it falls back to the layout's placement."""


@dataclass(frozen=True)
class Placement2D:
    """A Pick object's start relative to the layout's placement: ``dx, dy`` (m, in its
    receptacle fixture's frame, so that a drawer carries it along as it opens) and its yaw
    (rad, world)."""

    dx: float
    dy: float
    yaw: float

    @property
    def tag(self) -> str:
        """The variant's name in cache file names."""
        return f"at{self.dx:+.3f}{self.dy:+.3f}{self.yaw:+.2f}"


def placement_variants(
    layout: Layout,
    obj: str,
    others: list[tuple[str, np.ndarray]],
    n: int,
    noise: float = PLACEMENT_NOISE,
    key: str = "",
) -> list[Placement2D]:
    """``n`` starts of ``obj``: the layout's own placement first, then ``n - 1`` drawn
    (deterministically from the layout, ``obj`` and ``key``) with x, y uniform in +-``noise``
    around it and a uniform yaw, each on the receptacle and clear of ``others`` (name, world
    centre) on the same surface. A draw that finds no such spot in TRIES tries keeps the
    layout's position with the drawn yaw."""
    pl = layout.placement(obj)
    fix, rec = layout.receptacles()[pl.receptacle]
    o = object_spec(obj)
    local0 = fix.to_local(pl.position[:2])
    hx, hy = rec.half_extent[0] - 0.7 * o.radius_xy, rec.half_extent[1] - 0.7 * o.radius_xy
    z = float(pl.position[2])
    near = [  # on the same surface: about the same height
        (np.asarray(p[:2], dtype=np.float64), object_spec(name).radius_xy)
        for name, p in others
        if name != obj and abs(float(p[2]) - z) < SAME_SURFACE_DZ
    ]

    def fits(local: np.ndarray) -> bool:
        if abs(local[0] - rec.center[0]) > hx or abs(local[1] - rec.center[1]) > hy:
            return False
        w = fix.to_world(local)
        return all(float(np.hypot(*(w - p))) > o.radius_xy + r + SPACING for p, r in near)

    rng = np.random.default_rng([layout.index, zlib.crc32(f"{obj}/{key}".encode())])
    out = [Placement2D(0.0, 0.0, float(pl.yaw))]
    for _ in range(n - 1):
        yaw = float(rng.uniform(-math.pi, math.pi))
        d = np.zeros(2)
        for _ in range(TRIES):
            cand = rng.uniform(-noise, noise, 2)
            if fits(local0 + cand):
                d = cand
                break
        out.append(Placement2D(float(d[0]), float(d[1]), yaw))
    return out
