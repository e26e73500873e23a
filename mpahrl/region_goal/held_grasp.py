"""G_r for the grasp the robot really holds: the members from which a held object would be set
down upright, on its goal.

A region for Place is built for an ideal grasp (the object upright at the TCP, whatever the
approach, or a bowl by its rim). A chain hands over a real grasp X_GO (the object as the
fingers took it): with an object picked from above, a side member would set it down on its
side, into the table, and a grasp off the object's centre lands the object beside the TCP, on
the side the fingers hold it. The members kept are those where the object's up axis, carried
at X_GO, is within ``tol`` of world up, and (given a goal) where its origin comes down within
``tol_xy`` of the goal."""

from __future__ import annotations

import math

import numpy as np

UPRIGHT_TOL = math.radians(35.0)
"""Largest tilt of a held object from upright at a kept member. Members are top-down or side
grasps within 5 deg, so a grasp made the same way sets an object down within ~10 deg and the
other way at ~90 deg; a bowl pinched by its rim hangs turned by its flare (27 deg)."""


def _matrix(X_GO) -> np.ndarray:
    if hasattr(X_GO, "GetAsMatrix4"):
        return np.asarray(X_GO.GetAsMatrix4(), dtype=np.float64)
    return np.asarray(X_GO, dtype=np.float64)


def _held_in_base(q: np.ndarray, X_GO, chain, torso_arm_idx):
    """(the object's origin (M, 3), its z axis (M, 3)) in the base frame at configurations
    ``q`` (M, nq), held at ``X_GO``; one forward-kinematics pass."""
    M = _matrix(X_GO)
    p_BG, R_BG = chain.forward(np.asarray(q, dtype=np.float64)[:, torso_arm_idx])
    return p_BG + R_BG @ M[:3, 3], R_BG @ M[:3, 2]


def upright_configs(q: np.ndarray, X_GO, chain, torso_arm_idx, tol: float = UPRIGHT_TOL) -> np.ndarray:
    """(M,) bool: configurations ``q`` (M, nq) at which the object held at ``X_GO`` (gripper_link
    frame, a RigidTransform or 4x4) stands within ``tol`` rad of upright. ``chain`` is the
    ArmChain of the robot and ``torso_arm_idx`` the columns of its joints in ``q``."""
    if len(q) == 0:
        return np.zeros(0, dtype=bool)
    _, up_B = _held_in_base(q, X_GO, chain, torso_arm_idx)  # base yaw does not tilt it
    return up_B[:, 2] >= math.cos(tol)


def placing_configs(
    q: np.ndarray, X_GO, chain, torso_arm_idx, base_idx, goal, tol: float = UPRIGHT_TOL, tol_xy: float = 0.04
) -> np.ndarray:
    """(M,) bool: the configurations of :func:`upright_configs` that also put the origin of the
    object held at ``X_GO`` within ``tol_xy`` (horizontal, m) of ``goal`` (world). ``base_idx``:
    the columns of base x, y, yaw in ``q``."""
    if len(q) == 0:
        return np.zeros(0, dtype=bool)
    q = np.asarray(q, dtype=np.float64)
    p_BO, up_B = _held_in_base(q, X_GO, chain, torso_arm_idx)
    yaw = q[:, base_idx[2]]
    c, s = np.cos(yaw), np.sin(yaw)
    x = q[:, base_idx[0]] + c * p_BO[:, 0] - s * p_BO[:, 1]
    y = q[:, base_idx[1]] + s * p_BO[:, 0] + c * p_BO[:, 1]
    return (up_B[:, 2] >= math.cos(tol)) & (np.hypot(x - goal[0], y - goal[1]) <= tol_xy)


def upright_members(region, X_GO, chain, torso_arm_idx, tol: float = UPRIGHT_TOL) -> np.ndarray:
    """:func:`upright_configs` of the members of ``region``."""
    if region.empty:
        return np.zeros(0, dtype=bool)
    return upright_configs(region.q, X_GO, chain, torso_arm_idx, tol)


def placing_members(
    region, X_GO, chain, torso_arm_idx, base_idx, goal, tol: float = UPRIGHT_TOL, tol_xy: float = 0.04
) -> np.ndarray:
    """:func:`placing_configs` of the members of ``region``."""
    if region.empty:
        return np.zeros(0, dtype=bool)
    return placing_configs(region.q, X_GO, chain, torso_arm_idx, base_idx, goal, tol, tol_xy)
