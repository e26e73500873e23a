"""Sound "proven collision-free" test for G_r's candidate configurations, without Drake.

A candidate (base pose, arm configuration) is proven free when (a) the cover tree of every
robot collision geometry (:mod:`mpahrl.ik.cover_tree`), expanded where it comes near an
obstacle, stays clear of every scene geometry that geometry can collide with (Drake's
collision filters, with the grasped bodies filtered out for the hand as ``allow_gripper_contact``
does), by the lower bounds of :mod:`mpahrl.scene.obstacle_bounds`; and (b) the trees of every
robot geometry pair Drake checks stay clear of each other. Drake's broad ``HasCollisions`` would
then find nothing, so the builder asks only the twin's ``gripper_allowance_exceeded`` (the
palm's depth in the grasped bodies, a few pair distances) and the map is the one Drake alone
gives (tested on random states). The dual of the
ball test (proven in collision); Drake decides the band where neither proof holds. A twin
holding an object gets no proof (its held geometry is not covered).

The walk runs compiled (proofs_cpu.c, one loop per candidate) where a C compiler is
available, else in numpy, the reference it is tested against: the same verdicts.
"""

from __future__ import annotations

import hashlib
import json
import weakref
from pathlib import Path

import numpy as np

from mpahrl import atomic_io
from mpahrl.ik.arm_kinematics import ArmChain
from mpahrl.ik.cover_tree import CoverTree
from mpahrl.region_goal.proof_kernels import proof_kernel
from mpahrl.robot.fetch_spec import FINGER_LINKS, TCP_LINK
from mpahrl.scene.obstacle_bounds import REACH, ObstacleLowerBound
from mpahrl.scene.obstacle_grid import BOX_CELL

MARGIN = 1e-5
"""m: a sphere counts as clear only this far from the bound (rounding of the transforms)."""
WINDOW_BEYOND_REACH = 0.6
"""m: the obstacle window reaches this far beyond the arm's reach around the target (the base
and arm of a candidate at the rim of the reach); outside it nothing is proven."""

HAND_LINKS = (TCP_LINK, *FINGER_LINKS)
"""The bodies ``allow_gripper_contact`` filters against the grasped bodies (palm and fingers)."""


def _pack_bounds(bounds: list) -> dict:
    """The lower bounds of every geometry group as the flat buffers proofs_cpu.c reads."""
    gi, gd, boxes, tabs, od, oi, planes, mems = [], [], [], [], [], [], [], []
    n_box = n_other = n_plane = tab_off = mem_off = 0
    for b in bounds:
        bx = b.boxes
        if bx.table.shape[:3] != b.member.shape[:3] or not np.array_equal(bx.origin, b.cell_origin):
            raise AssertionError("obstacle bounds: the box table and the member table must share their cells")
        if len(bx.t):
            boxes.append(np.concatenate([bx.R.reshape(-1, 9), bx.t, bx.half], axis=1))
        table = bx.table.reshape(-1, bx.table.shape[3])
        tabs.append(np.where(table >= 0, table + n_box, -1).ravel())
        for R, t, sb in b.others:
            od.append([*np.ravel(R), *t, sb.r, sb.hl, *sb.center])
            oi.append([sb.kind, n_plane, len(sb.planes)])
            planes.append(np.asarray(sb.planes, np.float64).reshape(-1, 4))
            n_plane += len(planes[-1])
        mem = b.member.reshape(-1).astype(np.uint8)
        mems.append(mem)
        gi.append([*bx.table.shape[:3], tab_off, table.shape[1], n_other, len(b.others), mem_off, b.member.shape[3]])
        gd.append([*b.lo, *b.hi, *bx.origin])
        n_box, n_other = n_box + len(bx.t), n_other + len(b.others)
        tab_off, mem_off = tab_off + table.size, mem_off + mem.size

    def arr(parts, width, dtype):
        a = np.concatenate(parts) if parts else np.zeros((0, width) if width else 0, dtype)
        return np.ascontiguousarray(a if len(a) else np.zeros((1, width) if width else 1, dtype), dtype=dtype)

    return {
        "gi": np.ascontiguousarray(gi, dtype=np.int64),
        "gd": np.ascontiguousarray(gd, dtype=np.float64),
        "boxes": arr(boxes, 15, np.float64),
        "tab": arr(tabs, 0, np.int64),
        "od": arr([np.asarray(od, np.float64)] if od else [], 17, np.float64),
        "oi": arr([np.asarray(oi, np.int64)] if oi else [], 3, np.int64),
        "planes": arr(planes, 4, np.float64),
        "mem": arr(mems, 0, np.uint8),
    }


_TREES: "weakref.WeakKeyDictionary[object, dict]" = weakref.WeakKeyDictionary()


def cover_tree(twin, chain: ArmChain, finger_opening: float) -> CoverTree:
    """The robot's cover tree at this finger opening: from disk (beside the reachability tables,
    keyed by the robot model, the opening, the leaf sizes and cover_tree.py's source), else built
    (~3 s) and stored."""
    from mpahrl.ik import cover_tree as ct
    from mpahrl.region_goal.builder import TABLES
    from mpahrl.region_goal.storage import robot_model_hash

    key = {
        "format": 1,
        "robot_hash": robot_model_hash(),
        "finger_opening": round(float(finger_opening), 9),
        "leaf_radius": ct.LEAF_RADIUS,
        "fine_leaf_radius": ct.FINE_LEAF_RADIUS,
        "fine_links": list(ct.FINE_LINKS),
        "source": hashlib.sha256(Path(ct.__file__).read_bytes()).hexdigest(),
    }
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:20]
    rows = ct.robot_geometry_poses(twin, chain, finger_opening)
    geoms, links = tuple(r[0] for r in rows), [r[1] for r in rows]

    def load(p):
        with np.load(p, allow_pickle=False) as zf:
            TABLES.check(p, json.loads(str(zf["meta"])), key)
            arrays = {k: zf[k] for k in zf.files if k != "meta"}
        if arrays["geom_link"].tolist() != links:
            raise TABLES.stale(p, "holds another robot's geometries")
        return CoverTree.from_arrays(geoms, arrays)

    def save(p, tree):
        with atomic_io.atomic_path(p, suffix=".npz") as tmp:
            with open(tmp, "wb") as f:
                np.savez(f, meta=np.array(json.dumps(key, sort_keys=True)), **tree.arrays())

    return TABLES.load_or_build(
        TABLES.root() / f"cover_tree_{digest}.npz", load, lambda: CoverTree.from_twin(twin, chain, finger_opening), save
    )


def forget_trees() -> None:
    """Drop this process's cover trees (those on disk stay)."""
    _TREES.clear()


def _twin_parts(twin, chain: ArmChain, finger_opening: float) -> dict:
    """Per twin (cached): the cover tree, each tree geometry's unfiltered scene geometries, the
    robot geometry pairs Drake checks, and which tree geometries belong to the hand."""
    per = _TREES.setdefault(twin, {})
    key = round(float(finger_opening), 9)
    if key in per:
        return per[key]
    tree = cover_tree(twin, chain, finger_opening)
    insp = twin.scene_graph.model_inspector()
    scene = twin.scene_geometries()
    sees = [frozenset(s for s in scene if not insp.CollisionFiltered(g, s)) for g in tree.geometries]
    hand = {g for n in HAND_LINKS for g in twin.plant.GetCollisionGeometriesForBody(twin.robot_bodies[n])}
    G = len(tree.geometries)
    pairs = [
        (a, b)
        for a in range(G)
        for b in range(a + 1, G)
        if not insp.CollisionFiltered(tree.geometries[a], tree.geometries[b])
    ]
    per[key] = {
        "tree": tree,
        "sees": sees,
        "hand": np.array([g in hand for g in tree.geometries]),
        "pairs": np.asarray(pairs, dtype=np.int64).reshape(-1, 2),
    }
    return per[key]


class FreeProof:
    """Proves candidates of one target in the twin's current state collision-free."""

    def __init__(self, twin, chain: ArmChain, target, rho_max: float, finger_opening: float, base_height: float):
        self.chain, self.base_height = chain, float(base_height)
        self.enabled = twin.attached is None
        parts = _twin_parts(twin, chain, finger_opening)
        self.tree, self.pairs = parts["tree"], parts["pairs"]
        c = np.asarray(target.position[:2], dtype=np.float64)
        h = rho_max + WINDOW_BEYOND_REACH
        lo, hi = np.array([c[0] - h, c[1] - h, -0.1]), np.array([c[0] + h, c[1] + h, 2.2])
        grasped = frozenset(g for b in target.ignore_bodies for g in twin.entities[b].geometries)
        groups: dict[frozenset, int] = {}
        placed: dict = {}  # scene geometry poses, shared by the groups
        self.bounds: list[ObstacleLowerBound] = []
        geom_group = []
        for sees, hand in zip(parts["sees"], parts["hand"]):
            s = sees - grasped if hand else sees
            if s not in groups:
                groups[s] = len(self.bounds)
                self.bounds.append(
                    ObstacleLowerBound.from_twin(twin, sorted(s, key=lambda g: g.get_value()), lo, hi, placed)
                )
            geom_group.append(groups[s])
        self.node_group = np.asarray(geom_group, dtype=np.int64)[self.tree.node_geom]
        self.node_link = self.tree.geom_link[self.tree.node_geom]
        welded = {
            g for b in twin.base_group_bodies() for g in twin.plant.GetCollisionGeometriesForBody(twin.robot_bodies[b])
        }
        on_base = {g for g, k in zip(self.tree.geometries, self.tree.geom_link) if k < 0}
        self.base_sound = welded <= on_base  # base_clear covers every body welded to the base
        self.stats = {"node_tests": 0, "pair_tests": 0}  # of the numpy walk
        self._packed = None
        self._rest_frames = None

    def _world(self, poses, P, R, ci, ni) -> np.ndarray:
        """(n, 3) world centres of nodes ``ni`` of candidates ``ci``."""
        k = self.node_link[ni]
        c = self.tree.center[ni]
        b = c.copy()
        arm = k >= 0
        if arm.any():
            ia, ka = ci[arm], k[arm]
            b[arm] = P[ia, ka] + np.einsum("nij,nj->ni", R[ia, ka], c[arm])
        yaw = poses[ci, 2]
        cs, sn = np.cos(yaw), np.sin(yaw)
        return np.stack(
            [
                poses[ci, 0] + cs * b[:, 0] - sn * b[:, 1],
                poses[ci, 1] + sn * b[:, 0] + cs * b[:, 1],
                b[:, 2] + self.base_height,
            ],
            axis=1,
        )

    def proven_free(self, poses: np.ndarray, qa: np.ndarray, frames=None, native: bool | None = None) -> np.ndarray:
        """(n,) True where the robot at base pose ``poses[i]`` (x, y, yaw) with arm
        configuration ``qa[i]`` (8, chain order), the head at rest, is certainly collision-free.
        ``native``: None: compiled where available; True / False: that walk (True raises where
        it cannot be built)."""
        n = len(poses)
        alive = np.full(n, self.enabled)
        if n == 0 or not self.enabled:
            return alive
        P, R = frames if frames is not None else self.chain.link_frames(qa)
        kernel = proof_kernel("proven_free") if native is not False else None
        if native and kernel is None:
            from mpahrl.errors import EnvironmentSetupError

            raise EnvironmentSetupError("the compiled free proof needs a C compiler (tools/setup_cc.sh)")
        if kernel is not None:
            return self._proven_free_native(kernel, poses, P, R)
        return self._proven_free_numpy(poses, P, R, alive)

    def base_clear(self, poses: np.ndarray, native: bool | None = None) -> np.ndarray:
        """(n,) True where the geometries welded to the base (the arm's pose does not matter)
        are certainly clear of the scene at base pose ``poses[i]``: no base-scene contact."""
        n = len(poses)
        alive = np.full(n, self.enabled and self.base_sound)
        if n == 0 or not alive.any():
            return alive
        if self._rest_frames is None:  # any arm configuration: the base's geometries do not use it
            self._rest_frames = self.chain.link_frames(self.chain.spec.rest_qpos[self.chain.index_in_q][None])
        P, R = self._rest_frames
        kernel = proof_kernel("proven_free") if native is not False else None
        if kernel is not None:
            return self._proven_free_native(kernel, poses, P, R, flags=3)
        return self._proven_free_numpy(np.asarray(poses), np.repeat(P, n, 0), np.repeat(R, n, 0), alive, base_only=True)

    def _proven_free_native(self, kernel, poses, P, R, flags: int = 0) -> np.ndarray:
        if self._packed is None:
            t = self.tree
            self._packed = {
                "tree": [
                    np.ascontiguousarray(t.center, np.float64),
                    np.ascontiguousarray(t.radius, np.float64),
                    np.ascontiguousarray(t.child0, np.int64),
                    np.ascontiguousarray(t.n_child, np.int64),
                    np.ascontiguousarray(self.node_link, np.int64),
                    np.ascontiguousarray(self.node_group, np.int64),
                    np.ascontiguousarray(t.roots, np.int64),
                ],
                "pairs": np.ascontiguousarray(t.roots[self.pairs].reshape(-1, 2), np.int64),
                **_pack_bounds(self.bounds),
                "sc": np.array([self.base_height, MARGIN, REACH, BOX_CELL]),
            }
        k = self._packed
        poses = np.ascontiguousarray(poses, np.float64)
        P, R = np.ascontiguousarray(P, np.float64), np.ascontiguousarray(R, np.float64)
        alive = np.ones(len(poses), np.uint8)
        ptr = lambda a: a.ctypes.data  # noqa: E731
        tree = k["tree"]
        kernel(
            len(poses), ptr(poses), ptr(P), ptr(R), P.shape[1],
            *(ptr(a) for a in tree), len(tree[6]),
            ptr(k["pairs"]), len(self.pairs),
            *(ptr(k[name]) for name in ("gi", "gd", "boxes", "tab", "od", "oi", "planes", "mem", "sc")),
            flags, ptr(alive),
        )  # fmt: skip
        return alive.astype(bool)

    def _proven_free_numpy(self, poses, P, R, alive, base_only: bool = False) -> np.ndarray:
        n = len(poses)
        tree = self.tree
        # (a) scene: every geometry's tree (the base's alone: those on link -1), expanded where it may touch
        roots = tree.roots[self.node_link[tree.roots] < 0] if base_only else tree.roots
        ci = np.repeat(np.arange(n), len(roots))
        ni = np.tile(roots, n)
        while ci.size:
            W = self._world(poses, P, R, ci, ni)
            lb = np.empty(len(ci))
            grp = self.node_group[ni]
            for gid, bound in enumerate(self.bounds):
                s = np.flatnonzero(grp == gid)
                if s.size:
                    lb[s] = bound.distance(W[s])
            self.stats["node_tests"] += len(ci)
            bad = lb <= tree.radius[ni] + MARGIN
            leaf = tree.n_child[ni] == 0
            alive[ci[bad & leaf]] = False
            grow = bad & ~leaf
            kids, parent = tree.children(ni[grow])
            ci, ni = ci[grow][parent], kids
            keep = alive[ci]
            ci, ni = ci[keep], ni[keep]
        # (b) self: every pair Drake checks
        if len(self.pairs) and not base_only:
            ci = np.repeat(np.flatnonzero(alive), len(self.pairs))
            na = np.tile(tree.roots[self.pairs[:, 0]], int(alive.sum()))
            nb = np.tile(tree.roots[self.pairs[:, 1]], int(alive.sum()))
            while ci.size:
                d = np.linalg.norm(self._world(poses, P, R, ci, na) - self._world(poses, P, R, ci, nb), axis=1)
                self.stats["pair_tests"] += len(ci)
                ra, rb = tree.radius[na], tree.radius[nb]
                bad = d <= ra + rb + MARGIN
                la, lb_ = tree.n_child[na] == 0, tree.n_child[nb] == 0
                alive[ci[bad & la & lb_]] = False
                grow = bad & ~(la & lb_)
                split_a = grow & ~la & ((ra >= rb) | lb_)
                split_b = grow & ~split_a
                ka, pa = tree.children(na[split_a])
                kb, pb = tree.children(nb[split_b])
                ci = np.concatenate([ci[split_a][pa], ci[split_b][pb]])
                na, nb = np.concatenate([ka, na[split_b][pb]]), np.concatenate([nb[split_a][pa], kb])
                keep = alive[ci]
                ci, na, nb = ci[keep], na[keep], nb[keep]
        return alive
