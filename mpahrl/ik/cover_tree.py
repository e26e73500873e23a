"""Sphere trees that *cover* the Fetch's collision geometry, for a batched "proven free" test.

Every robot collision geometry (its convex hull; a primitive by a polytope around it) gets a
tree of spheres fixed in the frame of the arm-chain link it moves with (the base for the
bodies welded to it), with the head at rest and the fingers at a given opening. The root holds
the whole hull; a node's children split its box (in the hull's principal frame) in two along
each side longer than half its longest, and a child is kept unless one face plane of the hull
leaves its whole box outside. So every hull point lies in some node of every level, and a
geometry whose nodes, expanded where they come near an obstacle, all stay clear of it is
collision-free. The dual of :mod:`mpahrl.ik.arm_spheres` (balls inside the links: proof of
collision).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpahrl.errors import ConfigurationError
from mpahrl.ik.arm_kinematics import ArmChain
from mpahrl.robot.fetch_spec import BASE_JOINTS, FINGER_JOINTS, TCP_LINK
from mpahrl.scene.footprint import local_points

LEAF_RADIUS = 0.02
"""m: nodes are split until their sphere is this small (a contact shallower than about this
much is left to Drake)."""
FINE_LINKS = ("elbow_flex_link", "forearm_roll_link", "wrist_flex_link", "wrist_roll_link", TCP_LINK)
"""Chain links (and the bodies rigid with them) whose trees go down to ``FINE_LEAF_RADIUS``: in
a grasp the forearm and wrist pass within a centimetre of the surface the object stands on."""
FINE_LEAF_RADIUS = 0.006
"""m: their leaf size (layout 0's mug: 0.02 proves 6 273 of 16 000 candidates free, 0.006 on
these links 9 528, 0.006 everywhere 10 102 with 16x the nodes)."""

_ARRAYS = ("geom_link", "roots", "node_geom", "center", "radius", "child0", "n_child")


@dataclass
class CoverTree:
    geometries: tuple  # (G,) Drake geometry ids
    geom_link: np.ndarray  # (G,) index into ArmChain.link_frames, -1 for the base frame
    roots: np.ndarray  # (G,) root node of each geometry
    node_geom: np.ndarray  # (M,) geometry index of each node
    center: np.ndarray  # (M, 3) in the frame of the node's link
    radius: np.ndarray  # (M,)
    child0: np.ndarray  # (M,) first child (children are contiguous), -1 at a leaf
    n_child: np.ndarray  # (M,)

    @classmethod
    def from_twin(
        cls,
        twin,
        chain: ArmChain,
        finger_opening: float,
        leaf_radius: float = LEAF_RADIUS,
        fine_leaf_radius: float = FINE_LEAF_RADIUS,
    ) -> "CoverTree":
        geoms, links, nodes = [], [], []
        fine = {i for i, name in enumerate(chain_link_names(twin, chain)) if name in FINE_LINKS}
        for g, k, V in robot_hulls(twin, chain, finger_opening):
            geoms.append(g)
            links.append(k)
            nodes.append(_tree(V, fine_leaf_radius if k in fine else leaf_radius))
        sizes = [len(n[1]) for n in nodes]
        offs = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        return cls(
            tuple(geoms),
            np.asarray(links, dtype=np.int64),
            offs,
            np.repeat(np.arange(len(nodes)), sizes),
            np.concatenate([n[0] for n in nodes]).reshape(-1, 3),
            np.concatenate([n[1] for n in nodes]),
            np.concatenate([np.where(n[2] >= 0, n[2] + o, -1) for n, o in zip(nodes, offs)]).astype(np.int64),
            np.concatenate([n[3] for n in nodes]).astype(np.int64),
        )

    def arrays(self) -> dict[str, np.ndarray]:
        """Everything but the geometry ids (which belong to one twin), for storing."""
        return {k: getattr(self, k) for k in _ARRAYS}

    @classmethod
    def from_arrays(cls, geometries: tuple, arrays: dict) -> "CoverTree":
        """A stored tree given to a twin's robot geometries (in :func:`robot_geometry_poses` order)."""
        if len(geometries) != len(arrays["roots"]):
            raise ConfigurationError(
                f"cover tree: {len(arrays['roots'])} stored geometries, the twin has {len(geometries)}"
            )
        return cls(tuple(geometries), *(np.asarray(arrays[k]) for k in _ARRAYS))

    def children(self, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(children of ``nodes`` concatenated, index of each one's parent in ``nodes``)."""
        cnt = self.n_child[nodes]
        parent = np.repeat(np.arange(len(nodes)), cnt)
        start = np.repeat(self.child0[nodes], cnt)
        run = np.arange(len(parent)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        return start + run, parent


def chain_link_names(twin, chain: ArmChain) -> list[str]:
    """The links of ``ArmChain.link_frames`` in order (the moving joints' children, the TCP link)."""
    return [twin.spec.joints[j.name].child for j in chain.moving] + [TCP_LINK]


def robot_geometry_poses(twin, chain: ArmChain, finger_opening: float):
    """(geometry id, chain link index or -1 for the base, shape, R_LG, p_LG) for every robot
    collision geometry: its pose in the frame of the arm-chain link it is rigid with (the base
    frame for the bodies welded to the base), the head at rest and the fingers at
    ``finger_opening``. Shared by every robot cover (these trees, the incremental update's
    spheres)."""
    spec, plant = twin.spec, twin.plant
    q = spec.rest_qpos.copy()
    q[spec.indices(BASE_JOINTS)] = 0.0
    q[spec.indices(FINGER_JOINTS)] = finger_opening
    saved = plant.GetPositions(twin.plant_context, twin.robot).copy()
    twin.set_robot_q(q, validate=False)
    try:
        links = chain_link_names(twin, chain)
        parent = {j.child: j.parent for j in spec.joints.values()}
        P, R = chain.link_frames(q[chain.index_in_q][None])
        X_WT = plant.EvalBodyPoseInWorld(twin.plant_context, twin.robot_bodies[TCP_LINK])
        if np.linalg.norm(X_WT.translation() - P[0, -1]) > 1e-4:
            raise ConfigurationError(
                "robot cover: the arm chain's gripper_link is not where Drake puts it with the base at the "
                "origin (a robot root offset in the twin?); the cover would be unsound"
            )
        qo, insp = twin.query_object(), twin.scene_graph.model_inspector()
        out = []
        for bname, body in twin.robot_bodies.items():
            k, b = -1, bname
            while b in parent:  # up the tree to the chain link it is rigid with (base: -1)
                if b in links:
                    k = links.index(b)
                    break
                b = parent[b]
            for g in plant.GetCollisionGeometriesForBody(body):
                X = qo.GetPoseInWorld(g)  # base at the origin: world = base frame
                R_WG, p_WG = X.rotation().matrix(), X.translation()
                if k < 0:
                    out.append((g, k, insp.GetShape(g), R_WG, p_WG))
                else:
                    out.append((g, k, insp.GetShape(g), R[0, k].T @ R_WG, R[0, k].T @ (p_WG - P[0, k])))
    finally:
        plant.SetPositions(twin.plant_context, twin.robot, saved)
    return out


def robot_hulls(twin, chain: ArmChain, finger_opening: float):
    """(geometry id, chain link index or -1, (n, 3) vertices in that link's frame whose hull
    contains the geometry) for every robot collision geometry (see robot_geometry_poses)."""
    return [
        (g, k, local_points(shape) @ R_LG.T + p_LG)
        for g, k, shape, R_LG, p_LG in robot_geometry_poses(twin, chain, finger_opening)
    ]


def _tree(V: np.ndarray, leaf_radius: float):
    """Sphere tree over the hull of ``V`` (n, 3): (centres, radii, first child or -1, child
    counts), level by level, the root at 0."""
    from scipy.spatial import ConvexHull, QhullError

    m = V.mean(axis=0)
    _, _, axes = np.linalg.svd(V - m, full_matrices=False)
    L = (V - m) @ axes.T  # principal frame
    try:
        eq = ConvexHull(L).equations
    except QhullError:  # flat: no culling
        eq = np.zeros((0, 4))
    lo, hi = L.min(axis=0), L.max(axis=0)
    corners = np.array([[sx, sy, sz] for sx in (0, 1) for sy in (0, 1) for sz in (0, 1)], dtype=np.float64)
    halves = corners * 0.5  # the 8 child offsets (in units of the parent's side) of a full split
    A, B = lo[None], hi[None]
    levels = []  # (centres, radii, child counts) per level
    while len(A):
        c, side = 0.5 * (A + B), B - A
        r = 0.5 * np.linalg.norm(side, axis=1)
        if not levels:  # the root: no farther than the farthest vertex (the hull is their hull)
            r = np.minimum(r, np.linalg.norm(L - c[0], axis=1).max())
        split = (side > 0.5 * side.max(axis=1, keepdims=True)) & (r > leaf_radius)[:, None]
        # candidate children: the 8 half-boxes, collapsed along sides that are not split
        f = np.where(split[:, None, :], halves[None], 0.0)  # (n, 8, 3) lower-corner fractions
        w = np.where(split, 0.5, 1.0)[:, None, :] * side[:, None, :]
        KA = A[:, None, :] + f * side[:, None, :]
        KB = KA + w
        # duplicates where a side is not split: keep the corner combinations that are distinct
        distinct = np.all((corners[None] == 0) | split[:, None, :], axis=2)  # (n, 8)
        keep = distinct & (r > leaf_radius)[:, None]
        if len(eq):
            # a child box lies wholly outside face f when its lowest corner along the face
            # normal n does: n . KA + sum_d min(n_d w_d, 0) + d > 0 (w: the children's sides)
            N, d0 = eq[:, :3], eq[:, 3]
            for a in range(0, len(A), 2048):
                wa = w[a : a + 2048, 0]  # (m, 3): the same for the 8 children of a parent
                low = np.minimum(wa[:, None, :] * N[None], 0.0).sum(axis=2) + d0  # (m, F)
                out = np.any(KA[a : a + 2048] @ N.T + low[:, None, :] > 1e-12, axis=2)  # (m, 8)
                keep[a : a + 2048] &= ~out
        levels.append((m + c @ axes, r * (1 + 1e-9) + 1e-9, keep.sum(axis=1)))
        A, B = KA[keep], KB[keep]
    centres = np.concatenate([lv[0] for lv in levels])
    radii = np.concatenate([lv[1] for lv in levels])
    count = np.concatenate([lv[2] for lv in levels])
    first = np.where(count > 0, 1 + np.cumsum(count) - count, -1)
    return centres, radii, first, count
