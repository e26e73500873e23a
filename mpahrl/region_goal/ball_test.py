"""The sound "proven in collision" prefilter of G_r's candidates (:class:`BallTest`): balls
inside the arm links against an upper bound on the distance to the scene. Runs compiled
(proofs_cpu.c) where a C compiler is available, else in numpy, the reference it is tested
against (the same verdicts)."""

from __future__ import annotations

import weakref

import numpy as np

from mpahrl.ik.arm_kinematics import ArmChain
from mpahrl.ik.arm_spheres import MARGIN, ArmSpheres
from mpahrl.ik.targets import GraspTarget
from mpahrl.region_goal.proof_kernels import proof_kernel
from mpahrl.scene.obstacle_grid import BOX_CELL, ObstacleDistanceGrid

_SPHERES: "weakref.WeakKeyDictionary[object, ArmSpheres]" = weakref.WeakKeyDictionary()
"""Balls per scene twin (they carry that twin's Drake geometry ids, so they are never shared)."""


def arm_spheres(twin, chain: ArmChain) -> ArmSpheres:
    if twin not in _SPHERES:
        _SPHERES[twin] = ArmSpheres.from_twin(twin, chain)
    return _SPHERES[twin]


class BallTest:
    """Sound "proven in collision" test for candidate (pose, table entry) pairs.

    The balls inside the arm links (:mod:`mpahrl.ik.arm_spheres`) are placed once per table
    slot at its canonical solutions; a candidate only turns them about the vertical pan axis by
    its pan angle (every link after the pan joint) and then by the base pose, so the test costs
    a rotation and a distance-grid lookup per ball, no forward kinematics. A ball that certainly
    meets an obstacle means Drake would reject the configuration too: G_r is unchanged, the
    Drake queries are spent on candidates that can succeed.
    """

    def __init__(self, twin, chain: ArmChain, target: GraspTarget, cfg, base_height: float, grid=None) -> None:
        self.spheres, self.chain, self.base_height = arm_spheres(twin, chain), chain, base_height
        self.grid = grid or ObstacleDistanceGrid.from_twin(
            twin,
            target.position[:2],
            cfg.rho_max + cfg.prefilter_margin,
            res=cfg.prefilter_res,
            exclude_bodies=target.ignore_bodies,
            robot_geometries=self.spheres.geometries,
        )
        self.pan_xy = chain.pan_axis_xy()
        self._rows: dict = {}  # id(q_canon) -> (q_canon, first row)
        self._parts: list = []
        self._n_rows = 0
        self._C0 = None  # (rows, S, 3) every registered slot's balls, concatenated
        self._packed = None  # the grid and balls as the compiled test reads them

    def add_slot(self, q_canon: np.ndarray, frames=None) -> int:
        """Registers a table slot's canonical solutions ``q_canon`` (n_rho, 8) and returns the
        row of its first rho cell: candidate rows for :meth:`blocked` are that plus the cell.
        The slot's balls are placed once, arm balls relative to the pan axis."""
        key = id(q_canon)
        hit = self._rows.get(key)
        if hit is not None and hit[0] is q_canon:
            return hit[1]
        C0 = self.spheres.world_centers(np.zeros((len(q_canon), 3)), q_canon, self.chain, self.base_height, frames)
        px, py = self.pan_xy
        C0[..., 0] -= np.where(self.spheres.link >= 1, px, 0.0)
        C0[..., 1] -= np.where(self.spheres.link >= 1, py, 0.0)
        off = self._n_rows
        self._rows[key] = (q_canon, off)
        self._parts.append(C0)
        self._n_rows += len(C0)
        self._C0 = None
        return off

    def blocked(self, rows: np.ndarray, dpan: np.ndarray, poses: np.ndarray, native: bool | None = None) -> np.ndarray:
        """(n,) True where candidate i (canonical solution row ``rows[i]`` of
        :meth:`add_slot`, turned by ``dpan[i]`` at base pose ``poses[i]``) certainly collides.
        ``native``: None: compiled where available; False: numpy."""
        if self._C0 is None:
            self._C0 = np.ascontiguousarray(np.concatenate(self._parts), dtype=np.float64)
        C0, cell = self._C0, rows
        px, py = self.pan_xy
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        # arm balls: W = base + R(yaw) pan_xy + R(yaw + dpan) c'; torso balls: W = base + R(yaw) c
        tx, ty = poses[:, 0] + c * px - s * py, poses[:, 1] + s * px + c * py
        phi = poses[:, 2] + dpan
        cp, sp = np.cos(phi), np.sin(phi)
        kernel = proof_kernel("ball_test") if native is not False else None
        if kernel is not None:
            return self._blocked_native(
                kernel, rows, np.stack([c, s, cp, sp], axis=1), np.stack([tx, ty], axis=1), poses
            )
        hit = np.zeros(len(cell), dtype=bool)
        live = np.arange(len(cell))
        # link by link from the gripper down: most candidates are settled by the first links
        for link in np.unique(self.spheres.link)[::-1]:
            if live.size == 0:
                break
            sel = np.flatnonzero(self.spheres.link == link)
            C = C0[cell[live][:, None], sel[None, :]]  # (n, k, 3)
            if link >= 1:
                ox, oy, cc, ss = tx[live, None], ty[live, None], cp[live, None], sp[live, None]
            else:
                ox, oy, cc, ss = poses[live, 0:1], poses[live, 1:2], c[live, None], s[live, None]
            W = np.stack(
                [ox + cc * C[..., 0] - ss * C[..., 1], oy + ss * C[..., 0] + cc * C[..., 1], C[..., 2]], axis=-1
            )
            h = self.spheres.any_hit(self.grid, W, sel)
            hit[live[h]] = True
            live = live[~h]
        return hit

    def _blocked_native(self, kernel, rows, trig, t, poses) -> np.ndarray:
        if self._packed is None:
            g, sp = self.grid, self.spheres
            bx = g.boxes
            nb = 0 if bx is None else len(bx.t)
            table = np.full((1, 1, 1, 1), -1, np.int64) if bx is None else bx.table
            self._packed = {
                "link": np.ascontiguousarray(sp.link, np.int64),
                "radius": np.ascontiguousarray(sp.radius, np.float64),
                "order": np.ascontiguousarray(np.argsort(-sp.link, kind="stable"), np.int64),
                "edt": np.ascontiguousarray(g.edt, np.float32),
                "gi": np.array([*g.edt.shape, *table.shape, nb], np.int64),
                "gd": np.array([*g.origin, g.res, *(g.origin if bx is None else bx.origin), BOX_CELL, MARGIN]),
                "boxes": np.ascontiguousarray(
                    np.concatenate([bx.R.reshape(-1, 9), bx.t, bx.half], axis=1) if nb else np.zeros((1, 15))
                ),
                "tab": np.ascontiguousarray(table, np.int64),
            }
        k = self._packed
        rows = np.ascontiguousarray(rows, np.int64)
        trig, t = np.ascontiguousarray(trig, np.float64), np.ascontiguousarray(t, np.float64)
        poses = np.ascontiguousarray(poses, np.float64)
        hit = np.zeros(len(rows), np.uint8)
        ptr = lambda a: a.ctypes.data  # noqa: E731
        kernel(
            len(rows), ptr(rows), ptr(trig), ptr(t), ptr(poses), ptr(self._C0), self._C0.shape[1],
            *(ptr(k[n]) for n in ("link", "radius", "order", "edt", "gi", "gd", "boxes", "tab")),
            ptr(hit),
        )  # fmt: skip
        return hit.astype(bool)
