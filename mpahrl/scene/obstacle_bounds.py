"""Lower bounds on the distance from points to a scene's obstacles, for sound "proven free" tests.

The dual of :mod:`mpahrl.scene.obstacle_grid`'s upper bounds: a ball of radius r around p
misses every obstacle when the bound at p exceeds r. Boxes give exact distances (through
:class:`~mpahrl.scene.obstacle_grid.ObstacleBoxes`); spheres, cylinders and capsules exact
distances; convex hulls the largest signed distance to one of their face planes (exact off
their edges and vertices, below the truth near them). Every bound is capped at ``REACH``
(obstacles farther than that from a point are not listed for it), and points outside the
window get 0: nothing is proven there.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mpahrl.errors import ConfigurationError
from mpahrl.scene.obstacle_grid import BOX_CELL, BOX_REACH, ObstacleBoxes, _world_aabb

REACH = BOX_REACH
"""m: the largest distance a bound reports (a ball this large or larger is never proven free)."""


SPHERE, CYLINDER, CAPSULE, PLANES = range(4)
"""ShapeBound kinds (the compiled free proof reads the same codes)."""


@dataclass(frozen=True)
class ShapeBound:
    """Signed-distance lower bound of one non-box shape in its geometry frame: a sphere of
    radius ``r`` about ``center``, a cylinder or capsule of radius ``r`` and half length ``hl``
    along z, or the largest signed distance to the face planes ``planes`` (E, 4), n . x + d."""

    kind: int
    r: float = 0.0
    hl: float = 0.0
    center: tuple = (0.0, 0.0, 0.0)
    planes: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))

    def __call__(self, L: np.ndarray) -> np.ndarray:
        """(N, 3) points in the geometry frame -> (N,) lower bounds."""
        if self.kind == SPHERE:
            return np.linalg.norm(L - np.asarray(self.center), axis=1) - self.r
        if self.kind == CYLINDER:
            a, b = np.hypot(L[:, 0], L[:, 1]) - self.r, np.abs(L[:, 2]) - self.hl
            return np.where((a > 0) & (b > 0), np.hypot(a, b), np.maximum(a, b))
        if self.kind == CAPSULE:
            return np.linalg.norm(L - np.c_[0 * L[:, :2], np.clip(L[:, 2], -self.hl, self.hl)], axis=1) - self.r
        return (L @ self.planes[:, :3].T + self.planes[:, 3]).max(axis=1)


def _shape_bound(shape) -> ShapeBound:
    """The lower bound of a non-box Drake shape."""
    name = type(shape).__name__
    if name == "Sphere":
        return ShapeBound(SPHERE, r=shape.radius())
    if name == "Cylinder":
        return ShapeBound(CYLINDER, r=shape.radius(), hl=shape.length() / 2)
    if name == "Capsule":
        return ShapeBound(CAPSULE, r=shape.radius(), hl=shape.length() / 2)
    if name in ("Convex", "Mesh"):
        from scipy.spatial import ConvexHull, QhullError

        hull = shape.GetConvexHull()
        V = np.array([hull.vertex(i) for i in range(hull.num_vertices())])
        try:
            return ShapeBound(PLANES, planes=ConvexHull(V).equations)  # n . x + d <= 0 inside, |n| = 1
        except QhullError:  # flat: its bounding sphere
            c = 0.5 * (V.min(axis=0) + V.max(axis=0))
            return ShapeBound(SPHERE, r=float(np.linalg.norm(V - c, axis=1).max()), center=tuple(map(float, c)))
    raise ConfigurationError(
        f"no distance lower bound for a Drake {name}; add it to obstacle_bounds._shape_bound "
        "(leaving an obstacle out would make a 'proven free' test unsound)"
    )


@dataclass
class ObstacleLowerBound:
    """Lower bounds on the distance to a fixed set of scene geometries (current state) for
    points inside the box [lo, hi]."""

    lo: np.ndarray
    hi: np.ndarray
    boxes: ObstacleBoxes
    others: list  # (R, t, ShapeBound) of the non-box geometries
    member: np.ndarray  # (nx, ny, nz, M) bool: other geometry m lies within REACH of the cell
    cell_origin: np.ndarray

    @classmethod
    def from_twin(cls, twin, geometries, lo, hi, placed: dict | None = None) -> "ObstacleLowerBound":
        """Bounds for the scene geometries ``geometries`` (ids) of the twin in its current state.
        ``placed``: a cache of [shape, R, t, world AABB lo, hi, shape bound or None] per geometry
        in this state, shared by the bounds of several geometry sets (filled here)."""
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        glo, ghi = lo - REACH, hi + REACH  # every geometry within REACH of the window
        insp, qo = twin.scene_graph.model_inspector(), twin.query_object()
        placed = {} if placed is None else placed
        box_rows, others, aabbs = [], [], []
        for g in geometries:
            if g not in placed:
                X = qo.GetPoseInWorld(g)
                R, t = X.rotation().matrix(), X.translation()
                shape = insp.GetShape(g)
                placed[g] = [shape, R, t, *_world_aabb(shape, R, t), None]
            shape, R, t, a, b, bound = placed[g]
            if np.any(b < glo) or np.any(a > ghi):
                continue
            if type(shape).__name__ == "Box":
                box_rows.append((R, t, np.array([shape.width(), shape.depth(), shape.height()]) / 2, a, b))
            else:
                if bound is None:
                    bound = placed[g][5] = _shape_bound(shape)
                others.append((R, t, bound))
                aabbs.append((a, b))
        boxes = ObstacleBoxes.from_rows(box_rows, glo, ghi)
        n = np.maximum(np.ceil((ghi - glo) / BOX_CELL).astype(int), 1)
        member = np.zeros((*n, max(len(others), 1)), dtype=bool)
        for k, (a, b) in enumerate(aabbs):
            j0 = np.clip(np.floor((a - REACH - glo) / BOX_CELL).astype(int), 0, n - 1)
            j1 = np.clip(np.floor((b + REACH - glo) / BOX_CELL).astype(int), 0, n - 1)
            member[j0[0] : j1[0] + 1, j0[1] : j1[1] + 1, j0[2] : j1[2] + 1, k] = True
        return cls(lo, hi, boxes, others, member, glo)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) lower bounds on the distance (m) from ``points`` (N, 3) to the geometries, at
        most REACH; 0 outside the window and inside an obstacle."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.minimum(self.boxes.distance(points), REACH)
        inside = np.all((points >= self.lo) & (points <= self.hi), axis=1)
        if self.others:
            c = np.floor((points - self.cell_origin) / BOX_CELL).astype(np.int64)
            c = np.clip(c, 0, np.array(self.member.shape[:3]) - 1)  # outside: 0 below in any case
            listed = self.member[c[:, 0], c[:, 1], c[:, 2]]  # (N, M)
            for k, (R, t, bound) in enumerate(self.others):
                i = np.flatnonzero(listed[:, k])
                if i.size:
                    out[i] = np.minimum(out[i], bound((points[i] - t) @ R))
        return np.where(inside, np.maximum(out, 0.0), 0.0)
