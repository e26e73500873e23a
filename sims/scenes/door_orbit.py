"""Base poses from which a diff-drive base can follow a door by orbiting its hinge.

A base whose lateral axis points at the hinge moves along its heading when it turns about the
hinge, so it can keep the handle, and the whole arm, fixed relative to itself while the door
swings: the arm holds its grasp configuration and only the base moves. Anywhere else the arm
has to turn the gripper with the door, which on the fridge costs more wrist travel than the
horizon leaves (measured for Close of the fridge: the wrist flex moves ~2 rad while pushing,
and ~2.5 rad back to rest, at ~0.04 rad per control step).
"""

from __future__ import annotations

import math

import numpy as np

from mpahrl.errors import ConfigurationError
from sims.scenes.layout import Layout

ORBIT_HEADING_TOL = math.radians(10.0)
"""Largest deviation of the heading from perpendicular to the hinge direction."""


def hinge_of(layout: Layout, name: str) -> tuple[np.ndarray, float]:
    """(world hinge xy, +1/-1 the world z sign of a positive joint rotation) of a door."""
    f = layout.fixture(name)
    j = f.links[0].joint
    if j.type != "revolute":
        raise ConfigurationError(f"{name} has no door (its joint is {j.type})")
    return f.to_world(np.asarray(j.origin, dtype=np.float64))[:2], (1.0 if j.axis[2] > 0 else -1.0)


def off_perpendicular(hinge_xy: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """(M,) rad by which each base pose's heading is off perpendicular to the direction from the
    hinge (0: its lateral axis points at the hinge, either way)."""
    poses = np.atleast_2d(np.asarray(poses, dtype=np.float64))
    rel = poses[:, :2] - np.asarray(hinge_xy, dtype=np.float64)[:2]
    return np.abs((poses[:, 2] - np.arctan2(rel[:, 1], rel[:, 0])) % math.pi - math.pi / 2)


def orbit_ok(
    layout: Layout,
    name: str,
    poses: np.ndarray,
    q_from: float,
    q_to: float,
    clearance,
    radius: float,
    step: float = math.radians(3.0),
) -> np.ndarray:
    """(M,) True where base pose (x, y, yaw) can orbit the hinge while the door turns from
    ``q_from`` to ``q_to``: heading within ORBIT_HEADING_TOL of perpendicular to the hinge
    direction, and the base disc (``radius``) clear of ``clearance`` (a field without the door)
    all along the arc."""
    poses = np.atleast_2d(np.asarray(poses, dtype=np.float64))
    hinge, sign = hinge_of(layout, name)
    rel = poses[:, :2] - hinge
    ok = off_perpendicular(hinge, poses) < ORBIT_HEADING_TOL
    n = max(2, int(math.ceil(abs(q_to - q_from) / step)) + 1)
    for d in np.linspace(0.0, sign * (q_to - q_from), n):
        c, s = math.cos(d), math.sin(d)
        xy = hinge + rel @ np.array([[c, s], [-s, c]])
        ok &= clearance.clearance(xy) > radius
    return ok
