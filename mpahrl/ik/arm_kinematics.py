"""Batched forward kinematics and Jacobians of the Fetch arm chain (base_link -> gripper_link)
in numpy, read from the same URDF as everything else.

Drake answers one configuration at a time; the region-goal builder needs tens of thousands of
IK problems per target, which this module solves in vectorised form. Every result that
matters is re-checked by Drake afterwards (tests compare this FK with Drake's to 1e-9 m).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpahrl.robot.fetch_spec import BASE_LINK, TCP_LINK, FetchSpec, JointSpec, load_fetch_spec


def _rpy_matrix(r: float, p: float, y: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _skew(axis: np.ndarray) -> np.ndarray:
    x, y, z = axis
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (B, 3) arrays (np.cross is several times slower on small batches)."""
    return np.stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ],
        axis=1,
    )


@dataclass(frozen=True)
class ChainJoint:
    name: str
    type: str  # "revolute" | "continuous" | "prismatic" | "fixed"
    origin: np.ndarray  # 4x4 parent->joint frame
    axis: np.ndarray  # unit, in the joint frame


class ArmChain:
    """The serial chain from base_link to gripper_link with its 8 moving joints
    (torso, shoulder pan, shoulder lift, upperarm roll, elbow, forearm roll, wrist flex, wrist roll)."""

    def __init__(self, spec: FetchSpec | None = None) -> None:
        self.spec = spec or load_fetch_spec()
        by_child = {j.child: j for j in self.spec.joints.values()}
        chain: list[JointSpec] = []
        link = TCP_LINK
        while link != BASE_LINK:
            j = by_child[link]
            chain.append(j)
            link = j.parent
        chain.reverse()
        self.joints = []
        for j in chain:
            T = np.eye(4)
            T[:3, :3] = _rpy_matrix(*j.origin_rpy)
            T[:3, 3] = j.origin_xyz
            self.joints.append(
                ChainJoint(j.name, j.type, T, np.asarray(j.axis, dtype=np.float64) / np.linalg.norm(j.axis))
            )
        self.moving = [j for j in self.joints if j.type != "fixed"]
        self.names = tuple(j.name for j in self.moving)
        self.index_in_q = self.spec.indices(self.names)  # positions in the 15-D SAPIEN vector
        self.lower = self.spec.lower[self.index_in_q]
        self.upper = self.spec.upper[self.index_in_q]
        self._kinds = [j.type for j in self.moving]
        self._K = [_skew(j.axis) for j in self.joints]
        self._R_origin = [
            None if np.array_equal(j.origin[:3, :3], np.eye(3)) else j.origin[:3, :3] for j in self.joints
        ]

    def forward(self, qa: np.ndarray, with_jacobian: bool = False, standoff: float = 0.0):
        """TCP pose in the base_link frame for arm configurations ``qa`` (B, 8).

        Returns ``(p (B,3), R (B,3,3))`` and, with ``with_jacobian``, the geometric Jacobian
        ``J (B, 6, 8)`` (linear rows first) in the base_link frame. ``standoff`` (m): ``p`` and
        ``J`` are of the point that far ahead of the TCP along its approach axis (gripper x),
        the point a grasp family with that standoff grasps (:class:`mpahrl.ik.targets.ApproachFamily`).
        """
        p, R, axes, origins, _ = self._sweep(np.atleast_2d(qa), want_links=False)
        if standoff:
            p = p + standoff * R[:, :, 0]
        if not with_jacobian:
            return p, R
        J = np.zeros((p.shape[0], 6, len(self.moving)))
        for i, (a, o, t) in enumerate(zip(axes, origins, self._kinds)):
            if t == "prismatic":
                J[:, :3, i] = a
            else:
                J[:, :3, i] = cross(a, p - o)
                J[:, 3:, i] = a
        return p, R, J

    def forward_world(self, qa: np.ndarray, base_poses: np.ndarray, base_height: float = 0.0):
        """TCP pose in the world ``(p (B, 3), R (B, 3, 3))`` for arm configurations ``qa`` (B, 8)
        on planar base poses ``base_poses`` (B, 3: x, y, yaw; base_link at ``base_height``)."""
        p, R = self.forward(qa)
        c, s = np.cos(base_poses[:, 2]), np.sin(base_poses[:, 2])
        Rz = np.zeros((len(c), 3, 3))
        Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s, s, c, 1.0
        p_W = np.einsum("bij,bj->bi", Rz, p) + np.c_[base_poses[:, :2], np.full(len(c), base_height)]
        return p_W, Rz @ R

    def link_frames(self, qa: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Frames in base_link of the moving joints' child links, then of the TCP link:
        ``(p (B, 9, 3), R (B, 9, 3, 3))`` (torso_lift_link ... wrist_roll_link, gripper_link),
        for geometric prefilters on the arm."""
        p, R, _, _, links = self._sweep(np.atleast_2d(qa), want_links=True)
        links.append((p, R))
        return np.stack([l[0] for l in links], axis=1), np.stack([l[1] for l in links], axis=1)

    def _sweep(self, qa: np.ndarray, want_links: bool):
        B = qa.shape[0]
        R = np.broadcast_to(np.eye(3), (B, 3, 3)).copy()
        p = np.zeros((B, 3))
        axes, origins, links = [], [], []
        k = 0
        for j, K, R0 in zip(self.joints, self._K, self._R_origin):
            p = p + R @ j.origin[:3, 3]
            if R0 is not None:
                R = R @ R0
            if j.type == "fixed":
                continue
            a = R @ j.axis
            axes.append(a)
            origins.append(p)
            if j.type == "prismatic":
                p = p + a * qa[:, k : k + 1]
            else:
                RK = R @ K
                R = R + np.sin(qa[:, k])[:, None, None] * RK + (1.0 - np.cos(qa[:, k]))[:, None, None] * (RK @ K)
            if want_links:
                links.append((p, R))
            k += 1
        return p, R, axes, origins, links

    def pan_axis_xy(self) -> np.ndarray:
        """xy of the shoulder-pan axis in base_link (vertical, independent of the torso)."""
        R = np.eye(3)
        p = np.zeros(3)
        for j in self.joints:
            p = p + R @ j.origin[:3, 3]
            R = R @ j.origin[:3, :3]
            if j.name == "shoulder_pan_joint":
                return p[:2].copy()
        raise KeyError("shoulder_pan_joint")  # pragma: no cover
