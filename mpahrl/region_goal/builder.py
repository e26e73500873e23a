"""Build G_r densely and analytically: a canonical reachability table, inverted per target,
then every candidate pose confirmed by Drake.

Why it is fast: with the shoulder-pan joint at 0, the arm reaches a target at distance rho
from the pan axis, at height z, with the approach families of :mod:`mpahrl.ik.targets`.
Turning the pan joint by theta turns that solution rigidly about the (vertical) pan axis, so
for *any* base pose the question "can the arm reach the target" reduces to a lookup at
(rho, z) plus "is theta within the pan limits" (and, for handles, "is the approach azimuth
within the allowed range"). The table is solved once per target height by batched IK
(:mod:`mpahrl.ik.batched_ik`, 1 cm in rho, so the lookup is off by <= 5 mm). Each candidate
pose is then confirmed by Drake: the full 15-D configuration is set in the scene twin, the
TCP must be within ``tol_pos`` / ``tol_ang`` of the target and the robot collision-free (the
gripper may touch the target body). Only confirmed poses enter G_r.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from mpahrl.ik import batched_ik
from mpahrl.ik.arm_kinematics import ArmChain
from mpahrl.ik.targets import ApproachFamily, GraspTarget
from mpahrl.region_goal.region import RegionGoal, RegionGrid
from mpahrl.scene.footprint import BASE_INSCRIBED_RADIUS, BASE_SLICE_Z, base_blocked  # noqa: F401  (re-exported)

PAN = "shoulder_pan_joint"
ROLL = "wrist_roll_joint"
HANDLE_BETAS = np.deg2rad([-60.0, -30.0, 0.0, 30.0, 60.0])
"""Approach azimuths (relative to the arm's pan direction) tabulated for handle families."""
BEARING_STEPS = np.deg2rad([8.0, 16.0, 24.0, 36.0, 50.0, 65.0])
"""Target bearings (about the pan axis, relative to the arm's pan direction) tabulated: the
arm can reach sideways (upper-arm roll + elbow), which matters near the pan limits and when
the straight-ahead solution collides."""


@dataclass(frozen=True)
class RegionBuildConfig:
    half_size: float = 2.0
    res: float = 0.05
    n_yaw: int = 36
    rho_step: float = 0.01
    rho_min: float = 0.05
    rho_max: float = 1.25
    n_seeds: int = 8
    fill_rounds: int = 3
    ik_iters: int = 80
    tol_pos: float = 0.01
    tol_ang: float = math.radians(5.0)
    max_solutions: int = 4
    finger_opening: float = 0.045
    seed: int = 0

    def grid(self, center) -> RegionGrid:
        return RegionGrid((float(center[0]), float(center[1])), self.half_size, self.res, self.n_yaw)


@dataclass
class _Table:
    """Canonical solutions: q[cell, k] (8,) with pan = 0, ok[cell, k]; beta[k] approach azimuth."""

    family: ApproachFamily
    rho: np.ndarray
    q: np.ndarray  # (n_rho, n_beta, S, 8), S = seeds x bearing offsets
    ok: np.ndarray  # (n_rho, n_beta, S)
    beta: np.ndarray  # (n_beta,)
    delta: np.ndarray  # (S,) bearing offset of each solution slot


def _closing_roll(chain: ArmChain, q: np.ndarray, closing: str) -> np.ndarray:
    """wrist_roll offsets aligning the finger closing axis (gripper y) as ``closing`` asks."""
    if closing == "any":
        return np.zeros(len(q))
    _, R = chain.forward(q)
    y_z, z_z = R[:, 2, 1], R[:, 2, 2]
    if closing == "vertical":
        return np.arctan2(z_z, y_z)
    return np.arctan2(-y_z, z_z)


_TABLES: dict[tuple, _Table] = {}


def build_table(chain: ArmChain, family: ApproachFamily, z: float, cfg: RegionBuildConfig) -> _Table:
    """The canonical reachability table of ``family`` at height ``z`` (base frame), memoised
    per process: targets at the same height (objects on one table) share it."""
    key = (family, round(z, 4), cfg.rho_step, cfg.rho_min, cfg.rho_max, cfg.n_seeds, cfg.fill_rounds,
           cfg.ik_iters, cfg.seed)
    if key not in _TABLES:
        _TABLES[key] = _solve_table(chain, family, z, cfg)
    return _TABLES[key]


def _solve_table(chain: ArmChain, family: ApproachFamily, z: float, cfg: RegionBuildConfig) -> _Table:
    rng = np.random.default_rng([cfg.seed, int(round(z * 1000))])
    rest = chain.spec.rest_qpos[chain.index_in_q]
    lo = np.where(np.isfinite(chain.lower), chain.lower, -math.pi)
    hi = np.where(np.isfinite(chain.upper), chain.upper, math.pi)
    seeds = np.stack([rest] + [rng.uniform(lo, hi) for _ in range(cfg.n_seeds - 1)])
    ipan, iroll = chain.names.index(PAN), chain.names.index(ROLL)
    seeds[:, ipan] = 0.0
    seeds[:, iroll] = 0.0
    free = np.ones(len(chain.names), dtype=bool)
    free[[ipan, iroll]] = False
    rho = np.arange(cfg.rho_min, cfg.rho_max + 1e-9, cfg.rho_step)
    betas = HANDLE_BETAS if family.mode == "azimuth" else np.zeros(1)
    sx, sy = chain.pan_axis_xy()
    nr, nb = len(rho), len(betas)
    mode = {"down": "down", "horizontal": "horizontal", "azimuth": "dir"}[family.mode]

    def problems(delta: float, cells: np.ndarray, n_per_cell: int):
        r, b = cells[:, 0], cells[:, 1]
        P = np.zeros((len(cells), 3))
        P[:, 0] = sx + rho[r] * math.cos(delta)
        P[:, 1] = sy + rho[r] * math.sin(delta)
        P[:, 2] = z
        P = np.repeat(P, n_per_cell, axis=0)
        if family.mode == "down":
            return P, batched_ik.DOWN
        if family.mode == "horizontal":
            return P, None
        ang = np.repeat(betas[b] + delta, n_per_cell)
        return P, np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], axis=1)

    def solve(delta, cells, Q0, n_per_cell):
        P, D = problems(delta, cells, n_per_cell)
        return batched_ik.solve(chain, P, mode, Q0, D, free=free, iters=cfg.ik_iters, tol_pos=2e-3, tol_ang=math.radians(1.0))

    cells = np.array([(r, b) for r in range(nr) for b in range(nb)])
    S0 = len(seeds)
    res = solve(0.0, cells, np.tile(seeds, (len(cells), 1)), S0)
    q0 = res.q.reshape(nr, nb, S0, -1)
    ok0 = res.ok.reshape(nr, nb, S0)
    # continuation in rho: failed cells restart from the nearest solved cell's solution
    for _ in range(cfg.fill_rounds):
        any_ok = ok0.any(axis=2)
        todo, solved = np.argwhere(~any_ok), np.argwhere(any_ok)
        if len(todo) == 0 or len(solved) == 0:
            break
        seeds_f = []
        for r, b in todo:
            pool = solved[solved[:, 1] == b] if np.any(solved[:, 1] == b) else solved
            nr_i, nb_i = pool[np.argmin(np.abs(pool[:, 0] - r))]
            seeds_f.append(q0[nr_i, nb_i, np.argmax(ok0[nr_i, nb_i])])
        rf = solve(0.0, todo, np.stack(seeds_f), 1)
        if not rf.ok.any():
            break
        for (r, b), qq, k in zip(todo, rf.q, rf.ok):
            if k:
                q0[r, b, 0], ok0[r, b, 0] = qq, True
    # continuation in the bearing offset: reach sideways, step by step from straight ahead
    slots_q, slots_ok, slots_delta = [q0], [ok0], [np.zeros(S0)]
    for sign in (1.0, -1.0):
        prev_q, prev_ok = q0, ok0
        for d in BEARING_STEPS:
            best = np.argmax(prev_ok, axis=2)
            seed_q = np.take_along_axis(prev_q, best[:, :, None, None], axis=2)[:, :, 0]
            has = prev_ok.any(axis=2)
            r = solve(sign * d, cells, seed_q.reshape(-1, seed_q.shape[-1]), 1)
            qd = r.q.reshape(nr, nb, 1, -1)
            okd = (r.ok.reshape(nr, nb) & has.reshape(nr, nb))[:, :, None]
            slots_q.append(qd)
            slots_ok.append(okd)
            slots_delta.append(np.array([sign * d]))
            prev_q, prev_ok = qd, okd
    return _Table(family, rho, np.concatenate(slots_q, axis=2), np.concatenate(slots_ok, axis=2), betas,
                  np.concatenate(slots_delta))


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def build_region(twin, target: GraspTarget, cfg: RegionBuildConfig = RegionBuildConfig(), base_height: float = 0.0,
                 chain: ArmChain | None = None) -> RegionGoal:
    """G_r of ``target`` in the twin's current state (articulations, held object)."""
    t0 = time.perf_counter()
    chain = chain or ArmChain(twin.spec)
    spec = twin.spec
    grid = cfg.grid(target.position[:2])
    z = float(target.position[2]) - base_height
    tables = [build_table(chain, f, z, cfg) for f in target.families]
    t_table = time.perf_counter() - t0

    poses = grid.all_poses()
    ipan, iroll = chain.names.index(PAN), chain.names.index(ROLL)
    pan_lo, pan_hi = chain.lower[ipan], chain.upper[ipan]
    sx, sy = chain.pan_axis_xy()
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    dx, dy = target.position[0] - poses[:, 0], target.position[1] - poses[:, 1]
    bx, by = c * dx + s * dy - sx, -s * dx + c * dy - sy  # target relative to the pan axis, base frame
    rho = np.hypot(bx, by)
    theta = np.arctan2(by, bx)

    # the base cannot stand where its inscribed disc meets an obstacle (exact, conservative)
    free_base = ~base_blocked(poses[:, :2], twin.upright_box_slices(BASE_SLICE_Z + base_height))
    # candidate (pose, table entry) pairs: rho in range, pan within limits, approach allowed
    cand_pose, cand_q = [], []
    for tab in tables:
        ir = np.rint((rho - tab.rho[0]) / (tab.rho[1] - tab.rho[0])).astype(np.int64)
        in_range = (ir >= 0) & (ir < len(tab.rho))
        irc = np.clip(ir, 0, len(tab.rho) - 1)
        for ib, beta in enumerate(tab.beta):
            for k in range(tab.ok.shape[2]):
                okk = tab.ok[irc, ib, k] & in_range & free_base
                pan = theta - tab.delta[k] + tab.q[irc, ib, k, ipan]
                okk &= (pan >= pan_lo) & (pan <= pan_hi)
                if tab.family.mode == "azimuth":
                    world_az = beta + tab.delta[k] + poses[:, 2] + pan
                    okk &= np.abs(_wrap(world_az - tab.family.azimuth)) <= tab.family.half_width
                idx = np.flatnonzero(okk)
                if idx.size == 0:
                    continue
                qa = tab.q[irc[idx], ib, k].copy()
                qa[:, ipan] = pan[idx]
                qa[:, iroll] = _wrap(qa[:, iroll] + _closing_roll(chain, tab.q[irc[idx], ib, k], tab.family.closing))
                cand_pose.append(idx)
                cand_q.append(qa)
    mask = np.zeros(len(poses), dtype=bool)
    q_members: dict[int, np.ndarray] = {}
    n_checked = 0
    if cand_pose:
        pose_idx = np.concatenate(cand_pose)
        qa_all = np.concatenate(cand_q)
        rest = spec.rest_qpos
        dq = np.linalg.norm(qa_all - rest[chain.index_in_q], axis=1)
        order = np.lexsort((dq, pose_idx))  # per pose, the solution closest to rest first
        tries: dict[int, int] = {}
        q_full = rest.copy()
        ix, iy, iyaw = (spec.index(j) for j in ("root_x_axis_joint", "root_y_axis_joint", "root_z_rotation_joint"))
        fingers = spec.indices(("l_gripper_finger_joint", "r_gripper_finger_joint"))
        X_tcp = twin.plant.GetFrameByName("tcp", twin.robot)
        base_group = twin.base_group_bodies()
        with twin.allow_gripper_contact(target.ignore_bodies):
            for j in order:
                pi = int(pose_idx[j])
                if mask[pi] or tries.get(pi, 0) >= cfg.max_solutions:
                    continue
                tries[pi] = tries.get(pi, 0) + 1
                q = q_full.copy()
                q[[ix, iy, iyaw]] = poses[pi]
                q[chain.index_in_q] = qa_all[j]
                q[fingers] = cfg.finger_opening
                twin.set_robot_q(q, validate=False)
                n_checked += 1
                X = X_tcp.CalcPoseInWorld(twin.plant_context)
                if np.linalg.norm(X.translation() - target.p) > cfg.tol_pos:
                    continue
                if not _approach_ok(X.rotation().matrix()[:, 0], target, cfg.tol_ang):
                    continue
                if twin.has_collisions():
                    if tries[pi] == 1 and any(kind == "robot-scene" and a in base_group for kind, a, _, _ in twin.penetrations()):
                        tries[pi] = cfg.max_solutions  # the base itself collides: no arm solution can help
                    continue
                mask[pi] = True
                q_members[pi] = q
    members = np.flatnonzero(mask)
    q_arr = np.stack([q_members[i] for i in members]).astype(np.float32) if len(members) else np.zeros((0, spec.nq), np.float32)
    reason = ""
    if not len(members):
        if not cand_pose:
            reason = (f"target {target.name} at {np.round(target.p, 3).tolist()} is out of the arm's reach from every base "
                      f"pose in the {2 * cfg.half_size:.0f} m window (no IK solution at height {z:.2f} m)")
        else:
            reason = (f"target {target.name}: {n_checked} kinematically reachable base poses were all in collision "
                      "(target inside or behind an obstacle?)")
    meta = {
        "seconds": {"table": t_table, "total": time.perf_counter() - t0},
        "n_candidates": int(len(np.unique(np.concatenate(cand_pose)))) if cand_pose else 0,
        "n_drake_checks": n_checked,
        "config": asdict(cfg),
    }
    return RegionGoal(grid, mask.reshape(grid.n_xy, grid.n_xy, grid.n_yaw), q_arr,
                      {"name": target.name, "kind": target.kind, "position": list(target.position),
                       "families": [asdict(f) for f in target.families], "ignore_bodies": list(target.ignore_bodies)},
                      reason, meta)


def _approach_ok(x_axis: np.ndarray, target: GraspTarget, tol: float) -> bool:
    for f in target.families:
        if f.mode == "down":
            if math.acos(min(1.0, max(-1.0, -x_axis[2]))) <= tol:
                return True
        elif f.mode == "horizontal":
            if abs(math.asin(min(1.0, max(-1.0, x_axis[2])))) <= tol:
                return True
        else:
            if abs(math.asin(min(1.0, max(-1.0, x_axis[2])))) <= tol:
                az = math.atan2(x_axis[1], x_axis[0])
                if abs(_wrap(az - f.azimuth)) <= f.half_width + tol:
                    return True
    return False
