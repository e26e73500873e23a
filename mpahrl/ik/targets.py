"""Manipulation targets for IK feasibility: where the TCP must go and how it may approach.

A target is a TCP position (gripper_link origin, = MS-HAB's finger midpoint) plus a set of
approach families:

* ``top_down``: the approach axis (gripper x) points straight down; any roll.
* ``side``: the approach axis is horizontal, any azimuth; any roll.
* ``handle``: horizontal approach whose world azimuth lies within ``half_width`` of
  ``azimuth`` (pointing into the handle), fingers closing ``vertical`` (across a horizontal bar)
  or ``horizontal`` (across a vertical bar).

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
    closing: str = "any"  # "any" | "vertical" | "horizontal"


TOP_DOWN = ApproachFamily("top_down", "down")
SIDE = ApproachFamily("side", "horizontal", closing="horizontal")
"""Side grasp of an upright object: fingers close horizontally, so the palm clears the surface."""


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
        one of the target's approach families within ``tol`` rad."""
        from mpahrl.geometry import wrap_angle

        elevation = math.asin(min(1.0, max(-1.0, float(x_axis[2]))))
        for f in self.families:
            if f.mode == "down":
                if math.acos(min(1.0, max(-1.0, -float(x_axis[2])))) <= tol:
                    return True
            elif abs(elevation) <= tol:
                if f.mode == "horizontal":
                    return True
                az = math.atan2(x_axis[1], x_axis[0])
                if abs(wrap_angle(az - f.azimuth)) <= f.half_width + tol:
                    return True
        return False
