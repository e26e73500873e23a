"""The kinematic candidates of G_r: every (base pose, canonical table solution) pair that
reaches the target, before any geometry test.

A table slot (family table, beta, solution k) reaches the target from a base pose when the
target's distance from the pan axis falls in a solved rho cell, the pan angle that turns the
solution onto the target is within limits and (handles) the approach azimuth is allowed.
:func:`enumerate_candidates` lists them in the order the membership proof tries them; they
depend on the robot, the target and the build parameters only, so :func:`grid_candidates`
keeps those of a whole grid for later builds and updates of the same target.
"""

from __future__ import annotations

import json
from collections import OrderedDict
from dataclasses import asdict, dataclass

import numpy as np

from mpahrl.geometry import wrap_angle
from mpahrl.ik.arm_kinematics import ArmChain
from mpahrl.ik.targets import ApproachFamily, GraspTarget, closing_roll_error

PAN = "shoulder_pan_joint"
ROLL = "wrist_roll_joint"


def _closing_roll(chain: ArmChain, q: np.ndarray, closing: str) -> np.ndarray:
    """wrist_roll offsets aligning the finger closing axis (gripper y) as ``closing`` asks."""
    if closing in ("any", "world"):  # "world": turned per candidate (see _roll_to_closing)
        return np.zeros(len(q))
    _, R = chain.forward(q)
    y_z, z_z = R[:, 2, 1], R[:, 2, 2]
    if closing == "vertical":
        return np.arctan2(z_z, y_z)
    return np.arctan2(-y_z, z_z)


@dataclass
class _Slot:
    """The poses from which one table slot (family table, beta, solution k) reaches the
    target, before any geometry test: ``idx`` into the poses, the slot's canonical solutions
    ``qc`` (n_rho, 8) with the closing roll applied and their link ``frames`` (P, R of
    ``ArmChain.link_frames``), each pose's rho ``cell``, pan angle ``pan`` and ``dpan`` (the
    turn from the canonical solution)."""

    idx: np.ndarray
    qc: np.ndarray
    frames: tuple
    cell: np.ndarray
    pan: np.ndarray
    dpan: np.ndarray
    family: ApproachFamily = None  # the target's family the slot serves


def reach_slots(chain: ArmChain, tables: list, target: GraspTarget, poses: np.ndarray):
    """Every table slot with the poses it reaches the target from: rho in range, pan within
    limits, handle approach azimuth allowed (kinematics only: no geometry)."""
    ipan = chain.names.index(PAN)
    pan_lo, pan_hi = chain.lower[ipan], chain.upper[ipan]
    sx, sy = chain.pan_axis_xy()
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    dx, dy = target.position[0] - poses[:, 0], target.position[1] - poses[:, 1]
    bx, by = c * dx + s * dy - sx, -s * dx + c * dy - sy  # target relative to the pan axis, base frame
    rho = np.hypot(bx, by)
    theta = np.arctan2(by, bx)
    for tab, fam in zip(tables, target.families):
        ir = np.rint((rho - tab.rho[0]) / (tab.rho[1] - tab.rho[0])).astype(np.int64)
        sel = np.flatnonzero((ir >= 0) & (ir < len(tab.rho)))  # the poses within the table's rho range
        irc, th, yaw = ir[sel], theta[sel], poses[sel, 2]
        for ib, beta in enumerate(tab.beta):
            for k in range(tab.ok.shape[2]):
                okk = tab.ok[irc, ib, k]
                delta = tab.delta[irc, ib, k]
                pan = th - delta + tab.q[irc, ib, k, ipan]
                okk &= (pan >= pan_lo) & (pan <= pan_hi)
                if tab.family.mode == "azimuth":
                    world_az = beta + delta + yaw + pan
                    okk &= np.abs(wrap_angle(world_az - tab.family.azimuth)) <= tab.family.half_width
                hit = np.flatnonzero(okk)
                if hit.size == 0:
                    continue
                if not tab.slots:
                    _fill_slots(chain, tab)
                qc, frames = tab.slots[ib, k]
                cell = irc[hit]
                yield _Slot(sel[hit], qc, frames, cell, pan[hit], pan[hit] - tab.q[cell, ib, k, ipan], fam)


@dataclass(frozen=True)
class SlotRef:
    """A table slot's canonical solutions ``qc`` (n_rho, 8), their link ``frames`` and the
    target's family it serves (what a candidate needs besides its own numbers)."""

    qc: np.ndarray
    frames: tuple
    family: ApproachFamily | None
    ipan: int  # index of the pan joint in the arm configuration
    iroll: int  # index of the wrist roll


@dataclass
class Candidates:
    """Candidates of some poses in the order the membership proof tries them: by pose, then
    nearest to the rest configuration first. A pose's ranks depend on that pose alone, so the
    candidates of any subset of poses (:meth:`of_poses`) rank as a list of just them would."""

    pose: np.ndarray  # (n,) index into the poses
    pan: np.ndarray  # (n,) pan angle
    dpan: np.ndarray  # (n,) turn from the slot's canonical solution
    slot: np.ndarray  # (n,) index into ``slots``
    cell: np.ndarray  # (n,) rho cell of the slot
    rank: np.ndarray  # (n,) position within the pose's candidates
    count: np.ndarray  # (n_poses,) candidates per pose
    yaw: np.ndarray  # (n_poses,) base yaw of each pose
    slots: list  # SlotRef per slot index

    def of_poses(self, keep: np.ndarray) -> tuple["Candidates", np.ndarray]:
        """(the candidates of the poses where ``keep`` (n_poses,) is True, those poses
        renumbered in order; the indices of those candidates here)."""
        keep = np.asarray(keep, dtype=bool)
        new_index = np.cumsum(keep) - 1
        j = np.flatnonzero(keep[self.pose])
        sub = Candidates(
            new_index[self.pose[j]],
            self.pan[j],
            self.dpan[j],
            self.slot[j],
            self.cell[j],
            self.rank[j],
            self.count[keep],
            self.yaw[keep],
            self.slots,
        )
        return sub, j

    def arm_q(self, j: np.ndarray | None = None) -> np.ndarray:
        """(len(j), 8) arm configurations of candidates ``j`` (all by default): the slot's
        canonical solution at the candidate's cell, turned by the pan, with the closing roll
        of world-aligned families. Elementwise, so the same numbers for any batch."""
        j = np.arange(len(self.pose)) if j is None else np.asarray(j)
        nq = self.slots[0].qc.shape[1] if self.slots else 8
        out = np.empty((len(j), nq))
        order = np.argsort(self.slot[j], kind="stable")
        js = j[order]
        for pos in np.split(np.arange(len(js)), np.flatnonzero(np.diff(self.slot[js])) + 1):
            if pos.size == 0:
                continue
            seg = js[pos]
            sl = self.slots[self.slot[seg[0]]]
            out[order[pos]] = _slot_q(sl, self.cell[seg], self.pan[seg], self.yaw[self.pose[seg]] + self.dpan[seg])
        return out


def _slot_q(sl: SlotRef, cell: np.ndarray, pan: np.ndarray, turn: np.ndarray) -> np.ndarray:
    """Arm configurations of slot ``sl`` at rho ``cell``, ``pan`` and base yaw + dpan ``turn``."""
    qa = sl.qc[cell].copy()
    qa[:, sl.ipan] = pan
    if sl.family is not None and sl.family.closing == "world":
        qa = _roll_to_closing(qa, sl.frames[1][cell, -1], turn, sl.iroll, sl.family.closing_azimuth)
    return qa


def enumerate_candidates(chain: ArmChain, tables: list, target: GraspTarget, poses: np.ndarray) -> Candidates:
    """The candidates of ``poses`` (n, 3), ordered as the membership proof tries them."""
    ipan, iroll = chain.names.index(PAN), chain.names.index(ROLL)
    rest = chain.spec.rest_qpos[chain.index_in_q]
    parts, slots = [], []
    for sl in reach_slots(chain, tables, target, poses):
        ref = SlotRef(sl.qc, sl.frames, sl.family, ipan, iroll)
        qa = _slot_q(ref, sl.cell, sl.pan, poses[sl.idx, 2] + sl.dpan)
        dq = np.linalg.norm(qa - rest, axis=1)
        parts.append((sl.idx, sl.pan, sl.dpan, np.full(len(sl.idx), len(slots), dtype=np.int32), sl.cell, dq))
        slots.append(ref)
    yaw = np.asarray(poses[:, 2], dtype=np.float64)
    if not parts:
        z = np.zeros(0, dtype=np.int64)
        return Candidates(z, np.zeros(0), np.zeros(0), z, z, z, np.zeros(len(poses), np.int64), yaw, [])
    pose, pan, dpan, slot, cell, dq = (np.concatenate(a) for a in zip(*parts))
    order = np.lexsort((dq, pose))
    pose, pan, dpan, slot, cell = pose[order], pan[order], dpan[order], slot[order], cell[order]
    count = np.bincount(pose, minlength=len(poses))
    start = np.cumsum(count) - count
    rank = (np.arange(len(pose)) - start[pose]).astype(np.int32)
    return Candidates(pose, pan, dpan, slot, cell.astype(np.int32), rank, count, yaw, slots)


GRID_CANDIDATES_KEPT = 4
"""Whole-grid candidate lists kept in this process (36 B per candidate: ~27 MB for a target on
a table, 750 k candidates)."""
_GRID_CANDIDATES: "OrderedDict[str, Candidates]" = OrderedDict()


def grid_candidates(chain: ArmChain, tables: list, target: GraspTarget, cfg, base_height: float) -> Candidates:
    """The candidates of every pose of ``cfg.grid`` around ``target``: kinematics only, so kept
    per (robot, target, build parameters, base height) for the next build or update."""
    from mpahrl.region_goal.storage import robot_model_hash

    key = json.dumps(
        [robot_model_hash(), _target_key(target), asdict(cfg), round(float(base_height), 6)], sort_keys=True
    )
    hit = _GRID_CANDIDATES.get(key)
    if hit is None:
        hit = enumerate_candidates(chain, tables, target, cfg.grid(target.position[:2]).all_poses())
        _GRID_CANDIDATES[key] = hit
        while len(_GRID_CANDIDATES) > GRID_CANDIDATES_KEPT:
            _GRID_CANDIDATES.popitem(last=False)
    else:
        _GRID_CANDIDATES.move_to_end(key)
    return hit


def _target_key(target: GraspTarget) -> list:
    return [target.name, list(map(float, target.position)), [asdict(f) for f in target.families]]


def forget_candidates() -> None:
    """Drop the kept candidate lists (the next build enumerates them again)."""
    _GRID_CANDIDATES.clear()


def _fill_slots(chain: ArmChain, tab) -> None:
    """Every slot's canonical solutions (pan of the table, for every rho cell) with the closing
    roll applied, and their link frames: in one batch (per-slot calls cost more in overhead
    than in arithmetic)."""
    iroll = chain.names.index(ROLL)
    nr, nb, S, nq = tab.q.shape
    Q = tab.q.reshape(-1, nq)
    qc = Q.copy()
    qc[:, iroll] = wrap_angle(qc[:, iroll] + _closing_roll(chain, Q, tab.family.closing))
    P, R = chain.link_frames(qc)
    qc, P, R = qc.reshape(nr, nb, S, nq), P.reshape(nr, nb, S, *P.shape[1:]), R.reshape(nr, nb, S, *R.shape[1:])
    for ib in range(nb):
        for k in range(S):
            tab.slots[ib, k] = (qc[:, ib, k], (P[:, ib, k], R[:, ib, k]))


def _roll_to_closing(qa: np.ndarray, R_tcp: np.ndarray, turn: np.ndarray, iroll: int, closing_azimuth: float):
    """``qa`` (n, 8) with the wrist roll turned so that the closing axis of each top-down
    gripper lies along the world azimuth ``closing_azimuth``: about the approach axis, so the
    TCP stays where it is. ``R_tcp`` (n, 3, 3): the TCP frames in base_link before the pan
    turned by ``turn`` (n,) more, with the base yaw, about the vertical. Of the two turns the
    one that lands closer (the approach may be tilted a few degrees). The roll joint turns
    about the gripper's x axis, so a roll e moves the closing axis (gripper y) to
    cos e y + sin e z: no kinematics needed."""
    y, z = R_tcp[:, :, 1], R_tcp[:, :, 2]

    def roll_error(e):  # of the closing axes after a roll e, turned into the world
        y_e = np.cos(e)[:, None] * y + np.sin(e)[:, None] * z
        c, s = np.cos(turn), np.sin(turn)
        y_w = np.stack([c * y_e[:, 0] - s * y_e[:, 1], s * y_e[:, 0] + c * y_e[:, 1], y_e[:, 2]], axis=1)
        return closing_roll_error(y_w, closing_azimuth)

    err = roll_error(np.zeros(len(qa)))
    best, best_res = qa, np.full(len(qa), np.inf)
    for sign in (1.0, -1.0):
        q = qa.copy()
        q[:, iroll] = wrap_angle(q[:, iroll] + sign * err)
        res = np.abs(roll_error(sign * err))
        better = res < best_res
        best = np.where(better[:, None], q, best)
        best_res = np.minimum(res, best_res)
    return best
