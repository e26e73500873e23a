"""Navigate's guide for the base stage: the cheapest 8-connected path over the clearance
field's grid from the start's cell to the goal's.

Cells where the base surely collides (the blocked-base layer) are impassable. A cell costs
more the nearer the scene it is: 1 per metre where the robot is free at any yaw, up to
``penalty`` where the corridor the robot sweeps driving along its heading (its half-width
across the heading) just fits, and ``penalty**2`` nearer than that (the footprints are
conservative: the base may pass under a table's edge, so such cells are a last resort, not
walls). The path keeps to the middle of open floor. It is simplified (Douglas-Peucker, a few
centimetres) and given the travel direction as yaw between its ends. The base stage follows it
with the real validity (prefilter, then Drake), bridging with OMPL where it collides (a tight
start to back out of, a corridor it misses by a centimetre). Around walls the grid finds in
milliseconds the way that costs a sampling planner thousands of queries.
"""

from __future__ import annotations

import math

import numpy as np

from mpahrl.geometry import wrap_angle


def cover_radius(discs: np.ndarray) -> float:
    """Radius (m) of the smallest base-centred disc holding every footprint disc (cx, cy, r):
    a base at a point this far from everything is free at any yaw."""
    d = np.asarray(discs, dtype=np.float64).reshape(-1, 3)
    return float(np.max(np.hypot(d[:, 0], d[:, 1]) + d[:, 2], initial=0.0))


def half_width(discs: np.ndarray) -> float:
    """Half-width (m) of the corridor the footprint discs sweep driving along the base's x axis."""
    d = np.asarray(discs, dtype=np.float64).reshape(-1, 3)
    return float(np.max(np.abs(d[:, 1]) + d[:, 2], initial=0.0))


def grid_base_path(
    clearance,
    discs: np.ndarray,
    blocked: np.ndarray | None,
    start: np.ndarray,
    goal: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    res: float = 0.02,
    penalty: float = 10.0,
    tol: float = 0.05,
) -> np.ndarray | None:
    """(n, 3) base waypoints (x, y, yaw) from ``start`` to ``goal`` ((3,), yaw unwrapped as the
    stage plans it) through the box [lo, hi] (xy), within ``tol`` (m) of the cell path, or None
    when no passable cells join theirs. ``discs`` (K, 3) cover the robot's footprint in the
    base frame."""
    from scipy.sparse.csgraph import dijkstra

    from mpahrl.planning.geodesic import grid_graph

    start, goal = np.asarray(start, dtype=np.float64), np.asarray(goal, dtype=np.float64)
    step = max(1, int(round(res / clearance.res)))
    top = np.array(clearance.shape) - 1
    i0 = np.floor((np.asarray(lo[:2]) - clearance.origin) / clearance.res).astype(int).clip(0, top)
    i1 = np.ceil((np.asarray(hi[:2]) - clearance.origin) / clearance.res).astype(int).clip(0, top)
    win = (slice(i0[0], i1[0] + 1, step), slice(i0[1], i1[1] + 1, step))
    dist = clearance.dist[win] - clearance.lookup_slack
    nx, ny = dist.shape
    origin = clearance.origin + i0 * clearance.res
    cell = clearance.res * step

    def index(p) -> int | None:
        ij = np.rint((p[:2] - origin) / cell).astype(int)
        return int(ij[0] * ny + ij[1]) if (0 <= ij[0] < nx and 0 <= ij[1] < ny) else None

    a, b = index(start), index(goal)
    if a is None or b is None:
        return None
    w, big = half_width(discs), cover_radius(discs)
    passable = np.ones(nx * ny, bool) if blocked is None else ~blocked[win].ravel()
    passable[[a, b]] = True  # the start and goal are valid states
    tight = np.clip((big - dist.ravel()) / max(big - w, 1e-6), 0.0, 1.0)
    cost = np.where(dist.ravel() >= w, 1.0 + (penalty - 1.0) * tight, penalty**2)
    graph = grid_graph(cost, passable, (nx, ny), cell)
    d, pred = dijkstra(graph, indices=a, return_predecessors=True)
    if not np.isfinite(d[b]):
        return None
    chain = [b]
    while chain[-1] != a:
        chain.append(int(pred[chain[-1]]))
    chain = np.asarray(chain[::-1])
    xy = origin + np.stack(np.divmod(chain, ny), axis=1) * cell
    xy[0], xy[-1] = start[:2], goal[:2]
    return _with_headings(start, goal, _simplify(xy, tol))


def _simplify(xy: np.ndarray, tol: float) -> np.ndarray:
    """Douglas-Peucker: the fewest points of the polyline ``xy`` (ends kept) from which no
    dropped point lies farther than ``tol`` (m)."""
    keep = np.zeros(len(xy), bool)
    keep[[0, -1]] = True
    stack = [(0, len(xy) - 1)]
    while stack:
        i, j = stack.pop()
        if j <= i + 1:
            continue
        d = xy[j] - xy[i]
        n = float(np.hypot(*d))
        rel = xy[i + 1 : j] - xy[i]
        dev = np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0]) / n if n > 1e-12 else np.linalg.norm(rel, axis=1)
        k = int(np.argmax(dev))
        if dev[k] > tol:
            keep[i + 1 + k] = True
            stack += [(i, i + 1 + k), (i + 1 + k, j)]
    return xy[keep]


def _with_headings(start: np.ndarray, goal: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Yaw along the travel direction at the inner points (from the previous point to the
    next, unwrapped from the start's yaw the short way); the ends keep the start's and the
    goal's yaw."""
    out = np.zeros((len(xy), 3))
    out[:, :2] = xy
    yaw = float(start[2])
    out[0, 2] = yaw
    for k in range(1, len(xy) - 1):
        d = xy[k + 1] - xy[k - 1]
        yaw = yaw + wrap_angle(math.atan2(d[1], d[0]) - yaw)
        out[k, 2] = yaw
    out[-1] = goal
    return out
