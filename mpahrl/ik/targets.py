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

Each family has a ``standoff``: the point it grasps lies that far ahead of the TCP along the
approach axis. An object taller (or wider) than the finger pads reach is grasped with the TCP
stood off from its centre so that the palm stays outside it; the target's ``position`` is the
grasped point, the TCP is where the family puts it.

``ignore_bodies`` are scene bodies the fingers may touch, and the palm graze (the object being
grasped, the handle link being pulled); see ``DrakeSceneTwin.allow_gripper_contact``.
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
    standoff: float = 0.0
    """m: the grasped point lies this far ahead of the TCP along the approach axis (gripper x)."""

    def point(self, p_WG: np.ndarray, R_WG: np.ndarray) -> np.ndarray:
        """(..., 3) the point this family grasps with the TCP at ``p_WG`` and orientation
        ``R_WG`` (..., 3, 3): the TCP moved ``standoff`` along the approach axis."""
        return np.asarray(p_WG) + self.standoff * np.asarray(R_WG)[..., :, 0]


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
        return self.family_for(R_WG, tol) is not None

    def family_for(self, R_WG: np.ndarray, tol: float) -> ApproachFamily | None:
        """The first family that a gripper with world orientation ``R_WG`` matches within
        ``tol`` rad (see :meth:`admits`), None when none does."""
        R_WG = np.asarray(R_WG)
        return next((f for f in self.families if _matches(f, R_WG, tol)), None)

    def reached(self, p_WG: np.ndarray, R_WG: np.ndarray, tol_pos: float, tol_ang: float) -> bool:
        """Whether a TCP at ``p_WG`` with orientation ``R_WG`` grasps the target: some family
        admits the orientation within ``tol_ang`` and puts its grasped point within ``tol_pos``."""
        return bool(self.reached_many(np.asarray(p_WG)[None], np.asarray(R_WG)[None], tol_pos, tol_ang)[0])

    def reached_many(self, p_WG: np.ndarray, R_WG: np.ndarray, tol_pos: float, tol_ang: float) -> np.ndarray:
        """(n,) :meth:`reached` for TCP positions ``p_WG`` (n, 3) and orientations ``R_WG`` (n, 3, 3)."""
        p_WG, R_WG = np.asarray(p_WG, dtype=np.float64), np.asarray(R_WG, dtype=np.float64)
        out = np.zeros(len(p_WG), dtype=bool)
        for f in self.families:
            near = np.linalg.norm(f.point(p_WG, R_WG) - self.p, axis=-1) <= tol_pos
            out |= near & _matches_many(f, R_WG, tol_ang)
        return out

    def standoff_at(self, R_WG: np.ndarray) -> float:
        """:func:`standoff_at` of the target's families."""
        return standoff_at(self.families, R_WG)


def nearest_family(families, R_WG: np.ndarray) -> ApproachFamily | None:
    """The family (of ``families``) whose approach lies nearest to that of a gripper with world
    orientation ``R_WG``; None without families."""
    x = np.asarray(R_WG)[:, 0]
    return min(families, key=lambda f: _approach_angle(f, x)) if families else None


def standoff_at(families, R_WG: np.ndarray) -> float:
    """The standoff of :func:`nearest_family`: where an object held upright by that grasp has
    its origin, ahead of the TCP. 0 without families."""
    f = nearest_family(families, R_WG)
    return f.standoff if f is not None else 0.0


def _approach_angle(f: ApproachFamily, x_axis: np.ndarray):
    """rad: how far the approach axis ``x_axis`` (..., 3) lies from family ``f`` (0 inside it)."""
    from mpahrl.geometry import wrap_angle

    x_axis = np.asarray(x_axis, dtype=np.float64)
    z = np.clip(x_axis[..., 2], -1.0, 1.0)
    if f.mode == "down":
        return np.arccos(-z)
    elevation = np.abs(np.arcsin(z))
    if f.mode == "horizontal":
        return elevation
    az = np.arctan2(x_axis[..., 1], x_axis[..., 0])
    return np.maximum(elevation, np.abs(wrap_angle(az - f.azimuth)) - f.half_width)


def _approach_ok(f: ApproachFamily, x_axis: np.ndarray, tol: float):
    return _approach_angle(f, x_axis) <= tol


def _matches(f: ApproachFamily, R_WG: np.ndarray, tol: float) -> bool:
    """A gripper of world orientation ``R_WG`` in family ``f`` within ``tol``: its approach and,
    for a ``world`` closing, its closing axis."""
    return bool(_matches_many(f, np.asarray(R_WG)[None], tol)[0])


def _matches_many(f: ApproachFamily, R_WG: np.ndarray, tol: float) -> np.ndarray:
    """(n,) :func:`_matches` for orientations ``R_WG`` (n, 3, 3)."""
    ok = _approach_ok(f, R_WG[..., :, 0], tol)
    if f.closing == "world":
        ok &= _closing_ok(f, R_WG[..., :, 1], tol)
    return ok


def _closing_ok(f: ApproachFamily, y_axis: np.ndarray, tol: float):
    """The closing axis (..., 3) along the family's world azimuth, either sense, within ``tol``."""
    d = np.array([math.cos(f.closing_azimuth), math.sin(f.closing_azimuth), 0.0])
    return np.abs(np.asarray(y_axis) @ d) >= math.cos(tol)


def closing_roll_error(y_world: np.ndarray, closing_azimuth: float) -> np.ndarray:
    """(n,) signed angle (rad, in [-pi/2, pi/2]) from the horizontal azimuth of closing axes
    ``y_world`` (n, 3) to ``closing_azimuth``, either sense: the wrist roll a top-down gripper
    needs to line its fingers up across a wall."""
    from mpahrl.geometry import wrap_angle

    az = np.arctan2(y_world[:, 1], y_world[:, 0])
    return (wrap_angle(2.0 * (closing_azimuth - az))) / 2.0
