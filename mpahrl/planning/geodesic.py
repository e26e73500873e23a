"""Geodesic distance over the navigable floor: shortest 8-connected grid paths from a goal set,
around the scene's footprints (so a goal behind a wall is far, not near).

Cells where a base disc of ``radius`` does not fit still get a finite distance, at ``penalty``
times the length travelled through them, so that a robot touching furniture is not at an
infinite distance and the field has no plateau there.
"""

from __future__ import annotations

import math

import numpy as np


def grid_graph(cost: np.ndarray, passable: np.ndarray, shape: tuple[int, int], cell: float):
    """Sparse (CSR) 8-connected graph of a ``shape`` grid of ``cell``-m cells, nodes numbered
    row-major: an edge joins neighbouring passable cells, weighted by its length times the mean
    ``cost`` (per metre, flat) of its two cells."""
    from scipy.sparse import coo_matrix

    nx, ny = shape
    idx = np.arange(nx * ny).reshape(nx, ny)
    rows, cols, w = [], [], []
    for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
        a = idx[: nx - di, max(0, -dj) : ny - max(0, dj)].ravel()
        b = idx[di:, max(0, dj) : ny - max(0, -dj)].ravel()
        ok = passable[a] & passable[b]
        a, b = a[ok], b[ok]
        e = 0.5 * (cost[a] + cost[b]) * cell * math.hypot(di, dj)
        rows += [a, b]
        cols += [b, a]
        w += [e, e]
    return coo_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))), shape=(nx * ny,) * 2).tocsr()


class GeodesicField:
    """Distance (m) from every floor cell to the nearest goal cell; ``distance`` looks it up."""

    def __init__(
        self, clearance, radius: float, goals_xy: np.ndarray, res: float = 0.05, penalty: float = 10.0
    ) -> None:
        from scipy.sparse.csgraph import dijkstra

        step = max(1, int(round(res / clearance.res)))
        free_fine = clearance.dist >= radius
        nx, ny = clearance.shape[0] // step, clearance.shape[1] // step
        free = free_fine[: nx * step, : ny * step].reshape(nx, step, ny, step).all(axis=(1, 3))
        self.res, self.origin, self.shape = (
            clearance.res * step,
            clearance.origin + (step - 1) * clearance.res / 2,
            (nx, ny),
        )
        cost = np.where(free, 1.0, penalty).ravel()
        idx = np.arange(nx * ny).reshape(nx, ny)
        graph = grid_graph(cost, np.ones(nx * ny, dtype=bool), (nx, ny), self.res)
        ij = self._cells(np.asarray(goals_xy, dtype=np.float64).reshape(-1, 2))
        sources = np.unique(idx[ij[:, 0], ij[:, 1]])
        self.grid = dijkstra(graph, indices=sources, min_only=True).reshape(nx, ny).astype(np.float32)
        self._torch: dict = {}

    def _cells(self, xy):
        ij = np.rint((xy - self.origin) / self.res).astype(np.int64)
        return np.stack([ij[:, 0].clip(0, self.shape[0] - 1), ij[:, 1].clip(0, self.shape[1] - 1)], axis=1)

    def distance(self, xy):
        """(N,) geodesic distance of (N, 2) points (numpy or torch); off the grid, the nearest
        edge cell's distance plus the distance to it."""
        if isinstance(xy, np.ndarray):
            ij = self._cells(xy)
            near = self.origin + ij * self.res
            return self.grid[ij[:, 0], ij[:, 1]] + np.linalg.norm(xy - near, axis=1) * (self._off(xy))
        import torch

        key = str(xy.device)
        if key not in self._torch:
            self._torch[key] = (
                torch.as_tensor(self.grid, device=xy.device),
                torch.as_tensor(self.origin, dtype=xy.dtype, device=xy.device),
            )
        grid, origin = self._torch[key]
        ij = torch.round((xy - origin) / self.res).long()
        i = ij[:, 0].clamp(0, self.shape[0] - 1)
        j = ij[:, 1].clamp(0, self.shape[1] - 1)
        near = origin + torch.stack([i, j], dim=1).to(xy.dtype) * self.res
        off = (ij[:, 0] != i) | (ij[:, 1] != j)
        return grid[i, j] + torch.linalg.norm(xy - near, dim=1) * off.to(xy.dtype)

    def _off(self, xy):
        ij = np.rint((xy - self.origin) / self.res).astype(np.int64)
        return ((ij[:, 0] < 0) | (ij[:, 0] >= self.shape[0]) | (ij[:, 1] < 0) | (ij[:, 1] >= self.shape[1])).astype(
            np.float64
        )


def floor_distances(clearance, radius: float, start_xy, points, res: float = 0.05, snap: float = 0.3) -> np.ndarray:
    """(N,) length (m) of the shortest 8-connected way from ``start_xy`` to each of ``points``
    (N, 2) over the cells of ``res`` where a disc of ``radius`` fits (clearance field), inf
    where none joins them. Unlike GeodesicField nothing is passable at a penalty: a way is
    free floor or none. A point (or the start) off free floor is moved to the nearest free
    cell within ``snap`` (that distance added); nan when the start has none."""
    from scipy.ndimage import distance_transform_edt
    from scipy.sparse.csgraph import dijkstra

    step = max(1, int(round(res / clearance.res)))
    nx, ny = clearance.shape[0] // step, clearance.shape[1] // step
    fine = clearance.dist[: nx * step, : ny * step] >= radius
    free = fine.reshape(nx, step, ny, step).all(axis=(1, 3))
    cell = clearance.res * step
    origin = np.asarray(clearance.origin, dtype=np.float64) + (step - 1) * clearance.res / 2
    pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
    if not free.any():
        return np.full(len(pts), np.nan)
    _, (ni, nj) = distance_transform_edt(~free, return_indices=True)

    def snapped(xy):
        ij = np.rint((xy - origin) / cell).astype(np.int64)
        ij[:, 0] = ij[:, 0].clip(0, nx - 1)
        ij[:, 1] = ij[:, 1].clip(0, ny - 1)
        fi, fj = ni[ij[:, 0], ij[:, 1]], nj[ij[:, 0], ij[:, 1]]
        gap = np.linalg.norm(xy - (origin + np.stack([fi, fj], axis=1) * cell), axis=1)
        return fi * ny + fj, gap

    (s,), (s_gap,) = snapped(np.asarray(start_xy, dtype=np.float64).reshape(1, 2))
    if s_gap > snap:
        return np.full(len(pts), np.nan)
    graph = grid_graph(np.ones(nx * ny), free.ravel(), (nx, ny), cell)
    dist = dijkstra(graph, indices=int(s))
    k, gap = snapped(pts)
    out = dist[k] + gap + s_gap
    out[gap > snap] = np.inf
    return out
