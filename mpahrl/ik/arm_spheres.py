"""Balls inside the Fetch arm's collision hulls, for a batched "proven in collision" test.

Each arm link (torso_lift_link ... wrist_roll_link, and gripper_link) gets a few balls that lie
inside its Drake collision hull: centres on the hull's principal axis, each moved to the
Chebyshev centre of its cross-section (a small LP), radius = distance to the nearest facet. A
ball inside the link that meets an obstacle means the link meets it, so with
:class:`~mpahrl.scene.obstacle_grid.ObstacleDistanceGrid`'s upper distance bound the test can
only ever reject configurations Drake would reject too. It lets the region-goal builder skip
the Drake query for the many candidate configurations that drive the arm through furniture.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpahrl.ik.arm_kinematics import ArmChain
from mpahrl.robot.fetch_spec import TCP_LINK

MIN_RADIUS = 0.015
BALLS_PER_LINK = 7
MARGIN = 2e-3
"""A ball counts as meeting an obstacle only when the distance bound is this far below its radius."""


@dataclass
class ArmSpheres:
    link: np.ndarray  # (S,) index into ArmChain.link_frames (0..7 moving links, 8 = gripper_link)
    center: np.ndarray  # (S, 3) in the link frame
    radius: np.ndarray  # (S,)
    geometries: tuple  # the Drake collision geometry ids the balls were drawn from

    @classmethod
    def from_twin(cls, twin, chain: ArmChain) -> "ArmSpheres":
        insp = twin.scene_graph.model_inspector()
        names = [twin.spec.joints[j.name].child for j in chain.moving] + [TCP_LINK]
        li, cs, rs, geoms = [], [], [], []
        for k, lname in enumerate(names):
            body = twin.plant.GetBodyByName(lname, twin.robot)
            for g in twin.plant.GetCollisionGeometriesForBody(body):
                shape = insp.GetShape(g)
                if type(shape).__name__ not in ("Convex", "Mesh"):
                    continue
                hull = shape.GetConvexHull()
                V = np.array([hull.vertex(i) for i in range(hull.num_vertices())])
                X = insp.GetPoseInFrame(g)  # geometry in the body frame
                V = V @ X.rotation().matrix().T + X.translation()
                for c, r in _inscribed_balls(V):
                    li.append(k)
                    cs.append(c)
                    rs.append(r)
                geoms.append(g)
        return cls(np.asarray(li), np.asarray(cs), np.asarray(rs), tuple(geoms))

    def world_centers(
        self, base_poses: np.ndarray, qa: np.ndarray, chain: ArmChain, base_height: float = 0.0, frames=None
    ) -> np.ndarray:
        """(N, S, 3) ball centres for base poses (N, 3: x, y, yaw; base_link at ``base_height``)
        and arm configurations (N, 8); ``frames``: ``chain.link_frames(qa)`` when already known."""
        P, R = frames if frames is not None else chain.link_frames(qa)  # (N, 9, 3), (N, 9, 3, 3)
        cb = P[:, self.link] + np.einsum("nsij,sj->nsi", R[:, self.link], self.center)  # base frame
        c, s = np.cos(base_poses[:, 2])[:, None], np.sin(base_poses[:, 2])[:, None]
        x = base_poses[:, 0:1] + c * cb[..., 0] - s * cb[..., 1]
        y = base_poses[:, 1:2] + s * cb[..., 0] + c * cb[..., 1]
        return np.stack([x, y, cb[..., 2] + base_height], axis=-1)

    def proven_colliding(
        self, grid, base_poses: np.ndarray, qa: np.ndarray, chain: ArmChain, base_height: float = 0.0, chunk: int = 4096
    ) -> np.ndarray:
        """(N,) True where some ball certainly meets an obstacle of ``grid`` (so the robot is in collision)."""
        out = np.zeros(len(qa), dtype=bool)
        for a in range(0, len(qa), chunk):
            out[a : a + chunk] = self.any_hit(
                grid, self.world_centers(base_poses[a : a + chunk], qa[a : a + chunk], chain, base_height)
            )
        return out

    def any_hit(self, grid, W: np.ndarray, balls: np.ndarray | None = None) -> np.ndarray:
        """(N,) True where one of the balls (all, or the indices ``balls``) at world centres
        ``W`` (N, k, 3) certainly meets an obstacle of ``grid``: by its voxel bound or, where
        it has them, by the exact distance to its boxes."""
        r = self.radius if balls is None else self.radius[balls]
        d = grid.distance_upper_bound(W.reshape(-1, 3)).reshape(W.shape[:2])
        hit = np.any(d < r[None] - MARGIN, axis=1)
        boxes = getattr(grid, "boxes", None)
        if boxes is not None:
            # exact distances to the boxes for the balls of open candidates that the voxel bound
            # puts near an obstacle (it overestimates by about a voxel diagonal; a grid capped at
            # max radius + 2 res, as the incremental update's, selects the same balls)
            near = d < r[None] + 2.0 * grid.res
            near[hit] = False
            i, j = np.nonzero(near)
            if i.size:
                proven = boxes.distance(W[i, j]) < r[j] - MARGIN
                hit[i[proven]] = True
        return hit


def _inscribed_balls(V: np.ndarray) -> list[tuple[np.ndarray, float]]:
    """Up to BALLS_PER_LINK balls inside the hull of ``V`` along its principal axis."""
    from scipy.optimize import linprog
    from scipy.spatial import ConvexHull

    try:
        eq = ConvexHull(V).equations
    except Exception:
        return []
    N, d = eq[:, :3], eq[:, 3]
    m = V.mean(axis=0)
    _, _, vt = np.linalg.svd(V - m, full_matrices=False)
    axis = vt[0]
    t = (V - m) @ axis
    balls: list[tuple[np.ndarray, float]] = []
    for s in np.linspace(t.min(), t.max(), BALLS_PER_LINK + 2)[1:-1]:
        # max r s.t. N x + d + r <= 0 and axis . x = axis . (m + s axis)
        res = linprog(
            c=[0, 0, 0, -1],
            A_ub=np.hstack([N, np.ones((len(N), 1))]),
            b_ub=-d,
            A_eq=np.append(axis, 0.0)[None],
            b_eq=[axis @ m + s],
            bounds=[(None, None)] * 3 + [(0, None)],
            method="highs",
        )
        if not res.success:
            continue
        c, r = res.x[:3], float(res.x[3])
        r = min(r, float(-(N @ c + d).max()))  # re-measure: never trust the LP's rounding
        if r < MIN_RADIUS:
            continue
        if any(np.linalg.norm(c - c2) + r <= r2 + 1e-9 for c2, r2 in balls):
            continue
        balls.append((c, r * (1 - 1e-6)))
    return balls
