"""Base paths a differential drive can execute: turn in place, drive straight, turn.

The Fetch base takes a forward velocity (either sign) and a yaw rate, so it cannot slide
sideways; the base stage's straight edges in (x, y, yaw) generally ask for that. Every edge is
rewritten as a turn in place onto the edge's direction (or its reverse, whichever turn is
smaller: the base may drive backwards), a straight drive, and, at the end, a turn onto the goal
yaw. Yaw stays unwrapped and continuous.
"""

from __future__ import annotations

import math

import numpy as np


def _near(angle: float, ref: float) -> float:
    """``angle`` moved by whole turns to within pi of ``ref``."""
    return ref + (angle - ref + math.pi) % (2 * math.pi) - math.pi


def turn_drive_turn(path: np.ndarray, min_move: float = 1e-4) -> np.ndarray:
    """(n, 3) base path -> (m, 3) path whose every edge is a pure rotation or a straight drive
    along the current heading; same start and goal."""
    path = np.asarray(path, dtype=np.float64)
    out = [path[0].copy()]
    for b in path[1:]:
        cur = out[-1]
        d = b[:2] - cur[:2]
        if float(np.hypot(*d)) > min_move:
            heading = math.atan2(d[1], d[0])
            fwd, bwd = _near(heading, cur[2]), _near(heading + math.pi, cur[2])
            h = fwd if abs(fwd - cur[2]) <= abs(bwd - cur[2]) else bwd
            if abs(h - cur[2]) > 1e-9:
                out.append(np.array([cur[0], cur[1], h]))
            out.append(np.array([b[0], b[1], h]))
    goal_yaw = _near(float(path[-1, 2]), float(out[-1][2]))
    if abs(goal_yaw - out[-1][2]) > 1e-9:
        out.append(np.array([out[-1][0], out[-1][1], goal_yaw]))
    res = np.asarray(out)
    res[-1, 2] = path[-1, 2] + round((res[-1, 2] - path[-1, 2]) / (2 * math.pi)) * 2 * math.pi
    return res


def is_differential(path: np.ndarray, tol: float = 1e-6) -> bool:
    """True when every edge of (n, 3) ``path`` is a pure rotation or a drive along its heading."""
    for a, b in zip(path[:-1], path[1:]):
        d = b[:2] - a[:2]
        moved = float(np.hypot(*d)) > tol
        turned = abs(b[2] - a[2]) > tol
        if moved and turned:
            return False
        if moved and abs(math.sin(math.atan2(d[1], d[0]) - a[2])) > 1e-6:
            return False
    return True
