"""Top-down (xy) footprints of the Drake twin's geometry, for conservative 2-D prefilters.

Every shape is reduced to points whose xy convex hull contains the shape's projection onto
the floor (boxes: corners; cylinders and spheres: a circumscribed 16-gon; convex hulls and
meshes: their hull vertices). Projecting drops height, so a footprint can only be larger than
what the shape blocks at any one height: "far from every footprint" proves "collision-free".
"""

from __future__ import annotations

import math

import weakref

import numpy as np

BASE_SLICE_Z = 0.2
BASE_INSCRIBED_RADIUS = 0.25
"""A disc of this radius lies inside the Fetch base hull's cross-section at BASE_SLICE_Z
(tested against drake_models): if it meets an obstacle there, the base collides at any yaw."""


def base_blocked(xy: np.ndarray, boxes: np.ndarray, radius: float = BASE_INSCRIBED_RADIUS) -> np.ndarray:
    """True where a disc of ``radius`` at ``xy`` (N, 2) overlaps one of the upright ``boxes``
    (rows of ``DrakeSceneTwin.upright_box_slices``)."""
    out = np.zeros(len(xy), dtype=bool)
    for cx, cy, hx, hy, yaw in boxes:
        c, s = math.cos(yaw), math.sin(yaw)
        dx, dy = xy[:, 0] - cx, xy[:, 1] - cy
        lx, ly = np.abs(c * dx + s * dy) - hx, np.abs(-s * dx + c * dy) - hy
        d = np.hypot(np.maximum(lx, 0), np.maximum(ly, 0)) + np.minimum(np.maximum(lx, ly), 0)
        out |= d < radius
    return out


def base_blocked_runs(xy: np.ndarray, boxes: np.ndarray, radius: float = BASE_INSCRIBED_RADIUS) -> np.ndarray:
    """``base_blocked`` once per run of equal consecutive points of ``xy`` (N, 2) (a pose grid
    in C order repeats each cell's xy for every yaw): the same values."""
    xy = np.asarray(xy, dtype=np.float64)
    if len(xy) == 0:
        return np.zeros(0, dtype=bool)
    start = np.flatnonzero(np.r_[True, np.any(xy[1:] != xy[:-1], axis=1)])
    runs = np.diff(np.r_[start, len(xy)])
    return np.repeat(base_blocked(xy[start], boxes, radius), runs)


def base_blocked_grid(origin, res: float, shape, boxes: np.ndarray, radius: float) -> np.ndarray:
    """``base_blocked`` at the centres ``origin + res * (i, j)`` of a (nx, ny) grid: the same
    values, each box tested only on the cells of its bounding rectangle grown by ``radius``
    (farther cells are farther than ``radius`` from it), not on the whole floor."""
    nx, ny = int(shape[0]), int(shape[1])
    out = np.zeros((nx, ny), dtype=bool)
    ox, oy = float(origin[0]), float(origin[1])
    for box in np.asarray(boxes, dtype=np.float64).reshape(-1, 5):
        cx, cy, hx, hy, yaw = box
        c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
        ex, ey = c * hx + s * hy + radius, s * hx + c * hy + radius
        i0, i1 = (
            max(int(math.floor((cx - ex - ox) / res)) - 1, 0),
            min(int(math.ceil((cx + ex - ox) / res)) + 1, nx - 1),
        )
        j0, j1 = (
            max(int(math.floor((cy - ey - oy) / res)) - 1, 0),
            min(int(math.ceil((cy + ey - oy) / res)) + 1, ny - 1),
        )
        if i0 > i1 or j0 > j1:
            continue
        X, Y = np.meshgrid(ox + res * np.arange(i0, i1 + 1), oy + res * np.arange(j0, j1 + 1), indexing="ij")
        sub = base_blocked(np.stack([X.ravel(), Y.ravel()], 1), box[None], radius)
        out[i0 : i1 + 1, j0 : j1 + 1] |= sub.reshape(X.shape)
    return out


_N_GON = 16
_GON = np.stack([np.cos(np.arange(_N_GON) * 2 * math.pi / _N_GON), np.sin(np.arange(_N_GON) * 2 * math.pi / _N_GON)], 1)
_GON_SCALE = 1.0 / math.cos(math.pi / _N_GON)  # circumscribed polygon of the unit circle


def local_points(shape) -> np.ndarray:
    """(n, 3) points in the geometry frame whose hull contains the shape."""
    name = type(shape).__name__
    if name == "Box":
        h = np.array([shape.width(), shape.depth(), shape.height()]) / 2
        return np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    if name in ("Cylinder", "Capsule"):
        r, hl = shape.radius() * _GON_SCALE, shape.length() / 2 + (shape.radius() if name == "Capsule" else 0.0)
        ring = np.concatenate([_GON * r, np.zeros((_N_GON, 1))], 1)
        return np.concatenate([ring + [0, 0, -hl], ring + [0, 0, hl]])
    if name == "Sphere":
        r = shape.radius() * _GON_SCALE
        pts = []
        for ax in range(3):  # a circumscribed 16-gon prism around each axis contains the ball
            ring = np.insert(_GON * r, ax, 0.0, axis=1)
            e = np.zeros(3)
            e[ax] = r
            pts += [ring + e, ring - e]
        return np.concatenate(pts)
    if name == "Ellipsoid":
        a = np.array([shape.a(), shape.b(), shape.c()])
        return np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * a
    if name in ("Convex", "Mesh"):
        hull = shape.GetConvexHull()
        return np.array([hull.vertex(i) for i in range(hull.num_vertices())])
    raise NotImplementedError(f"no footprint for Drake shape {name}")


_LOCAL_POINTS: "weakref.WeakKeyDictionary[object, dict]" = weakref.WeakKeyDictionary()


class FootprintSet:
    """Footprint points of a set of geometries, re-posed from the twin's current state."""

    def __init__(self, twin, geometry_ids) -> None:
        insp = twin.scene_graph.model_inspector()
        self.twin = twin
        self.ids = list(geometry_ids)
        cache = _LOCAL_POINTS.setdefault(twin, {})  # a shape's points in its frame never change
        for g in self.ids:
            if g not in cache:
                cache[g] = local_points(insp.GetShape(g))
        self.local = [cache[g] for g in self.ids]

    def world_points(self) -> list[np.ndarray]:
        """World (n, 3) points per geometry at the twin's current state."""
        qo = self.twin.query_object()
        out = []
        for g, p in zip(self.ids, self.local):
            X = qo.GetPoseInWorld(g)
            out.append(p @ X.rotation().matrix().T + X.translation())
        return out


def scene_footprints(twin, min_top: float = 0.005, exclude: tuple[str, ...] = ()) -> list[np.ndarray]:
    """xy points (n, 2) per scene geometry whose top is above ``min_top`` (the floor is left out:
    the robot stands on it); bodies in ``exclude`` (e.g. an object about to be carried) too."""
    skip = {g for n in exclude for g in twin.entities[n].geometries}
    ids = [g for g in twin.scene_geometries() if g not in skip]
    return [p[:, :2] for p in FootprintSet(twin, ids).world_points() if p[:, 2].max() > min_top]


def robot_xy_radius(twin) -> float:
    """Largest horizontal distance of the robot's (and held object's) collision geometry from
    the base_link origin at the current configuration."""
    X = twin.plant.EvalBodyPoseInWorld(twin.plant_context, twin.plant.GetBodyByName("base_link", twin.robot))
    c = X.translation()[:2]
    pts = np.concatenate([p[:, :2] for p in FootprintSet(twin, twin.robot_geometries()).world_points()])
    return float(np.max(np.linalg.norm(pts - c, axis=1)))


def robot_discs(twin) -> np.ndarray:
    """(K, 3) discs (cx, cy, r) in the base frame, one per robot (and held-object) collision
    geometry at the current configuration, each containing that geometry's xy projection (a
    disc holding every hull vertex holds the hull). Discs inside another are dropped."""
    X = twin.plant.EvalBodyPoseInWorld(twin.plant_context, twin.plant.GetBodyByName("base_link", twin.robot))
    R, c = X.rotation().matrix()[:2, :2], X.translation()[:2]
    discs = []
    for p in FootprintSet(twin, twin.robot_geometries()).world_points():
        xy = (p[:, :2] - c) @ R  # world -> base frame
        m = (xy.min(0) + xy.max(0)) / 2
        discs.append((m[0], m[1], float(np.max(np.linalg.norm(xy - m, axis=1)))))
    d = np.asarray(discs)
    keep = [
        i
        for i in range(len(d))
        if not any(
            j != i and np.hypot(*(d[i, :2] - d[j, :2])) + d[i, 2] <= d[j, 2] + 1e-12 and (d[j, 2] > d[i, 2] or j < i)
            for j in range(len(d))
        )
    ]
    return d[keep]
