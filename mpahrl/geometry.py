"""Small geometry helpers written once: angle wrapping for floats, numpy arrays and torch tensors."""

from __future__ import annotations

import math


def wrap_angle(a):
    """``a`` wrapped to [-pi, pi): a float, a numpy array or a torch tensor, same type out."""
    if isinstance(a, (int, float)):
        return (a + math.pi) % (2 * math.pi) - math.pi
    if hasattr(a, "remainder"):  # torch
        return (a + math.pi).remainder(2 * math.pi) - math.pi
    import numpy as np

    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def yaw_quat(yaw: float) -> list[float]:
    """The wxyz quaternion of a rotation by ``yaw`` about world z."""
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def quat_mul(a, b):
    """Hamilton product of (..., 4) wxyz quaternion tensors (broadcasting)."""
    import torch

    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ),
        -1,
    )


def quat_rotate(q, v):
    """(..., 3) vectors ``v`` rotated by unit wxyz quaternions ``q`` (broadcasting)."""
    import torch

    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * torch.linalg.cross(u, v, dim=-1)
    return v + w * t + torch.linalg.cross(u, t, dim=-1)


def poses_in_frame(X_WF, X_WP):
    """Poses (..., k, 7) [p, q wxyz] of world poses ``X_WP`` expressed in the frames ``X_WF``
    (..., 7): X_FP = X_WF^-1 X_WP, for all k poses in one batched pass (the per-step
    observation transforms several poses into the base frame)."""
    import torch

    p_F, q_F = X_WF[..., None, :3], X_WF[..., None, 3:]
    q_inv = torch.cat((q_F[..., :1], -q_F[..., 1:]), -1)  # the conjugate: the inverse rotation
    p = quat_rotate(q_inv, X_WP[..., :3] - p_F)
    q = quat_mul(q_inv.expand_as(X_WP[..., 3:]), X_WP[..., 3:])
    return torch.cat((p, q), -1)


def axis_angle_matrix(axis, angle: float):
    """3x3 rotation about the unit ``axis`` by ``angle`` (Rodrigues), numpy."""
    import numpy as np

    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def rotation_vector(R):
    """Rotation vector (axis * angle, numpy) of the 3x3 rotation ``R``; exact near 0 and pi."""
    import numpy as np

    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    th = math.acos(c)
    if th < 1e-6:
        return 0.5 * v
    if th > math.pi - 1e-4:  # near pi, (R + I) / 2 = a a^T: the axis from its largest column
        B = (R + np.eye(3)) / 2.0
        i = int(np.argmax(np.diag(B)))
        return th * B[:, i] / math.sqrt(max(B[i, i], 1e-12))
    return th / (2.0 * math.sin(th)) * v
