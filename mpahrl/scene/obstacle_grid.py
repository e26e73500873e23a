"""A 3-D voxel grid that bounds the distance from any point to the scene's obstacles from
above, for sound "proven in collision" prefilters.

Voxel centres that lie inside an obstacle geometry (exact point-in-shape tests on the Drake
twin's boxes, spheres, cylinders, capsules and convex hulls) are *obstacle points*. A Euclidean
distance transform gives, for every voxel centre c, the distance to the nearest obstacle point.
For a query point p snapped to its nearest centre c, ``|p - c| + edt(c)`` is the length of a
path from p to a point inside an obstacle, hence an upper bound on p's true distance to the
obstacles. A ball of radius r around p therefore certainly meets an obstacle when that bound
is below r. Shapes of other types are left out, which only weakens the bound's use, never its
soundness.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class ObstacleDistanceGrid:
    origin: np.ndarray  # (3,) centre of voxel (0, 0, 0)
    res: float
    edt: np.ndarray  # (nx, ny, nz) float32, distance (m) to the nearest obstacle point; inf where none
    boxes: "ObstacleBoxes | None" = None
    """The window's boxes, for exact distances near them where the voxel bound proves nothing
    (it misses contacts shallower than about a voxel, the most common ones: a forearm dipping
    into a table top); ``distance_upper_bound`` is the voxel bound alone."""

    @classmethod
    def from_twin(
        cls,
        twin,
        center_xy,
        half_xy: float,
        z_range: tuple[float, float] = (-0.05, 2.0),
        res: float = 0.025,
        exclude_bodies: tuple[str, ...] = (),
        robot_geometries=(),
    ) -> "ObstacleDistanceGrid":
        """Grid over ``center_xy`` +- ``half_xy`` and ``z_range`` of the twin's scene at its current
        state. ``exclude_bodies`` (e.g. the object to grasp) are left out, and so is every scene
        geometry that a collision filter exempts from any of ``robot_geometries``."""
        origin = np.array([center_xy[0] - half_xy, center_xy[1] - half_xy, z_range[0]], dtype=np.float64)
        n = np.array(
            [int(math.ceil(2 * half_xy / res)) + 1] * 2 + [int(math.ceil((z_range[1] - z_range[0]) / res)) + 1]
        )
        occ = _occupancy(twin, origin, res, np.zeros(3, int), n, exclude_bodies, robot_geometries)
        boxes = ObstacleBoxes.from_twin(twin, origin, origin + res * (n - 1), exclude_bodies, robot_geometries)
        return cls(origin, float(res), distance_to_obstacles(occ, res), boxes)

    def updated(
        self, twin, changed: np.ndarray, cap: float, exclude_bodies: tuple[str, ...] = (), robot_geometries=()
    ) -> "ObstacleDistanceGrid":
        """The grid for the twin's current state, where only geometry inside the spheres
        ``changed`` (K, 4: x, y, z, r; what moved, where it was and where it is) differs from
        the state this grid was built in; distances are capped at ``cap``.

        A capped distance depends only on the obstacles within ``cap``, so only voxels within
        ``cap`` of a changed sphere are recomputed (from the occupancy within ``2 cap``). A test
        "bound < r" with r <= cap gives the same answers on the capped grid as on a fresh one."""
        n = np.array(self.edt.shape)
        edt = np.minimum(self.edt, np.float32(cap))
        pad = int(math.ceil(cap / self.res)) + 1
        for x, y, z, r in np.asarray(changed, dtype=np.float64).reshape(-1, 4):
            lo = np.floor((np.array([x, y, z]) - r - self.origin) / self.res).astype(int) - pad
            hi = np.ceil((np.array([x, y, z]) + r - self.origin) / self.res).astype(int) + pad + 1
            w0, w1 = np.maximum(lo, 0), np.minimum(hi, n)  # recomputed voxels
            if np.any(w1 <= w0):
                continue
            c0, c1 = np.maximum(lo - pad, 0), np.minimum(hi + pad, n)  # their context
            occ = _occupancy(twin, self.origin, self.res, c0, c1, exclude_bodies, robot_geometries)
            local = distance_to_obstacles(occ, self.res)
            a, b = w0 - c0, w1 - c0
            edt[w0[0] : w1[0], w0[1] : w1[1], w0[2] : w1[2]] = np.minimum(
                local[a[0] : b[0], a[1] : b[1], a[2] : b[2]], np.float32(cap)
            )
        hi = self.origin + self.res * (n - 1)
        boxes = ObstacleBoxes.from_twin(twin, self.origin, hi, exclude_bodies, robot_geometries)
        return ObstacleDistanceGrid(self.origin.copy(), self.res, edt, boxes)

    def distance_upper_bound(self, points: np.ndarray) -> np.ndarray:
        """(N,) upper bounds on the distance from ``points`` (N, 3) to the obstacles (inf outside the grid)."""
        f = (points - self.origin) * (1.0 / self.res)
        idx = np.rint(f)
        snap = np.sqrt(np.einsum("ij,ij->i", f - idx, f - idx)) * self.res
        idx = idx.astype(np.int64)
        n = self.edt.shape
        ok = (
            (idx[:, 0] >= 0)
            & (idx[:, 0] < n[0])
            & (idx[:, 1] >= 0)
            & (idx[:, 1] < n[1])
            & (idx[:, 2] >= 0)
            & (idx[:, 2] < n[2])
        )
        flat = np.where(ok, (idx[:, 0] * n[1] + idx[:, 1]) * n[2] + idx[:, 2], 0)
        d = self.edt.reshape(-1)[flat].astype(np.float64) * (1.0 + 1e-6) + snap
        return np.where(ok, d, np.inf)


_EPS = 1e-9


def distance_to_obstacles(occ: np.ndarray, res: float) -> np.ndarray:
    """(nx, ny, nz) float32: the Euclidean distance (m) from every voxel centre to the nearest
    obstacle point (``occ`` True), inf where there is none. The ``edt`` package computes the
    same exact transform as scipy's ``distance_transform_edt`` about 7x faster on these grids
    (no feature transform), on one thread as every worker here runs."""
    if not occ.any():
        return np.full(occ.shape, np.inf, dtype=np.float32)
    import edt

    return edt.edt(~occ, anisotropy=(res, res, res), black_border=False, parallel=1).astype(np.float32, copy=False)


def _window_geometries(twin, lo, hi, exclude_bodies, robot_geometries):
    """(shape, R, t, aabb lo, aabb hi) of the twin's scene geometries (current state) whose world
    AABB meets the box [lo, hi], except ``exclude_bodies`` and those a collision filter exempts
    from any of ``robot_geometries``."""
    insp = twin.scene_graph.model_inspector()
    qo = twin.query_object()
    skip = {g for b in exclude_bodies for g in twin.entities[b].geometries}
    robot_geometries = list(robot_geometries)
    for g in twin.scene_geometries():
        if g in skip:
            continue
        X = qo.GetPoseInWorld(g)
        R, t = X.rotation().matrix(), X.translation()
        shape = insp.GetShape(g)
        a, b = _world_aabb(shape, R, t)
        if np.any(b < lo) or np.any(a > hi):  # outside the window: the cheap test first
            continue
        if any(insp.CollisionFiltered(g, r) for r in robot_geometries):
            continue
        yield shape, R, t, a, b


def _occupancy(twin, origin, res: float, i0, i1, exclude_bodies, robot_geometries) -> np.ndarray:
    """Obstacle points among the voxel centres [i0, i1) of the grid at ``origin`` / ``res``:
    the twin's scene geometries (current state) except ``exclude_bodies`` and those filtered
    against every one of ``robot_geometries``."""
    i0, i1 = np.asarray(i0, int), np.asarray(i1, int)
    occ = np.zeros(tuple(i1 - i0), dtype=bool)
    lo, hi = origin + res * i0, origin + res * (i1 - 1)
    for shape, R, t, a, b in _window_geometries(twin, lo, hi, exclude_bodies, robot_geometries):
        j0 = np.maximum(np.floor((a - origin) / res).astype(int), i0)
        j1 = np.minimum(np.ceil((b - origin) / res).astype(int) + 1, i1)
        if np.any(j1 <= j0):
            continue
        inside = _inside_fn(shape)
        if inside is None:
            continue
        axes = [origin[k] + res * np.arange(j0[k], j1[k]) for k in range(3)]
        P = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        local = (P - t) @ R  # world -> geometry frame
        a, b = j0 - i0, j1 - i0
        block = occ[a[0] : b[0], a[1] : b[1], a[2] : b[2]]
        block |= inside(local).reshape(block.shape)
    return occ


BOX_REACH = 0.16
"""m: ObstacleBoxes answers exactly within this distance of a box (beyond, inf: no bound);
more than any arm ball's radius (the torso's are 0.15 m)."""
BOX_CELL = 0.1
"""m: the cells of ObstacleBoxes' lookup table."""


@dataclass
class ObstacleBoxes:
    """The Box geometries of a window, for exact point-box distances: a lookup table of cells
    (BOX_CELL) lists the boxes within BOX_REACH of each cell, so a query costs a few boxes per
    point. ``distance`` is exact (0 inside) near a box and inf elsewhere: an upper bound on
    the distance to the obstacles, as ObstacleDistanceGrid's."""

    R: np.ndarray  # (B, 3, 3) box frames in the world
    t: np.ndarray  # (B, 3)
    half: np.ndarray  # (B, 3) half extents
    origin: np.ndarray  # (3,) corner of cell (0, 0, 0)
    table: np.ndarray  # (nx, ny, nz, L) box indices per cell, -1 padded

    @classmethod
    def from_twin(cls, twin, lo, hi, exclude_bodies=(), robot_geometries=()) -> "ObstacleBoxes":
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        rows = [
            (R, t, np.array([shape.width(), shape.depth(), shape.height()]) / 2, a, b)
            for shape, R, t, a, b in _window_geometries(twin, lo, hi, exclude_bodies, robot_geometries)
            if type(shape).__name__ == "Box"
        ]
        return cls.from_rows(rows, lo, hi)

    @classmethod
    def from_rows(cls, rows, lo, hi) -> "ObstacleBoxes":
        """The table over the window [lo, hi] for boxes given as (R, t, half extents, world
        AABB lo, AABB hi) rows."""
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        n = np.maximum(np.ceil((hi - lo) / BOX_CELL).astype(int), 1)
        cells, owner = [], []
        for k, (_, _, _, a, b) in enumerate(rows):
            j0 = np.clip(np.floor((a - BOX_REACH - lo) / BOX_CELL).astype(int), 0, n - 1)
            j1 = np.clip(np.floor((b + BOX_REACH - lo) / BOX_CELL).astype(int), 0, n - 1)
            ix = np.meshgrid(*(np.arange(j0[d], j1[d] + 1) for d in range(3)), indexing="ij")
            cells.append(np.ravel_multi_index([i.ravel() for i in ix], n))
            owner.append(np.full(cells[-1].size, k))
        cell = np.concatenate(cells) if cells else np.zeros(0, np.int64)
        box = np.concatenate(owner) if owner else np.zeros(0, np.int64)
        order = np.argsort(cell, kind="stable")  # per cell, boxes in ascending order
        cell, box = cell[order], box[order]
        first = np.searchsorted(cell, cell)  # each entry's rank within its cell
        rank = np.arange(cell.size) - first
        table = np.full((int(np.prod(n)), max(int(rank.max(initial=-1)) + 1, 1)), -1, dtype=np.int64)
        table[cell, rank] = box
        table = table.reshape(*n, -1)
        if not rows:
            return cls(np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros((0, 3)), lo, table)
        R, t, h = (np.stack([r[i] for r in rows]) for i in range(3))
        return cls(R, t, h, lo, table)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) distances (m) from ``points`` (N, 3) to the nearest box listed for their cell (0
        inside one): exact where some box lies within BOX_REACH, an upper bound elsewhere (inf
        where no box is listed, or outside the window)."""
        out = np.full(len(points), np.inf)
        if len(self.t) == 0 or len(points) == 0:
            return out
        n = np.array(self.table.shape[:3])
        c = np.floor((points - self.origin) / BOX_CELL).astype(np.int64)
        ok = np.all((c >= 0) & (c < n), axis=1)
        i = np.flatnonzero(ok)
        lists = self.table[c[i, 0], c[i, 1], c[i, 2]]  # (m, L)
        for j in range(lists.shape[1]):
            b = lists[:, j]
            has = np.flatnonzero(b >= 0)
            if has.size == 0:
                break  # lists are filled from the front
            k = b[has]
            local = np.einsum("mi,mij->mj", points[i[has]] - self.t[k], self.R[k])  # world -> box frame
            q = np.maximum(np.abs(local) - self.half[k], 0.0)
            d = np.sqrt(np.einsum("mi,mi->m", q, q))
            out[i[has]] = np.minimum(out[i[has]], d)
        return out


def _inside_fn(shape):
    """Strict point-in-shape test in the geometry frame, or None for shapes not handled."""
    name = type(shape).__name__
    if name == "Box":
        h = np.array([shape.width(), shape.depth(), shape.height()]) / 2 - _EPS
        return lambda P: np.all(np.abs(P) < h, axis=1)
    if name == "Sphere":
        r = shape.radius() - _EPS
        return lambda P: np.einsum("ij,ij->i", P, P) < r * r
    if name == "Cylinder":
        r, hl = shape.radius() - _EPS, shape.length() / 2 - _EPS
        return lambda P: (P[:, 0] ** 2 + P[:, 1] ** 2 < r * r) & (np.abs(P[:, 2]) < hl)
    if name == "Capsule":
        r, hl = shape.radius() - _EPS, shape.length() / 2

        def capsule(P):
            z = np.clip(P[:, 2], -hl, hl)
            return P[:, 0] ** 2 + P[:, 1] ** 2 + (P[:, 2] - z) ** 2 < r * r

        return capsule
    if name == "Convex":
        from scipy.spatial import ConvexHull

        hull = shape.GetConvexHull()
        V = np.array([hull.vertex(i) for i in range(hull.num_vertices())])
        try:
            eq = ConvexHull(V).equations  # n . x + d <= 0 inside, |n| = 1
        except Exception:  # degenerate (flat) hull: no interior points
            return None
        return lambda P: np.all(P @ eq[:, :3].T + eq[:, 3] < -_EPS, axis=1)
    return None


def _world_aabb(shape, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from mpahrl.scene.footprint import local_points

    W = local_points(shape) @ R.T + t
    return W.min(axis=0), W.max(axis=0)
