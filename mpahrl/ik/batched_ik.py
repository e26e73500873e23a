"""Batched damped-least-squares IK of the Fetch arm for grasp-style targets.

A target is a TCP position plus a constraint on the approach axis (the gripper_link x axis):
``"down"`` (top-down grasp), ``"horizontal"`` (any horizontal approach: side grasps), or a
fixed direction. The roll about the approach axis is left free: it is wrist_roll alone, a
continuous joint, so it never decides feasibility and is set afterwards to align the fingers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpahrl.ik.arm_kinematics import ArmChain, cross

DOWN = np.array([0.0, 0.0, -1.0])


@dataclass
class IKResult:
    q: np.ndarray  # (B, 8) arm chain configurations
    pos_err: np.ndarray  # (B,) m
    ang_err: np.ndarray  # (B,) rad
    ok: np.ndarray  # (B,) bool: within tolerance and limits


def approach_error(a: np.ndarray, mode: str, target_dir: np.ndarray | None, elevation=0.0):
    """Angle error (B,) and a rotation-vector residual (B, 3) for the approach axis ``a``
    (``"horizontal"``: any azimuth at ``elevation`` rad above the horizontal, scalar or (B,))."""
    if mode == "horizontal":
        z = np.array([0.0, 0.0, 1.0])
        s = a @ z  # sin of elevation
        ang = np.abs(np.arcsin(np.clip(s, -1, 1)) - elevation)
        horiz = a - s[:, None] * z
        n = np.linalg.norm(horiz, axis=1, keepdims=True)
        tgt = np.where(n > 1e-9, horiz / np.maximum(n, 1e-12), np.array([1.0, 0.0, 0.0]))
        if np.any(elevation):
            e = np.asarray(elevation, dtype=np.float64).reshape(-1, 1) if np.ndim(elevation) else elevation
            tgt = tgt * np.cos(e) + z * np.sin(e)
    else:
        tgt = np.broadcast_to(target_dir, a.shape)
        ang = np.arccos(np.clip(np.sum(a * tgt, axis=1), -1, 1))
    w = cross(a, tgt)  # rotation axis * sin(angle): rotates a towards tgt
    return ang, w


def solve(
    chain: ArmChain,
    target_pos: np.ndarray,
    mode: str,
    q0: np.ndarray,
    target_dir: np.ndarray | None = None,
    free: np.ndarray | None = None,
    iters: int = 60,
    lam: float = 0.05,
    w_ang: float = 0.5,
    tol_pos: float = 2e-3,
    tol_ang: float = np.deg2rad(2.0),
    max_step: float = 0.25,
    elevation=0.0,
    standoff: float = 0.0,
) -> IKResult:
    """Solve B problems at once. ``target_pos`` (B,3) and ``target_dir`` (B,3) or (3,) are in the
    base_link frame; ``free`` (8,) masks the joints IK may move (others stay at ``q0``);
    ``standoff``: ``target_pos`` is for the point that far ahead of the TCP along the approach."""
    q = np.array(q0, dtype=np.float64, copy=True)
    B, n = q.shape
    free = np.ones(n, dtype=bool) if free is None else np.asarray(free, dtype=bool)
    lo, hi = chain.lower.copy(), chain.upper.copy()
    cont = ~np.isfinite(lo)
    active = np.ones(B, dtype=bool)
    for _ in range(iters):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        p, R, J = chain.forward(q[idx], with_jacobian=True, standoff=standoff)
        a = R[:, :, 0]
        ep = target_pos[idx] - p
        ang, w = approach_error(
            a,
            mode,
            None if target_dir is None else (target_dir[idx] if np.ndim(target_dir) == 2 else target_dir),
            elevation[idx] if np.ndim(elevation) else elevation,
        )
        P = np.eye(3)[None] - a[:, :, None] * a[:, None, :]  # roll about the approach axis is free
        Jw = P @ J[:, 3:, :]
        Jf = np.concatenate([J[:, :3, :], w_ang * Jw], axis=1)[:, :, free]
        e = np.concatenate([ep, w_ang * w], axis=1)
        done = (np.linalg.norm(ep, axis=1) < tol_pos * 0.25) & (ang < tol_ang * 0.25)
        JJt = Jf @ np.transpose(Jf, (0, 2, 1)) + (lam**2) * np.eye(6)[None]
        dq_f = np.einsum("bji,bj->bi", Jf, np.linalg.solve(JJt, e[:, :, None])[:, :, 0])
        scale = np.minimum(1.0, max_step / np.maximum(np.abs(dq_f).max(axis=1), 1e-12))
        dq = np.zeros((idx.size, n))
        dq[:, free] = dq_f * scale[:, None]
        qn = q[idx] + dq
        qn[:, ~cont] = np.clip(qn[:, ~cont], lo[~cont], hi[~cont])
        q[idx] = np.where(done[:, None], q[idx], qn)
        active[idx[done]] = False
    p, R = chain.forward(q, standoff=standoff)
    ang, _ = approach_error(R[:, :, 0], mode, target_dir, elevation)
    pos_err = np.linalg.norm(target_pos - p, axis=1)
    ok = (pos_err < tol_pos) & (ang < tol_ang)
    q[:, cont] = (q[:, cont] + np.pi) % (2 * np.pi) - np.pi
    return IKResult(q, pos_err, ang, ok)
