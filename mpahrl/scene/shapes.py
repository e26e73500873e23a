"""SAPIEN/PhysX collision shapes -> Drake geometry, exactly (same size, same pose).

Every PhysX shape type has a Drake twin: box, sphere, capsule and cylinder (PhysX's long axis
is x, Drake's is z, hence a fixed rotation), convex mesh (the cooked hull's vertices), plane
(a slab whose top face is the plane). A non-convex triangle mesh (static scenery such as ReplicaCAD's stage) becomes
one thin convex prism per triangle: Drake would otherwise replace it by its convex hull, which
for a room is the whole room.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mpahrl.errors import MpahrlError

TRIANGLE_SHELL = 0.002
"""Thickness (m) of the prism that stands in for each triangle of a non-convex mesh."""
MAX_TRIANGLES = 200_000
PLANE_SLAB_WIDTH = 1000.0
PLANE_SLAB_DEPTH = 10.0


class SceneMirrorError(MpahrlError):
    """A SAPIEN scene cannot be mirrored into Drake (unsupported shape, too large a mesh)."""


@dataclass(frozen=True)
class DrakeShape:
    """A Drake shape with its pose in the owning body (link/actor) frame."""

    shape: object
    X_BG: object  # pydrake.math.RigidTransform
    kind: str


def sapien_pose_to_rigid_transform(pose):
    """sapien.Pose (p, q wxyz) -> pydrake RigidTransform."""
    from pydrake.common.eigen_geometry import Quaternion
    from pydrake.math import RigidTransform, RotationMatrix

    q = np.asarray(pose.q, dtype=np.float64)
    q = q / np.linalg.norm(q)
    return RigidTransform(RotationMatrix(Quaternion(q)), np.asarray(pose.p, dtype=np.float64))


def _obj_text(vertices: np.ndarray, triangles: np.ndarray) -> str:
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in triangles]
    return "\n".join(lines) + "\n"


def convex_from_vertices(vertices: np.ndarray, triangles: np.ndarray | None, name: str):
    """A Drake ``Convex`` from in-memory vertices (Drake computes the hull itself)."""
    from pydrake.common import MemoryFile
    from pydrake.geometry import Convex, InMemoryMesh

    if triangles is None or len(triangles) == 0:
        triangles = np.array([[0, 1, 2]]) if len(vertices) >= 3 else np.zeros((0, 3), int)
    return Convex(InMemoryMesh(mesh_file=MemoryFile(_obj_text(vertices, triangles), ".obj", name)))


def _triangle_prisms(vertices: np.ndarray, triangles: np.ndarray, name: str) -> list:
    out = []
    for k, tri in enumerate(triangles):
        p = vertices[tri]
        n = np.cross(p[1] - p[0], p[2] - p[0])
        norm = np.linalg.norm(n)
        if norm < 1e-12:
            continue  # degenerate triangle
        n = n / norm * (TRIANGLE_SHELL / 2)
        prism = np.concatenate([p + n, p - n])
        out.append(
            convex_from_vertices(
                prism,
                np.array([[0, 1, 2], [3, 5, 4], [0, 3, 4], [0, 4, 1], [1, 4, 5], [1, 5, 2], [2, 5, 3], [2, 3, 0]]),
                f"{name}_{k}",
            )
        )
    return out


def drake_shapes(shape, name: str) -> list[DrakeShape]:
    """Drake shapes (and their poses in the SAPIEN body frame) of one PhysX collision shape."""
    import sapien.physx as px
    from pydrake.geometry import Box, Capsule, Cylinder, Sphere
    from pydrake.math import RigidTransform, RotationMatrix

    X = sapien_pose_to_rigid_transform(shape.get_local_pose())
    z_to_x = RigidTransform(RotationMatrix.MakeYRotation(math.pi / 2))  # Drake z -> PhysX x
    if isinstance(shape, px.PhysxCollisionShapeBox):
        return [DrakeShape(Box(*(2 * np.asarray(shape.half_size, dtype=np.float64))), X, "box")]
    if isinstance(shape, px.PhysxCollisionShapeSphere):
        return [DrakeShape(Sphere(float(shape.radius)), X, "sphere")]
    if isinstance(shape, px.PhysxCollisionShapeCapsule):
        return [DrakeShape(Capsule(float(shape.radius), 2 * float(shape.half_length)), X @ z_to_x, "capsule")]
    if isinstance(shape, px.PhysxCollisionShapeCylinder):
        return [DrakeShape(Cylinder(float(shape.radius), 2 * float(shape.half_length)), X @ z_to_x, "cylinder")]
    if isinstance(shape, px.PhysxCollisionShapePlane):
        # PhysX plane: the half-space x <= 0 of the shape frame. Drake's HalfSpace has no
        # signed distance to convex shapes, so it becomes a slab 1 km wide and 10 m deep
        # whose top face is the plane (identical anywhere a robot can be).
        slab = RigidTransform([-PLANE_SLAB_DEPTH / 2, 0.0, 0.0])
        return [DrakeShape(Box(PLANE_SLAB_DEPTH, PLANE_SLAB_WIDTH, PLANE_SLAB_WIDTH), X @ slab, "plane")]
    if isinstance(shape, px.PhysxCollisionShapeConvexMesh):
        v = np.asarray(shape.get_vertices(), dtype=np.float64) * np.asarray(shape.get_scale(), dtype=np.float64)
        return [DrakeShape(convex_from_vertices(v, np.asarray(shape.get_triangles()), name), X, "convex")]
    if isinstance(shape, px.PhysxCollisionShapeTriangleMesh):
        v = np.asarray(shape.get_vertices(), dtype=np.float64) * np.asarray(shape.get_scale(), dtype=np.float64)
        tris = np.asarray(shape.get_triangles(), dtype=np.int64)
        if len(tris) > MAX_TRIANGLES:
            raise SceneMirrorError(
                f"{name}: non-convex mesh with {len(tris)} triangles (> {MAX_TRIANGLES}); decompose it into convex parts "
                "(e.g. ActorBuilder.add_multiple_convex_collisions_from_file(..., decomposition='coacd')) before mirroring"
            )
        return [DrakeShape(s, X, "triangle_prism") for s in _triangle_prisms(v, tris, name)]
    raise SceneMirrorError(f"{name}: unsupported PhysX collision shape {type(shape).__name__}")
