"""G_r for the grasp the robot really holds: the members from which a held object would be set
down upright.

A region for Place is built for an ideal grasp (the object upright at the TCP, whatever the
approach). A chain hands over a real grasp X_GO (the object as the fingers took it): with an
object picked from above, a side member would set it down on its side, into the table. The
members kept are those where the object's up axis, carried at X_GO, is within ``tol`` of
world up."""

from __future__ import annotations

import math

import numpy as np


def upright_members(region, X_GO, chain, torso_arm_idx, tol: float = math.radians(20.0)) -> np.ndarray:
    """(M,) bool: members of ``region`` at which the object held at ``X_GO`` (gripper_link
    frame, a RigidTransform or 4x4) stands within ``tol`` rad of upright. ``chain`` is the
    ArmChain of the robot and ``torso_arm_idx`` the columns of its joints in ``region.q``."""
    if region.empty:
        return np.zeros(0, dtype=bool)
    R_GO = np.asarray(X_GO.rotation().matrix() if hasattr(X_GO, "rotation") else np.asarray(X_GO)[:3, :3])
    _, R_BG = chain.forward(region.q[:, torso_arm_idx].astype(np.float64))
    up_B = R_BG @ R_GO[:, 2]  # (M, 3): the object's z axis in the base frame (yaw does not tilt it)
    return up_B[:, 2] >= math.cos(tol)
