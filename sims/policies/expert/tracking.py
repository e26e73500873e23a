"""Tracking zeta with the RL action space: the base drives its differential-drive edges (turn in
place, drive, turn to the final yaw), the torso and arm follow joint targets with deltas."""

from __future__ import annotations

import math

import numpy as np
import torch

from mpahrl.geometry import wrap_angle
from mpahrl.robot.fetch_spec import ACTION_LAYOUT, BASE_SPEED_LIMITS
from mpahrl.robot.joint_servo import servo_deltas
from sims.policies.expert.phases import ExpertState

V_MAX, W_MAX = BASE_SPEED_LIMITS
"""Base speed (m/s) and yaw rate (rad/s) at a normalised action of 1."""
BASE_NEAR = 0.05
"""Within this distance (m) of a base waypoint the base stops turning towards it."""
ARM_LOOKAHEAD = 0.2
"""Largest joint difference (rad, max over joints) from the arm to the waypoint it pursues."""
ARM_EARLY_DIST = 0.3
"""m from the base's last waypoint within which a Close's arm starts along zeta."""
ARM_EARLY_YAW = 0.3
"""rad of the last turn that may be left when it does."""
I_GAIN, I_SUM_MAX, I_BAND = 0.3, 0.1, 0.03
"""Integral action of precise joint moves: gain per step, the bound of the summed error (rad)
per joint, and the error (rad, max over joints) below which it sums."""


def base_waypoints(wp: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """(base waypoints, carry per waypoint, number of zeta waypoints of the base stage) from
    zeta's (n, 15) waypoints. Turns in place are implied by driving to the next position, so
    only the positions and the final yaw are kept (the yaw of a drive's end is its heading).
    The carry is the distance the base may keep its speed past a waypoint: the next edge's
    length where the path bends by less than 0.5 rad there, 0 at a sharp bend or a cusp."""
    moving = np.flatnonzero(np.any(np.abs(np.diff(wp[:, :3], axis=0)) > 1e-9, axis=1))
    n_base = int(moving[-1]) + 2 if len(moving) else 1
    base = wp[:n_base, :3]
    keep = [0] + [
        i for i in range(1, len(base)) if np.hypot(*(base[i, :2] - base[i - 1, :2])) > 1e-6 or i == len(base) - 1
    ]
    base_wp = base[keep]
    seg = np.diff(base_wp[:, :2], axis=0)
    carry = np.zeros(len(base_wp))
    for i in range(1, len(seg)):
        n0, n1 = np.linalg.norm(seg[i - 1]), np.linalg.norm(seg[i])
        if n0 > 1e-6 and n1 > 1e-6 and float(seg[i - 1] @ seg[i]) / (n0 * n1) > math.cos(0.5):
            carry[i] = n1
    return base_wp, carry, n_base


def turn(e: float) -> float:
    """Normalised yaw rate for heading error ``e``: the base's rotation follows its command
    within a control step, so gain 8 removes ~40 % of the error per step without overshoot."""
    return float(np.clip(8.0 * e, -W_MAX, W_MAX) / W_MAX)


def planned_way(e: float, remaining: float) -> float:
    """Heading error ``e`` (wrapped) as the turn zeta makes: ``e`` plus the whole turns that bring
    it nearest to ``remaining``, the rest of zeta's (unwrapped) turn from the base's unwrapped
    yaw. Zeta may turn the long way round (furniture); a base pushed past its heading is turned
    back, not sent round again."""
    return e + 2 * math.pi * round((remaining - e) / (2 * math.pi))


def track_yaw(st: ExpertState, q: np.ndarray) -> None:
    """The base's unwrapped yaw, from the wrapped joint reading of each step."""
    st.yaw_u += float(wrap_angle(q[2] - st.yaw_seen))
    st.yaw_seen = float(q[2])


def base_action(base_wp: np.ndarray, carry: np.ndarray, st: ExpertState, q: np.ndarray) -> tuple[np.ndarray, bool]:
    """(v, w) normalised towards base waypoint ``st.bi``; True when the last is reached.

    Far from the waypoint: drive to its position along the line to it (forwards or backwards,
    turning in place first when far off, both as zeta does: near furniture the planner may have
    picked the longer turn), braking only where the path bends sharply. An intermediate
    waypoint is passed within ``BASE_NEAR``. Within ``BASE_NEAR`` of the last: no more turning
    towards the point (a few centimetres off, its bearing is arbitrary and chasing it makes the
    base circle): drive along the current heading to the point's projection while turning to
    the waypoint's yaw; the sideways rest is left to the arm. On zeta's differential-drive
    edges this is exactly the planned motion."""
    if st.bi >= len(base_wp):
        return np.zeros(2), True
    tgt = base_wp[st.bi]
    x, y, yaw = q[:3]
    d = tgt[:2] - np.array([x, y])
    dist = float(np.hypot(*d))
    last = st.bi == len(base_wp) - 1
    if not last and dist <= BASE_NEAR:  # an intermediate waypoint: pass it, its yaw is the next edge's business
        st.bi += 1
        return base_action(base_wp, carry, st, q)
    if dist > BASE_NEAR:
        heading = math.atan2(d[1], d[0])
        sign = 1.0 if math.cos(heading - tgt[2]) >= 0.0 else -1.0  # forwards or backwards as zeta drives it
        e = wrap_angle(heading + (0.0 if sign > 0 else math.pi) - yaw)
        if abs(e) > 0.5:  # turn in place first, the way zeta turns
            return np.array([0.0, turn(planned_way(e, tgt[2] - st.yaw_u))]), False
        # no braking before a gentle bend; slower the further off the line (the forward velocity
        # lags its command by ~3 steps, so full speed while turning drifts off zeta)
        v = sign * min(3.0 * (dist + carry[st.bi]), 1.0) * math.cos(e) * (1.0 - abs(e))
        return np.array([v / V_MAX, turn(e)]), False
    along = float(d @ np.array([math.cos(yaw), math.sin(yaw)]))
    e = tgt[2] - st.yaw_u  # what is left of zeta's turn, whichever way it goes
    if abs(along) > 0.01 or abs(e) > 0.015:
        return np.array([np.clip(3.0 * along, -0.3, 0.3) / V_MAX, turn(e)]), False
    st.bi += 1
    return base_action(base_wp, carry, st, q)


class JointServo:
    """Torso + arm delta actions towards joint targets (``cols``: their qpos indices, torso first)."""

    def __init__(self, cols: np.ndarray) -> None:
        self.cols = cols
        self.step = np.r_[ACTION_LAYOUT.body_step, np.full(len(cols) - 1, ACTION_LAYOUT.arm_step)]

    def arm(self, q: np.ndarray) -> np.ndarray:
        return q[self.cols]

    def reached(self, q: np.ndarray, target: np.ndarray, tol: float = 0.03) -> bool:
        return float(np.max(np.abs(q[self.cols] - target))) < tol

    def action(self, st: ExpertState, q: np.ndarray, target: np.ndarray, precise: bool = False) -> np.ndarray:
        """A 13-D action moving the torso and arm along the straight joint line to ``target``
        (scaled as one vector: per-joint clipping would bend the motion off the planned path).

        The delta controllers aim at qpos + delta and gravity is not compensated, so a
        proportional command settles short (~0.01 rad, 1-2 cm at the TCP, enough to close the
        fingers beside a 2 cm bar). ``precise`` adds integral action over the phase's steps."""
        a = np.zeros(ACTION_LAYOUT.dim)
        e = target - q[self.cols]
        if precise and float(np.max(np.abs(e))) < I_BAND:  # near the target only: no wind-up while moving
            st.e_sum = np.clip(st.e_sum + e, -I_SUM_MAX, I_SUM_MAX)
        if precise:
            e = e + I_GAIN * st.e_sum
        u = servo_deltas(torch.from_numpy(e), torch.from_numpy(self.step)).numpy()
        a[ACTION_LAYOUT.body.stop - 1], a[ACTION_LAYOUT.arm] = u[0], u[1:]
        return a
