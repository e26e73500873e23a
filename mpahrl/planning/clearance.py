"""A 2-D clearance field of the scene: the horizontal distance from any floor point to the
nearest scene footprint, as a lower bound. With the robot's horizontal radius R at a fixed
arm configuration, ``clearance(x, y) > R`` proves the whole robot is free of the scene at
(x, y, any yaw); the base stage of the planner uses it to skip most Drake queries.
"""

from __future__ import annotations

import math

import numpy as np


class ClearanceField:
    """Lower bound on the xy distance to the scene's footprints, on a regular grid."""

    def __init__(self, footprints: list[np.ndarray], res: float = 0.02, pad: float = 1.0) -> None:
        from scipy.ndimage import distance_transform_edt
        from scipy.spatial import ConvexHull

        pts = np.concatenate(footprints) if footprints else np.zeros((1, 2))
        self.res = float(res)
        self.origin = pts.min(axis=0) - pad
        n = np.ceil((pts.max(axis=0) + pad - self.origin) / res).astype(int) + 1
        occ = np.zeros((int(n[0]), int(n[1])), dtype=bool)
        reach = res * math.sqrt(2) / 2  # a cell holding any footprint point has its centre this close
        for fp in footprints:
            try:
                hull = fp[ConvexHull(fp, qhull_options="QJ").vertices]
            except Exception:  # fewer than 3 distinct points: mark its bounding box
                hull = np.array([fp.min(0), [fp.max(0)[0], fp.min(0)[1]], fp.max(0), [fp.min(0)[0], fp.max(0)[1]]])
            lo = np.floor((hull.min(0) - reach - self.origin) / res).astype(int).clip(0, n - 1)
            hi = np.ceil((hull.max(0) + reach - self.origin) / res).astype(int).clip(0, n - 1)
            xs = self.origin[0] + res * np.arange(lo[0], hi[0] + 1)
            ys = self.origin[1] + res * np.arange(lo[1], hi[1] + 1)
            X, Y = np.meshgrid(xs, ys, indexing="ij")
            # signed distance to every edge line (outward positive); max <= reach: within the offset polygon
            e = np.roll(hull, -1, axis=0) - hull
            nrm = np.stack([e[:, 1], -e[:, 0]], 1)
            nrm /= np.linalg.norm(nrm, axis=1, keepdims=True) + 1e-12
            if _orientation(hull) < 0:  # clockwise: flip so normals point outward
                nrm = -nrm
            sd = (X[..., None] - hull[:, 0]) * nrm[:, 0] + (Y[..., None] - hull[:, 1]) * nrm[:, 1]
            occ[lo[0] : hi[0] + 1, lo[1] : hi[1] + 1] |= sd.max(axis=-1) <= reach
        self.shape = occ.shape
        self.origin_xy = (float(self.origin[0]), float(self.origin[1]))
        """``origin`` as Python floats, for the scalar lookups."""
        self.margin = res * math.sqrt(2)
        self.lookup_slack = res * math.sqrt(2) / 2
        """A nearest-cell lookup moves the point by up to this much."""
        self.dist = (distance_transform_edt(~occ, sampling=res) - self.margin).astype(np.float32)

    def blocked_layer(self, boxes: np.ndarray, radius: float) -> np.ndarray:
        """(nx, ny) True where a disc of ``radius`` anywhere in the cell surely meets one of the
        upright ``boxes`` (rows cx, cy, hx, hy, yaw): the cell centre's disc is shrunk by the
        distance to the cell's corners."""
        from mpahrl.scene.footprint import base_blocked_grid

        key = (radius, boxes.tobytes())
        cache = self.__dict__.setdefault("_blocked", {})
        if key not in cache:
            r = radius - self.res * math.sqrt(2) / 2
            cache[key] = (
                base_blocked_grid(self.origin, self.res, self.shape, boxes, r)
                if r > 0 and len(boxes)
                else np.zeros(self.shape, bool)
            )
        return cache[key]

    def lookup(self, layer: np.ndarray, x: float, y: float, default):
        """Value of ``layer`` at the cell holding (x, y) (scalar; ``default`` off the grid)."""
        i = int(round((x - self.origin_xy[0]) / self.res))
        j = int(round((y - self.origin_xy[1]) / self.res))
        if 0 <= i < self.shape[0] and 0 <= j < self.shape[1]:
            return layer[i, j]
        return default

    def box_connecting(self, passable: np.ndarray, a, b, margin: float) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) xy of the smallest box, the one around ``a`` and ``b`` grown by ``margin``
        and then by doubling margins, within which ``a``'s and ``b``'s cells are joined by
        ``passable`` cells ((nx, ny) bool, 8-connected); the whole grid when none is. A base
        stage bounded by the first box cannot go around a wall whose way round leaves it
        (a doorway 3 m to the side)."""
        from scipy.ndimage import label

        a, b = np.asarray(a, dtype=np.float64)[:2], np.asarray(b, dtype=np.float64)[:2]
        top = self.origin + self.res * (np.array(self.shape) - 1)
        ia, ib = (np.rint((p - self.origin) / self.res).astype(int) for p in (a, b))
        on_grid = all(((i >= 0) & (i < self.shape)).all() for i in (ia, ib))
        m = margin
        while on_grid:
            lo, hi = np.minimum(a, b) - m, np.maximum(a, b) + m
            i0 = np.floor((lo - self.origin) / self.res).astype(int).clip(0, np.array(self.shape) - 1)
            i1 = np.ceil((hi - self.origin) / self.res).astype(int).clip(0, np.array(self.shape) - 1)
            lab, _ = label(passable[i0[0] : i1[0] + 1, i0[1] : i1[1] + 1], structure=np.ones((3, 3)))
            la, lb = lab[tuple(ia - i0)], lab[tuple(ib - i0)]
            whole = (lo <= self.origin).all() and (hi >= top).all()
            if (la != 0 and la == lb) or whole:
                return lo, hi
            m *= 2
        return np.minimum(np.minimum(a, b) - margin, self.origin), np.maximum(np.maximum(a, b) + margin, top)

    def clearance(self, xy: np.ndarray) -> np.ndarray:
        """Lower bound (m) on the distance from (N, 2) points to the nearest footprint; points
        off the grid get 0 (unknown, never proven free)."""
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        ij = np.rint((xy - self.origin) / self.res).astype(np.int64)
        inside = (ij >= 0).all(1) & (ij[:, 0] < self.shape[0]) & (ij[:, 1] < self.shape[1])
        out = np.zeros(len(xy), dtype=np.float32)
        out[inside] = self.dist[ij[inside, 0], ij[inside, 1]]
        return out - self.lookup_slack


def _orientation(poly: np.ndarray) -> float:
    """Twice the signed area: positive for counter-clockwise vertex order."""
    x, y = poly[:, 0], poly[:, 1]
    return float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
