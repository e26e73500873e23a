"""Fine-resolution verification of a reference path in the Drake twin: every state at most
``verify_step`` (m, base translation and torso) and ``verify_step_angle`` (rad, any revolute
joint, base yaw included) from the next is checked, waypoints included."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mpahrl.planning.reference_path import interpolate
from mpahrl.geometry import wrap_angle


@dataclass
class VerifyResult:
    ok: bool
    checks: int
    first_bad: int | None = None  # index of the segment (waypoint i -> i+1) holding the first invalid state
    bad_q: np.ndarray | None = None


def segment_steps(spec, a: np.ndarray, b: np.ndarray, step: float, step_angle: float) -> int:
    """Number of sub-steps so that no joint moves more than its allowance per sub-step."""
    d = np.abs(np.asarray(b, dtype=np.float64) - a)
    d[2] = abs(wrap_angle(float(b[2] - a[2])))
    lin = spec.prismatic_mask
    n_xy = float(np.hypot(d[0], d[1])) / step
    n_lin = float(np.max(d[lin & ~np.isin(np.arange(len(d)), (0, 1))], initial=0.0)) / step
    n_ang = float(np.max(d[~lin], initial=0.0)) / step_angle
    return max(1, math.ceil(max(n_xy, n_lin, n_ang) - 1e-9))


def verify_path(
    twin,
    waypoints: np.ndarray,
    step: float,
    step_angle: float,
    deadline: float | None = None,
    tolerance: float = 0.0,
) -> VerifyResult:
    """Check every state of the densified path; stop at the first invalid one (a penetration
    at most ``tolerance`` m deep does not count: see ``PlannerConfig.verify_tolerance``)."""
    import time

    spec = twin.spec
    checks = 0
    for i in range(len(waypoints)):
        a = waypoints[i]
        if i == 0:
            states = a[None]
        else:
            p = waypoints[i - 1]
            n = segment_steps(spec, p, a, step, step_angle)
            states = interpolate(p, a, (np.arange(1, n + 1, dtype=np.float64) / n)[:, None], 2)
        for q in states:
            checks += 1
            twin.set_robot_q(q, validate=False)
            if twin.has_collisions(tolerance):
                return VerifyResult(False, checks, max(i - 1, 0), q)
        if deadline is not None and time.perf_counter() > deadline:
            return VerifyResult(False, checks, None, None)
    return VerifyResult(True, checks)
