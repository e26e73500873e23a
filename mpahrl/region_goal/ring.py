"""The paper's target selection (App. B.1): 16 base-pose candidates on two rings around the
target (r in {0.45, 0.55} m, 8 angles, facing the target), IK at each, and the lowest score
s_i = d_i + w * ||dq_i||^2 (d_i: distance from the current base, dq_i: arm configuration minus
home). Provided next to the dense G_r so that the two can be compared.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mpahrl.ik.targets import GraspTarget

RADII = (0.45, 0.55)
N_ANGLES = 8


@dataclass(frozen=True)
class RingCandidate:
    pose: tuple[float, float, float]
    feasible: bool
    q: np.ndarray | None = None
    d: float | None = None
    dq: float | None = None
    score: float | None = None
    in_region: bool | None = None


@dataclass(frozen=True)
class RingChoice:
    best: RingCandidate | None
    candidates: list[RingCandidate] = field(default_factory=list)


def ring_poses(target_xy, radii=RADII, n_angles: int = N_ANGLES) -> np.ndarray:
    """(len(radii) * n_angles, 3) base poses on the rings, each facing the target."""
    out = []
    for r in radii:
        for k in range(n_angles):
            a = 2 * math.pi * k / n_angles
            x, y = target_xy[0] + r * math.cos(a), target_xy[1] + r * math.sin(a)
            out.append((x, y, math.atan2(target_xy[1] - y, target_xy[0] - x)))
    return np.asarray(out)


def select_ring_target(twin, target: GraspTarget, current_base, w: float = 0.1, region=None) -> RingChoice:
    """Solve IK (Drake, collision-aware) at the 16 ring candidates and pick the lowest score."""
    from mpahrl.ik.drake_ik import solve_ik_at_base

    spec = twin.spec
    arm = spec.indices(
        (
            "torso_lift_joint",
            "shoulder_pan_joint",
            "shoulder_lift_joint",
            "upperarm_roll_joint",
            "elbow_flex_joint",
            "forearm_roll_joint",
            "wrist_flex_joint",
            "wrist_roll_joint",
        )
    )
    home = spec.rest_qpos[arm]
    poses = ring_poses(target.position[:2])
    inside = region.contains(poses) if region is not None else [None] * len(poses)
    cands = []
    for p, ins in zip(poses, inside):
        q = solve_ik_at_base(twin, target, p, collision=True, restarts=1)
        if q is None:
            cands.append(RingCandidate(tuple(p), False, in_region=None if ins is None else bool(ins)))
            continue
        d = float(np.hypot(p[0] - current_base[0], p[1] - current_base[1]))
        dq = float(np.linalg.norm(np.angle(np.exp(1j * (q[arm] - home)))))
        cands.append(RingCandidate(tuple(p), True, q, d, dq, d + w * dq * dq, None if ins is None else bool(ins)))
    feasible = [c for c in cands if c.feasible]
    best = min(feasible, key=lambda c: c.score) if feasible else None
    return RingChoice(best, cands)
