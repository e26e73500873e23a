"""Pose IK of the torso + arm from a given base pose: damped least squares on the numpy arm
chain, with a softly held rotation axis and a null-space pull towards a reference shape.

Used per control step by scripted policies (servoing the TCP along a line, holding a grasp on
a moving handle), where Drake's IK would be too slow and a nearby, smooth solution is what
matters; anything planned is still checked by Drake.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpahrl.geometry import rotation_vector
from mpahrl.ik.arm_kinematics import ArmChain


@dataclass(frozen=True)
class PoseIKConfig:
    iterations: int = 30
    tolerance: float = 1e-3
    """Weighted task error (m, and m-equivalent) at which the iteration stops."""
    damping: float = 0.05
    soft_axis_weight: float = 0.05
    """m/rad weight of the rotation about ``soft_axis``: followed where the arm can, given up first."""
    null_gain: float = 0.2
    """Share of the way to the reference shape per iteration in the task's null space."""


class PoseIK:
    """``solve(X_WB, qa, X_WG)``: torso + arm (ArmChain order) putting the TCP at world pose
    ``X_WG`` from base pose ``X_WB``, starting at ``qa``, clipped to the joint limits."""

    def __init__(self, chain: ArmChain, cfg: PoseIKConfig = PoseIKConfig()) -> None:
        self.chain, self.cfg = chain, cfg
        self.lower = np.where(np.isfinite(chain.lower), chain.lower, -np.inf)
        self.upper = np.where(np.isfinite(chain.upper), chain.upper, np.inf)

    def solve(
        self,
        X_WB: np.ndarray,
        qa: np.ndarray,
        X_WG: np.ndarray,
        soft_axis: np.ndarray | None = None,
        orientation_weight: float = 0.3,
        q_ref: np.ndarray | None = None,
    ) -> np.ndarray:
        """Orientation is weighted ``orientation_weight`` m/rad (0: position only); the rotation
        about the world ``soft_axis`` (e.g. a handle bar's) only ``soft_axis_weight``. ``q_ref``
        draws the redundant joints towards a shape (e.g. the planner's collision-free one, where
        plain DLS lets the elbow wander into a wall)."""
        cfg = self.cfg
        p_b = X_WB[:3, :3].T @ (X_WG[:3, 3] - X_WB[:3, 3])
        R_b = X_WB[:3, :3].T @ X_WG[:3, :3]
        qa = np.asarray(qa, dtype=np.float64)[None]
        W = np.diag(np.r_[np.ones(3), np.full(3, orientation_weight)])  # task weights (rows mix the rotation axes)
        if soft_axis is not None:
            b = X_WB[:3, :3].T @ soft_axis
            W[3:, 3:] = orientation_weight * (np.eye(3) - np.outer(b, b)) + cfg.soft_axis_weight * np.outer(b, b)
        for _ in range(cfg.iterations):
            p, R, J = self.chain.forward(qa, with_jacobian=True)
            e = W @ np.r_[p_b - p[0], rotation_vector(R_b @ R[0].T)]
            if np.linalg.norm(e) < cfg.tolerance:
                break
            Jw = W @ J[0]
            A = Jw @ Jw.T + cfg.damping**2 * np.eye(6)
            dq = Jw.T @ np.linalg.solve(A, e)
            if q_ref is not None:
                null = np.eye(len(dq)) - Jw.T @ np.linalg.solve(A, Jw)
                dq += null @ (cfg.null_gain * (q_ref - qa[0]))
            qa = np.clip(qa + dq[None], self.lower, self.upper)
        return qa[0]
