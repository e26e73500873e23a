"""Manipulation targets for IK feasibility: where the TCP must go and how it may approach.

A target is a TCP position (gripper_link origin, = MS-HAB's finger midpoint) plus a set of
approach families:

* ``top_down``: the approach axis (gripper x) points straight down; any roll.
* ``side``: the approach axis is horizontal, any azimuth; any roll.
* ``handle``: horizontal approach whose world azimuth lies within ``half_width`` of
  ``azimuth`` (pointing into the handle), fingers closing ``vertical`` (across a horizontal bar)
  or ``horizontal`` (across a vertical bar).
* ``rim``: straight down with the finger closing axis (gripper y) horizontal along a given world
  azimuth, either sense: the fingers straddle a thin wall (a bowl's rim) across it.

``ignore_bodies`` are scene bodies the gripper and fingers are allowed to touch (the object
being grasped, the handle link being pulled).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class ApproachFamily:
    name: str
    mode: str  # "down" | "horizontal" | "azimuth"
    azimuth: float = 0.0
    half_width: float = 0.0
    closing: str = "any"  # "any" | "vertical" | "horizontal" | "world"
    closing_azimuth: float = 0.0
    """closing "world": the world azimuth (either sense) of the finger closing axis."""


TOP_DOWN = ApproachFamily("top_down", "down")
SIDE = ApproachFamily("side", "horizontal", closing="horizontal")
"""Side grasp of an upright object: fingers close horizontally, so the palm clears the surface."""


def rim_family(closing_azimuth: float) -> ApproachFamily:
    """Top-down grasp across a wall whose normal has world azimuth ``closing_azimuth``."""
    from mpahrl.geometry import wrap_angle

    return ApproachFamily("rim", "down", closing="world", closing_azimuth=float(wrap_angle(closing_azimuth)))


def handle_family(azimuth: float, closing: str, half_width: float = math.radians(45)) -> ApproachFamily:
    return ApproachFamily("handle", "azimuth", float(azimuth), float(half_width), closing)


@dataclass(frozen=True)
class GraspTarget:
    name: str
    kind: str  # "pick" | "place" | "open" | "close"
    position: tuple[float, float, float]
    families: tuple[ApproachFamily, ...] = (TOP_DOWN, SIDE)
    ignore_bodies: tuple[str, ...] = field(default_factory=tuple)

    @property
    def p(self) -> np.ndarray:
        return np.asarray(self.position, dtype=np.float64)

    def admits_approach(self, x_axis: np.ndarray, tol: float) -> bool:
        """Whether a gripper whose approach axis (gripper x, world frame) is ``x_axis`` matches
        one of the target's approach families within ``tol`` rad (closing axes not looked at)."""
        return any(_approach_ok(f, np.asarray(x_axis), tol) for f in self.families)

    def admits(self, R_WG: np.ndarray, tol: float) -> bool:
        """Whether a gripper with world orientation ``R_WG`` (columns: approach x, closing y, z)
        matches one of the families within ``tol`` rad: its approach and, for a ``world``
        closing, the closing axis."""
        R_WG = np.asarray(R_WG)
        return any(
            _approach_ok(f, R_WG[:, 0], tol) and (f.closing != "world" or _closing_ok(f, R_WG[:, 1], tol))
            for f in self.families
        )


def _approach_ok(f: ApproachFamily, x_axis: np.ndarray, tol: float) -> bool:
    from mpahrl.geometry import wrap_angle

    if f.mode == "down":
        return math.acos(min(1.0, max(-1.0, -float(x_axis[2])))) <= tol
    elevation = math.asin(min(1.0, max(-1.0, float(x_axis[2]))))
    if abs(elevation) > tol:
        return False
    if f.mode == "horizontal":
        return True
    az = math.atan2(x_axis[1], x_axis[0])
    return abs(wrap_angle(az - f.azimuth)) <= f.half_width + tol


def _closing_ok(f: ApproachFamily, y_axis: np.ndarray, tol: float) -> bool:
    """The closing axis along the family's world azimuth, either sense, within ``tol``."""
    d = np.array([math.cos(f.closing_azimuth), math.sin(f.closing_azimuth), 0.0])
    return abs(float(np.dot(y_axis, d))) >= math.cos(tol)


def closing_roll_error(y_world: np.ndarray, closing_azimuth: float) -> np.ndarray:
    """(n,) signed angle (rad, in [-pi/2, pi/2]) from the horizontal azimuth of closing axes
    ``y_world`` (n, 3) to ``closing_azimuth``, either sense: the wrist roll a top-down gripper
    needs to line its fingers up across a wall."""
    from mpahrl.geometry import wrap_angle

    az = np.arctan2(y_world[:, 1], y_world[:, 0])
    return (wrap_angle(2.0 * (closing_azimuth - az))) / 2.0
