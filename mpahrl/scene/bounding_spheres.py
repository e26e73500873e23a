"""Bounding spheres of Drake collision geometries: a cheap, sound lower bound on the distance
of two geometries (their centres' distance less both radii) that spares the exact pair query
when the spheres are apart. The twin uses it for the gripper-contact pairs that the collision
filters leave to one Drake query each."""

from __future__ import annotations

import math

import numpy as np


def shape_sphere(shape) -> tuple[np.ndarray, float] | None:
    """(centre in the shape's frame, radius) of a sphere holding the whole Drake ``shape``, or
    None for a shape without a bound (a half space, an unknown type)."""
    name = type(shape).__name__
    zero = np.zeros(3)
    if name == "Box":
        return zero, 0.5 * float(np.linalg.norm(shape.size()))
    if name == "Sphere":
        return zero, float(shape.radius())
    if name == "Cylinder":
        return zero, math.hypot(shape.radius(), 0.5 * shape.length())
    if name == "Capsule":
        return zero, float(shape.radius()) + 0.5 * float(shape.length())
    if name == "Ellipsoid":
        return zero, float(max(shape.a(), shape.b(), shape.c()))
    if name in ("Convex", "Mesh"):
        V = _hull_vertices(shape)
        c = 0.5 * (V.min(axis=0) + V.max(axis=0))
        return c, float(np.linalg.norm(V - c, axis=1).max())
    return None


def geometry_sphere(inspector, geometry_id) -> tuple[np.ndarray, float] | None:
    """:func:`shape_sphere` of a geometry (None: callers then query Drake)."""
    return shape_sphere(inspector.GetShape(geometry_id))


def _hull_vertices(shape) -> np.ndarray:
    """Convex hull vertices of a Convex / Mesh shape in its frame (scale applied)."""
    hull = shape.GetConvexHull()
    return np.array([hull.vertex(i) for i in range(hull.num_vertices())], dtype=np.float64)


def _shape_points(inspector, geometry_id) -> np.ndarray:
    """Points in the geometry's frame whose convex hull holds the shape."""
    shape = inspector.GetShape(geometry_id)
    if type(shape).__name__ in ("Convex", "Mesh"):
        return _hull_vertices(shape)
    bound = shape_sphere(shape)
    if bound is None:
        raise ValueError(f"no bounding sphere for a {type(shape).__name__}")
    corners = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, -1).T
    return bound[0] + bound[1] * corners  # the cube around the sphere


def hand_sphere(plant, inspector, robot, palm_body, finger_bodies, finger_joints) -> tuple[np.ndarray, float]:
    """(centre in ``palm_body``'s frame, radius) of a sphere holding the palm's and the fingers'
    collision geometry at every finger opening: the fingers' hull points at both ends of their
    prismatic travel (whose hull holds the sweep) with the palm's, in the palm's frame. Drawn on
    a scratch context, so the caller's state is untouched."""
    ctx = plant.CreateDefaultContext()
    joints = [plant.GetJointByName(n, robot) for n in finger_joints]
    points = []
    for end in (0, 1):
        for j in joints:
            limit = j.position_lower_limits()[0] if end == 0 else j.position_upper_limits()[0]
            j.set_translation(ctx, float(limit))
        for body in (palm_body, *finger_bodies):
            X_PB = plant.CalcRelativeTransform(ctx, palm_body.body_frame(), body.body_frame())
            for g in plant.GetCollisionGeometriesForBody(body):
                X_PG = X_PB @ inspector.GetPoseInFrame(g)
                points.append(_shape_points(inspector, g) @ X_PG.rotation().matrix().T + X_PG.translation())
    P = np.concatenate(points)
    c = 0.5 * (P.min(axis=0) + P.max(axis=0))
    return c, float(np.linalg.norm(P - c, axis=1).max())
