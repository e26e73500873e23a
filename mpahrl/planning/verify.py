"""Fine-resolution verification of a reference path in the Drake twin: every state at most
``verify_step`` (m, base translation and torso) and ``verify_step_angle`` (rad, any revolute
joint, base yaw included) from the next is checked, waypoints included.

Along an edge where only the base moves, a checked state's clearance d (the twin's
``scene_clearance``: how far the robot may move rigidly before any checked pair could
collide) also proves the next states whose rigid motion from it is shorter: a point at
horizontal distance rho from the yaw axis moves at most |dxy| + rho |dyaw|, rho up to the
robot's reach R about that axis (``robot_xy_radius``); the self pairs do not change. Those
states need no query of their own, which is most of a Navigate's path in open floor."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mpahrl.planning.reference_path import interpolate
from mpahrl.geometry import wrap_angle
from mpahrl.scene.footprint import robot_xy_radius


CLEARANCE_RANGE = 0.25
"""m: the farthest distance the clearance query looks (its cost grows with it): at most this
much motion is proven by one query."""
CLEARANCE_MARGIN = 1e-4
"""m kept between the motion bound and the clearance (rounding of the transforms)."""
RETRY_AFTER = 4
"""States checked one by one after a clearance that proved fewer than two, before asking again
(near furniture the query costs more than it saves)."""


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


def _rigid_motion(states: np.ndarray, q: np.ndarray, reach: float) -> np.ndarray:
    """Bound on how far any robot point moves from base pose ``q`` to each of ``states``."""
    return np.hypot(states[:, 0] - q[0], states[:, 1] - q[1]) + reach * np.abs(wrap_angle(states[:, 2] - q[2]))


def verify_path(
    twin,
    waypoints: np.ndarray,
    step: float,
    step_angle: float,
    deadline: float | None = None,
    tolerance: float = 0.0,
    clearance_skip: bool = True,
) -> VerifyResult:
    """Check every state of the densified path; stop at the first invalid one (a penetration
    at most ``tolerance`` m deep does not count: see ``PlannerConfig.verify_tolerance``).
    ``clearance_skip``: states proven by a checked state's clearance on base-only edges are not
    queried (the module docstring); False queries every state. ``checks`` counts the queries
    (collision and clearance)."""
    import time

    spec = twin.spec
    checks = 0
    reach: dict[bytes, float] = {}  # per configuration of the joints other than the base
    for i in range(len(waypoints)):
        a = waypoints[i]
        if i == 0:
            states = a[None]
        else:
            p = waypoints[i - 1]
            n = segment_steps(spec, p, a, step, step_angle)
            states = interpolate(p, a, (np.arange(1, n + 1, dtype=np.float64) / n)[:, None], 2)
        base_only = clearance_skip and i > 0 and np.array_equal(p[3:], a[3:])
        k, wait = 0, 0
        while k < len(states):
            q = states[k]
            checks += 1
            twin.set_robot_q(q, validate=False)
            if twin.has_collisions(tolerance):
                return VerifyResult(False, checks, max(i - 1, 0), q)
            k += 1
            if not base_only or k == len(states):
                continue
            if wait > 0:
                wait -= 1
                continue
            d = twin.scene_clearance(CLEARANCE_RANGE)
            checks += 1
            if d is None:
                base_only = False
                continue
            key = q[3:].tobytes()
            if key not in reach:
                reach[key] = robot_xy_radius(twin)  # about base_link's origin, the yaw axis
            free = _rigid_motion(states[k:], q, reach[key]) < d - CLEARANCE_MARGIN
            proven = len(free) if free.all() else int(np.argmin(free))  # the motion grows along the edge
            k += proven
            if proven < 2:
                wait = RETRY_AFTER
        if deadline is not None and time.perf_counter() > deadline:
            return VerifyResult(False, checks, None, None)
    return VerifyResult(True, checks)
