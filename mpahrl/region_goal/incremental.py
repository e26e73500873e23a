"""Update a G_r for a changed scene instead of rebuilding it.

A pose's membership depends only on its own candidate configurations, tried in a fixed order
(``builder.solve_poses``), and through the geometry tests on the scene around them. A build
keeps its proof's trace (``builder.ProofTrace``): how many candidates each pose's result
depended on and what each of them met. When a few bodies move (an object placed by an earlier
subtask, a door turned), only candidates that come near a moved body, where it was or where
it is now, can meet something else; spheres that *cover* every robot collision geometry
(:class:`RobotCover`) against spheres covering the bodies find them, and whether the body
left or arrived says which outcomes can change. ``update_region`` re-runs just the poses with
such a candidate, re-testing only those candidates, and keeps the rest: the result equals a
full rebuild in the new state (tested on random changes, update after update).
"""

from __future__ import annotations

import time
import weakref
from dataclasses import asdict, dataclass, field

import numpy as np

from mpahrl.errors import ConfigurationError
from mpahrl.ik.arm_kinematics import ArmChain
from mpahrl.ik.cover_tree import robot_geometry_poses
from mpahrl.ik.targets import GraspTarget
from mpahrl.region_goal.builder import (
    BLOCKED,
    COLLIDES,
    COLLIDES_ARM,
    COLLIDES_BASE,
    FREE,
    UNSEEN,
    ProofTrace,
    RegionBuildConfig,
    SolvedPoses,
    arm_spheres,
    keep_prefilter_grid,
    prefilter_grid,
    solve_poses,
    tables_for,
    target_record,
)
from mpahrl.region_goal.candidates import grid_candidates
from mpahrl.region_goal.region import RegionGoal
from mpahrl.scene.bounding_spheres import shape_sphere

PAN_JOINT = "shoulder_pan_joint"

NEAR_MARGIN = 0.005
"""m added to every sphere-sphere test. Every geometry test of the builder depends only on
scene geometry that touches the robot's own geometry: Drake's collision queries, the base disc
(inside the base) and the prefilter (a ball inside a link proven to meet an obstacle point
within its radius), so touching covers is the exact condition; the margin is numerical slack."""


def shape_bounding_sphere(shape) -> tuple[np.ndarray, float]:
    """(centre in the geometry frame, radius) of a sphere containing a Drake shape."""
    bound = shape_sphere(shape)
    if bound is None:
        raise ConfigurationError(
            f"no bounding sphere for a Drake {type(shape).__name__}; add it to bounding_spheres.shape_sphere"
        )
    return bound


def body_spheres(twin, names) -> np.ndarray:
    """(K, 4) world spheres (x, y, z, r) covering every collision geometry of the twin's
    entities ``names`` (movable objects, articulation links) in its current state; an
    articulation name stands for all its links."""
    qo, insp = twin.query_object(), twin.scene_graph.model_inspector()
    rows = []
    for name in names:
        if name in twin.articulations:
            inst = twin.articulations[name]["instance"]
            ents = [twin.plant.get_body(b).name() for b in twin.plant.GetBodyIndices(inst)]
        else:
            ents = [name]
        for e in ents:
            if e not in twin.entities:
                raise ConfigurationError(f"unknown scene body {e!r}: not an object or articulation of the twin")
            for g in twin.entities[e].geometries:
                c, r = shape_bounding_sphere(insp.GetShape(g))
                rows.append((*(qo.GetPoseInWorld(g) @ c), r))
    return np.asarray(rows, dtype=np.float64).reshape(-1, 4)


@dataclass
class RobotCover:
    """One sphere around each robot collision geometry, fixed in the frame of the arm-chain
    link it moves with (``link`` k of ``ArmChain.link_frames``, -1 for the base), with the
    head at rest and the fingers at the builder's opening (the configurations G_r checks)."""

    link: np.ndarray  # (S,)
    center: np.ndarray  # (S, 3) in the link frame (base frame for -1)
    radius: np.ndarray  # (S,)
    _slot_cache: dict = field(default_factory=dict, repr=False)

    @classmethod
    def from_twin(cls, twin, chain: ArmChain, finger_opening: float) -> "RobotCover":
        rows = []
        for g, k, shape, R_LG, p_LG in robot_geometry_poses(twin, chain, finger_opening):
            c, r = shape_bounding_sphere(shape)
            rows.append((k, *(R_LG @ c + p_LG), r))
        a = np.asarray(rows, dtype=np.float64)
        return cls(a[:, 0].astype(np.int64), a[:, 1:4], a[:, 4])

    def reach(self, chain: ArmChain) -> float:
        """A bound (m) on the horizontal distance of any covered point from the base origin
        over every arm configuration (triangle inequality along the chain), to skip far poses."""
        names = [j.name for j in chain.joints]
        after_pan = chain.joints[names.index(PAN_JOINT) + 1 :]
        arm = float(np.linalg.norm(chain.pan_axis_xy())) + sum(
            float(np.linalg.norm(j.origin[:3, 3])) for j in after_pan
        )
        base = self.link < 0
        own = np.linalg.norm(self.center, axis=1) + self.radius
        return max(float(own[base].max(initial=0.0)), arm + float(own[self.link >= 1].max(initial=0.0)))

    def _canonical(self, qc, chain: ArmChain, frames):
        """Cover centres of a table slot's canonical solutions (n_rho, S, 3), arm links relative
        to the pan axis, and per rho cell a bound on the horizontal reach of each group
        (turned with the pan / fixed to the base) from its origin. Cached per slot."""
        key = id(qc)
        hit = self._slot_cache.get(key)
        if hit is not None and hit[0] is qc:
            return hit[1:]
        P, R = frames if frames is not None else chain.link_frames(qc)  # (n_rho, 9, 3), (n_rho, 9, 3, 3)
        arm = self.link >= 0
        C0 = np.broadcast_to(self.center, (len(qc), *self.center.shape)).copy()
        C0[:, arm] = P[:, self.link[arm]] + np.einsum("nsij,sj->nsi", R[:, self.link[arm]], self.center[arm])
        px, py = chain.pan_axis_xy()
        turned = self.link >= 1  # every link after the pan joint turns with it
        C0[:, turned, 0] -= px
        C0[:, turned, 1] -= py
        ext = np.linalg.norm(C0[..., :2], axis=-1) + self.radius  # (n_rho, S)
        reach_t = np.where(turned, ext, 0.0).max(axis=1)
        reach_b = np.where(turned, 0.0, ext).max(axis=1)
        self._slot_cache[key] = (qc, C0, reach_t, reach_b)
        return C0, reach_t, reach_b

    def near(self, qc, cell, dpan, poses, spheres, chain: ArmChain, base_height: float, frames=None) -> np.ndarray:
        """(n,) True where the robot at candidate i (canonical solutions ``qc`` turned by
        ``dpan[i]`` about the pan axis, rho cell ``cell[i]``, base pose ``poses[i]``) comes
        within NEAR_MARGIN of one of ``spheres`` (K, 4)."""
        C0, reach_t, reach_b = self._canonical(qc, chain, frames)
        px, py = chain.pan_axis_xy()
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        tx, ty = poses[:, 0] + c * px - s * py, poses[:, 1] + s * px + c * py
        # a bound first: no covered point is farther (horizontally) from the pan axis / base
        # origin than its group's reach
        rk = spheres[:, 3] + NEAR_MARGIN
        dt = np.hypot(tx[:, None] - spheres[None, :, 0], ty[:, None] - spheres[None, :, 1])
        db = np.hypot(poses[:, 0:1] - spheres[None, :, 0], poses[:, 1:2] - spheres[None, :, 1])
        maybe = np.any((dt < reach_t[cell][:, None] + rk) | (db < reach_b[cell][:, None] + rk), axis=1)
        out = np.zeros(len(poses), dtype=bool)
        m = np.flatnonzero(maybe)
        if m.size == 0:
            return out
        turned = self.link >= 1
        C = C0[cell[m]]  # (m, S, 3)
        cm, sm = c[m, None], s[m, None]
        phi = (poses[m, 2] + dpan[m])[:, None]
        cp, sp = np.cos(phi), np.sin(phi)
        ox = np.where(turned, tx[m, None], poses[m, 0:1])
        oy = np.where(turned, ty[m, None], poses[m, 1:2])
        cc, ss = np.where(turned, cp, cm), np.where(turned, sp, sm)
        W = np.stack(
            [ox + cc * C[..., 0] - ss * C[..., 1], oy + ss * C[..., 0] + cc * C[..., 1], C[..., 2] + base_height], -1
        )
        # |W - c|^2 = |W|^2 - 2 W.c + |c|^2, without an (m, S, K, 3) array; rounding is far below NEAR_MARGIN
        c3 = spheres[:, :3]
        d2 = np.einsum("msi,msi->ms", W, W)[:, :, None] - 2.0 * (W @ c3.T) + np.einsum("ki,ki->k", c3, c3)
        lim = (self.radius[:, None] + spheres[None, :, 3] + NEAR_MARGIN) ** 2  # (S, K)
        out[m] = (d2 < lim).reshape(len(m), -1).any(axis=1)
        return out


_COVERS: "weakref.WeakKeyDictionary[object, dict]" = weakref.WeakKeyDictionary()


def robot_cover(twin, chain: ArmChain, finger_opening: float) -> RobotCover:
    per = _COVERS.setdefault(twin, {})
    if finger_opening not in per:
        per[finger_opening] = RobotCover.from_twin(twin, chain, finger_opening)
    return per[finger_opening]


def affected_poses(
    twin,
    target: GraspTarget,
    cfg: RegionBuildConfig,
    removed: np.ndarray,
    added: np.ndarray,
    base_height: float = 0.0,
    chain: ArmChain | None = None,
    trace: ProofTrace | None = None,
):
    """The grid poses whose membership may change when the geometry inside ``removed`` (K, 4)
    goes and the geometry inside ``added`` comes, and what stays known about their candidates:
    (affected (n_poses,) bool, known codes, ball_first) for :func:`builder.solve_poses`, the
    last two over :func:`candidates.grid_candidates` (None without a ``trace``).

    Without a trace every candidate of a pose counts and any that comes near a change makes
    the pose affected. With the trace of the old state only the candidates the pose's result
    depended on count, and only where the change can alter their outcome: geometry taken away
    can free a colliding candidate but never make a free one collide, geometry added the
    reverse (a colliding candidate may then be blocked by the balls instead, which changes the
    pose's count of tries, so it goes through the ball test again)."""
    if twin.attached is not None:
        raise ConfigurationError(
            "affected_poses: the twin holds an object; the robot cover does not include it, so the update "
            "would be unsound (region maps are built with held objects at their goals): rebuild instead"
        )
    chain = chain or ArmChain(twin.spec)
    cands = grid_candidates(chain, tables_for(chain, target, cfg, base_height), target, cfg, base_height)
    poses = cfg.grid(target.position[:2]).all_poses()
    removed = np.asarray(removed, dtype=np.float64).reshape(-1, 4)
    added = np.asarray(added, dtype=np.float64).reshape(-1, 4)
    spheres = np.vstack([removed, added])
    out = np.zeros(len(poses), dtype=bool)
    known = None if trace is None else trace.codes.copy()
    ball_first = None if trace is None else np.zeros(len(known), dtype=bool)
    if len(spheres) == 0:
        return out, known, ball_first
    cover = robot_cover(twin, chain, cfg.finger_opening)
    gap = np.min(np.linalg.norm(poses[:, None, :2] - spheres[None, :, :2], axis=-1) - spheres[None, :, 3], axis=1)
    close = gap < cover.reach(chain) + NEAR_MARGIN  # farther poses cannot touch any sphere
    if trace is not None:
        close &= trace.decided > 0  # no candidate: kinematics alone decided it
    if not close.any():
        return out, known, ball_first
    idx_close = np.flatnonzero(close)
    sub, j_full = cands.of_poses(close)
    jl = np.arange(len(sub.pose)) if trace is None else np.flatnonzero(sub.rank < trace.decided[close][sub.pose])
    jl = jl[np.argsort(sub.slot[jl], kind="stable")]
    # which spheres can change each candidate's outcome (without a trace: any)
    if trace is None:
        test_removed = test_added = np.ones(len(jl), dtype=bool)
    else:
        o = trace.codes[j_full[jl]]
        collides = (o == COLLIDES) | (o == COLLIDES_BASE) | (o == COLLIDES_ARM)
        # (UNSEEN below ``decided``: a pose whose base disc is blocked; more geometry keeps it so)
        test_removed = collides | (o == BLOCKED) | (o == UNSEEN)
        test_added = collides | (o == FREE)
    near_removed = np.zeros(len(jl), dtype=bool)
    near_added = np.zeros(len(jl), dtype=bool)
    for pos in np.split(np.arange(len(jl)), np.flatnonzero(np.diff(sub.slot[jl])) + 1):
        if pos.size == 0:
            continue
        sl = sub.slots[sub.slot[jl[pos[0]]]]
        for test, group, near in ((test_removed, removed, near_removed), (test_added, added, near_added)):
            p = pos[test[pos]]
            if p.size == 0 or len(group) == 0:
                continue
            seg = jl[p]
            near[p] = cover.near(
                sl.qc,
                sub.cell[seg],
                sub.dpan[seg],
                poses[idx_close[sub.pose[seg]]],
                group,
                chain,
                base_height,
                sl.frames,
            )
    if trace is None:
        out[idx_close[sub.pose[jl[near_removed | near_added]]]] = True
        return out, None, None
    jf = j_full[jl]
    reset = near_removed | (near_added & (o == FREE))  # (near_removed is tested only where it can free)
    again = near_added & collides & ~reset
    known[jf[reset]] = UNSEEN
    known[jf[again & (o == COLLIDES_ARM)]] = COLLIDES  # whether the base now takes part is open
    ball_first[jf[again]] = True
    out[idx_close[sub.pose[jl[reset | again]]]] = True
    # an affected pose may now go past the candidates its old result depended on: unknown there
    c = np.flatnonzero(out[cands.pose])
    beyond = c[cands.rank[c] >= trace.decided[cands.pose[c]]]
    known[beyond] = UNSEEN
    ball_first[beyond] = False
    return out, known, ball_first


def update_region(
    old: RegionGoal,
    twin,
    target: GraspTarget,
    removed: np.ndarray,
    added: np.ndarray,
    cfg: RegionBuildConfig = RegionBuildConfig(),
    base_height: float = 0.0,
    chain: ArmChain | None = None,
) -> RegionGoal:
    """G_r of ``target`` in the twin's current state, from ``old`` (built for the same target
    and config in a state that differs only where bodies moved: ``removed`` (K, 4) spheres
    covering them where they were, ``added`` where they are now, e.g. ``body_spheres`` before
    and after). Equals ``build_region`` in the current state."""
    t0 = time.perf_counter()
    if old.meta.get("config") != asdict(cfg):
        raise ConfigurationError("update_region: the stored map was built with another RegionBuildConfig; rebuild it")
    if old.target != target_record(target):
        raise ConfigurationError(
            f"update_region: the stored map is for target {old.target.get('name')!r} at {old.target.get('position')}, "
            f"not {target.name!r} at {list(target.position)}; a moved target needs a full build"
        )
    chain = chain or ArmChain(twin.spec)
    grid = old.grid
    cands = grid_candidates(chain, tables_for(chain, target, cfg, base_height), target, cfg, base_height)
    trace = old.trace
    if not (
        isinstance(trace, ProofTrace) and len(trace.codes) == len(cands.pose) and len(trace.decided) == old.mask.size
    ):
        trace = None
    affected, known, ball_first = affected_poses(twin, target, cfg, removed, added, base_height, chain, trace)
    idx = np.flatnonzero(affected)
    changed = np.vstack([np.reshape(removed, (-1, 4)), np.reshape(added, (-1, 4))]).astype(np.float64)
    fingerprint = twin.scene_fingerprint()
    pre = None
    if cfg.collision_prefilter:  # the old state's grid, updated where the bodies moved (else built anew)
        old_grid = prefilter_grid(twin, old.meta.get("scene_fingerprint", ""), target, cfg)
        if old_grid is not None:
            balls = arm_spheres(twin, chain)
            cap = float(balls.radius.max()) + 2 * cfg.prefilter_res
            pre = old_grid.updated(twin, changed, cap, target.ignore_bodies, balls.geometries)
    j = None
    if len(idx):
        sub, j = cands.of_poses(affected)
        res = solve_poses(
            twin,
            target,
            cfg,
            base_height,
            chain,
            grid.all_poses()[idx],
            pre,
            cands=sub,
            known=None if known is None else known[j],
            ball_first=None if ball_first is None else ball_first[j],
        )
    else:  # nothing near the change: no pose to prove again
        res = SolvedPoses(np.zeros(0, bool), {}, np.zeros(0, bool), 0, 0, pre, 0, np.zeros(0, np.int32))
    keep_prefilter_grid(twin, fingerprint, target, cfg, res.grid)
    mask = old.mask.reshape(-1).copy()
    old_rows = {int(p): r for r, p in enumerate(np.flatnonzero(mask))}
    mask[idx] = res.mask
    new_q = {int(idx[i]): q for i, q in res.q.items()}
    members = np.flatnonzero(mask)
    q = np.zeros((len(members), old.q.shape[1]), np.float32)
    for r, p in enumerate(members):
        q[r] = new_q[p] if p in new_q else old.q[old_rows[p]]
    new_trace = None
    if trace is not None:
        decided = trace.decided.copy()
        decided[idx] = res.decided
        if j is not None:
            known[j] = res.codes
        new_trace = ProofTrace(decided, known)
    meta = {
        **old.meta,
        "seconds": {"update": time.perf_counter() - t0},
        "n_affected": int(len(idx)),
        "n_drake_checks": res.n_checked,
        "scene_fingerprint": fingerprint,
        "updated_from": old.meta.get("scene_fingerprint"),
        "prefilter_grid": "updated" if pre is not None else ("built" if res.grid is not None else "none"),
    }
    reason = "" if len(members) else "every member was lost to the changed bodies"
    return RegionGoal(grid, mask.reshape(old.mask.shape), q, dict(old.target), reason, meta, trace=new_trace)
