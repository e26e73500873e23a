"""Procedural apartment layouts as plain data (no simulator needed).

A layout is a kitchen and a living/dining area joined by a doorway, with furniture built from
boxes, two articulated fixtures (a kitchen counter with a drawer, a fridge with a door) and
graspable objects on receptacles. Everything is derived deterministically from the layout
index: ``make_layout(i)`` always returns the same layout, and every returned layout has
passed :func:`check_navigable` (a collision-free base path links all receptacles).

Frames: world z up, floor at z = 0. A fixture's local frame has x pointing out of its front,
y to its left, origin at the centre of its footprint on the floor. Fixtures stand at yaw
0, 90, 180 or 270 degrees, so their footprints are axis-aligned rectangles in the world.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

Vec3 = tuple[float, float, float]

APARTMENT_SIZE = (9.0, 6.0)
"""Floor extent (m): kitchen x in [0, 4], living/dining x in [4, 9]."""
INTERIOR_WALL_X = 4.0
WALL_THICKNESS = 0.1
WALL_HEIGHT = 2.5
DOORWAY_WIDTH = 1.2
ROBOT_RADIUS = 0.36
"""Fetch base radius (its hull spans +-0.28 m) plus a margin, for navigability."""
GRID_RES = 0.05

N_LAYOUTS = 10
SPLITS = {"train": tuple(range(8)), "val": (8, 9)}


@dataclass(frozen=True)
class BoxPart:
    """An axis-aligned box in the frame of the body it belongs to."""

    name: str
    center: Vec3
    half_size: Vec3
    color: tuple[float, float, float, float] = (0.6, 0.5, 0.4, 1.0)


@dataclass(frozen=True)
class JointSpec:
    """A 1-DoF joint of a fixture: ``origin`` and unit ``axis`` in the fixture's local frame."""

    name: str
    type: str  # "prismatic" | "revolute"
    origin: Vec3
    axis: Vec3
    lower: float
    upper: float


@dataclass(frozen=True)
class LinkSpec:
    """A moving part of a fixture; ``parts`` are in the fixture frame at joint position 0."""

    name: str
    joint: JointSpec
    parts: tuple[BoxPart, ...]


@dataclass(frozen=True)
class Receptacle:
    """A surface objects can stand on: ``center`` (top surface centre) and ``half_extent`` in
    the fixture frame; ``link`` is the moving link it belongs to (``None``: the fixture body)."""

    name: str
    kind: str  # "open" | "drawer" | "fridge"
    center: Vec3
    half_extent: tuple[float, float]
    link: str | None = None


@dataclass(frozen=True)
class Handle:
    """Graspable handle of an articulated fixture: a point on ``link`` (fixture frame, q = 0)."""

    link: str
    center: Vec3
    half_size: Vec3


@dataclass(frozen=True)
class Fixture:
    """Furniture: static boxes plus optional articulated links, placed at (x, y, yaw)."""

    name: str
    category: str
    x: float
    y: float
    yaw: float
    parts: tuple[BoxPart, ...]
    links: tuple[LinkSpec, ...] = ()
    receptacles: tuple[Receptacle, ...] = ()
    handle: Handle | None = None
    approach: tuple[tuple[float, float], ...] = ()
    """Base positions (fixture frame xy) from which it is used."""
    clearance: tuple[tuple[float, float, float, float], ...] = ()
    """Local rectangles (x0, y0, x1, y1) that other furniture and the walls must leave free (door sweep)."""

    @property
    def articulated(self) -> bool:
        return bool(self.links)

    def to_world(self, p) -> np.ndarray:
        """Fixture-frame point(s) to world."""
        p = np.asarray(p, dtype=np.float64)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        if p.shape[-1] == 2:
            return p @ R[:2, :2].T + [self.x, self.y]
        return p @ R.T + [self.x, self.y, 0.0]

    def to_local(self, p) -> np.ndarray:
        """World (x, y) point(s) to the fixture frame (the inverse of ``to_world`` in the plane)."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return (np.asarray(p, dtype=np.float64) - [self.x, self.y]) @ np.array([[c, -s], [s, c]])

    def world_rect(self, x0: float, y0: float, x1: float, y1: float) -> tuple[float, float, float, float]:
        """World AABB of a local rectangle (exact: yaw is a multiple of 90 degrees)."""
        pts = self.to_world(np.array([[x0, y0], [x1, y0], [x0, y1], [x1, y1]]))
        return float(pts[:, 0].min()), float(pts[:, 1].min()), float(pts[:, 0].max()), float(pts[:, 1].max())

    def footprint(self) -> tuple[float, float, float, float]:
        """World AABB of the fixture (all parts, links at q = 0)."""
        allparts = list(self.parts) + [p for l in self.links for p in l.parts]
        lo = np.min([np.subtract(p.center, p.half_size)[:2] for p in allparts], axis=0)
        hi = np.max([np.add(p.center, p.half_size)[:2] for p in allparts], axis=0)
        return self.world_rect(lo[0], lo[1], hi[0], hi[1])


@dataclass(frozen=True)
class ObjectSpec:
    """A graspable object built from primitives (sizes in m, mass in kg)."""

    name: str
    category: str
    shape: str  # "box" | "sphere" | "cylinder" | "bowl" | "mug" | "bottle"
    dims: tuple[float, ...]
    mass: float
    color: tuple[float, float, float, float] = (0.8, 0.2, 0.2, 1.0)

    @property
    def radius_xy(self) -> float:
        """Radius of the object's footprint (for placement spacing)."""
        if self.shape == "box":
            return float(math.hypot(self.dims[0], self.dims[1]))
        if self.shape == "mug":
            return float(self.dims[0] + 0.025)
        return float(self.dims[0])

    @property
    def half_height(self) -> float:
        return {
            "box": lambda d: d[2],
            "sphere": lambda d: d[0],
            "cylinder": lambda d: d[1],
            "bowl": lambda d: d[1],
            "mug": lambda d: d[1],
            "bottle": lambda d: d[1] + d[3],
        }[self.shape](self.dims)


BOWL_FOOT = 0.6
"""The bowl's wall starts at this fraction of its rim radius at the bottom and flares to the rim."""


def bowl_wall_radius(o: ObjectSpec, z: float) -> float:
    """Radius of the bowl wall's mid-surface at height ``z`` in the bowl's frame (centre at 0)."""
    r, hh = o.dims[0], o.dims[1]
    return float(r * (BOWL_FOOT + (1.0 - BOWL_FOOT) * (z + hh) / (2.0 * hh)))


def bowl_flare(o: ObjectSpec) -> float:
    """Angle (rad) of the bowl's wall from the vertical (its top leans outwards)."""
    return float(math.atan2(bowl_wall_radius(o, o.dims[1]) - bowl_wall_radius(o, -o.dims[1]), 2.0 * o.dims[1]))


def object_spec(name: str) -> ObjectSpec:
    for o in OBJECTS:
        if o.name == name:
            return o
    raise KeyError(name)


# dims: box (hx, hy, hz); sphere (r,); cylinder (r, half_h); bowl (r, half_h, wall);
# mug (r, half_h); bottle (r, half_h_body, neck_r, neck_half_h). Widest grasp <= 0.09 m.
OBJECTS: tuple[ObjectSpec, ...] = (
    ObjectSpec("bowl", "bowl", "bowl", (0.075, 0.03, 0.006), 0.20, (0.85, 0.85, 0.9, 1.0)),
    ObjectSpec("apple", "apple", "sphere", (0.04,), 0.15, (0.8, 0.1, 0.1, 1.0)),
    ObjectSpec("cracker_box", "box", "box", (0.03, 0.08, 0.105), 0.40, (0.9, 0.3, 0.1, 1.0)),
    ObjectSpec("sugar_box", "box", "box", (0.0225, 0.045, 0.085), 0.30, (0.95, 0.9, 0.4, 1.0)),
    ObjectSpec("soup_can", "can", "cylinder", (0.033, 0.05), 0.35, (0.8, 0.1, 0.15, 1.0)),
    ObjectSpec("chef_can", "can", "cylinder", (0.045, 0.065), 0.45, (0.2, 0.4, 0.8, 1.0)),
    ObjectSpec("mug", "mug", "mug", (0.04, 0.045), 0.25, (0.2, 0.6, 0.3, 1.0)),
    ObjectSpec("bottle", "bottle", "bottle", (0.035, 0.08, 0.015, 0.03), 0.30, (0.3, 0.7, 0.9, 1.0)),
    ObjectSpec("pudding_box", "box", "box", (0.0175, 0.045, 0.055), 0.20, (0.6, 0.35, 0.2, 1.0)),
)
TIDY_ITEMS = tuple(o.name for o in OBJECTS if o.name not in ("bowl", "apple"))


@dataclass(frozen=True)
class Placement:
    """Where an object starts: on ``receptacle``, world position of its centre, yaw."""

    object: str
    receptacle: str
    position: Vec3
    yaw: float


@dataclass(frozen=True)
class Layout:
    index: int
    split: str
    size: tuple[float, float]
    doorway: tuple[float, float]
    """y range of the doorway in the interior wall."""
    walls: tuple[BoxPart, ...]
    fixtures: tuple[Fixture, ...]
    objects: tuple[ObjectSpec, ...]
    placements: tuple[Placement, ...]
    attempts: int = field(default=1, compare=False)

    def fixture(self, name: str) -> Fixture:
        for f in self.fixtures:
            if f.name == name:
                return f
        raise KeyError(name)

    def receptacles(self) -> dict[str, tuple[Fixture, Receptacle]]:
        return {r.name: (f, r) for f in self.fixtures for r in f.receptacles}

    def receptacle_world(self, name: str) -> tuple[np.ndarray, tuple[float, float, float, float]]:
        """Top-surface centre (world, q = 0) and world AABB of receptacle ``name``."""
        f, r = self.receptacles()[name]
        c = f.to_world(r.center)
        hx, hy = r.half_extent
        return c, f.world_rect(r.center[0] - hx, r.center[1] - hy, r.center[0] + hx, r.center[1] + hy)

    def placement(self, obj: str) -> Placement:
        for p in self.placements:
            if p.object == obj:
                return p
        raise KeyError(obj)


# --- fixtures (local frames) ---------------------------------------------------------------
WOOD = (0.55, 0.4, 0.28, 1.0)
WHITE = (0.92, 0.92, 0.9, 1.0)
METAL = (0.3, 0.3, 0.32, 1.0)
FABRIC = (0.35, 0.4, 0.55, 1.0)


def _box(name, x0, y0, z0, x1, y1, z1, color=WOOD) -> BoxPart:
    return BoxPart(
        name, ((x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2), ((x1 - x0) / 2, (y1 - y0) / 2, (z1 - z0) / 2), color
    )


def kitchen_counter(x: float, y: float, yaw: float, name: str = "kitchen_counter") -> Fixture:
    """2 m x 0.6 m counter, 0.9 m high, with a 0.5 m drawer (0.4 m travel) under the top."""
    d, w, h, top = 0.3, 1.0, 0.9, 0.04
    cav_y, cav_z0, cav_z1 = 0.28, 0.62, h - top
    parts = (
        _box("top", -d, -w, h - top, d, w, h, WHITE),
        _box("left", -d, -w, 0.0, d, -cav_y, h - top),
        _box("right", -d, cav_y, 0.0, d, w, h - top),
        _box("below", -d, -cav_y, 0.0, d, cav_y, cav_z0),
        _box("back", -d, -cav_y, cav_z0, -d + 0.02, cav_y, cav_z1),
    )
    # drawer tray at q = 0: front panel flush with the counter front (x = +d)
    dx0, dx1, dy, dz0 = -d + 0.03, d, 0.26, cav_z0 + 0.005
    drawer = (
        _box("bottom", dx0, -dy, dz0, dx1 - 0.02, dy, dz0 + 0.01, WHITE),
        _box("side_l", dx0, dy - 0.01, dz0, dx1 - 0.02, dy, dz0 + 0.12, WHITE),
        _box("side_r", dx0, -dy, dz0, dx1 - 0.02, -dy + 0.01, dz0 + 0.12, WHITE),
        _box("rear", dx0, -dy, dz0, dx0 + 0.01, dy, dz0 + 0.12, WHITE),
        _box("front", dx1 - 0.02, -dy - 0.01, cav_z0 + 0.002, dx1, dy + 0.01, cav_z1 - 0.002, WOOD),
        _box("handle", dx1 + 0.03, -0.07, 0.74, dx1 + 0.045, 0.07, 0.765, METAL),
        _box("handle_l", dx1, -0.07, 0.745, dx1 + 0.03, -0.055, 0.76, METAL),
        _box("handle_r", dx1, 0.055, 0.745, dx1 + 0.03, 0.07, 0.76, METAL),
    )
    joint = JointSpec("drawer_joint", "prismatic", (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.0, 0.4)
    return Fixture(
        name,
        "kitchen_counter",
        x,
        y,
        yaw,
        parts,
        links=(LinkSpec("drawer", joint, drawer),),
        receptacles=(
            Receptacle("counter_top", "open", (0.0, 0.6, h), (0.22, 0.32)),
            # the front of the tray: exposed (not under the top) once the drawer is open
            Receptacle("drawer", "drawer", (0.13, 0.0, dz0 + 0.01), (0.06, 0.16), link="drawer"),
        ),
        handle=Handle("drawer", (dx1 + 0.0375, 0.0, 0.7525), (0.0075, 0.07, 0.0125)),
        approach=((d + 0.95, 0.0), (d + 0.6, 0.6)),
        clearance=((d, -0.5, d + 0.9, 0.5),),
    )


def fridge(x: float, y: float, yaw: float, name: str = "fridge") -> Fixture:
    """0.7 m x 0.7 m x 1.8 m fridge; compartment 0.3-1.75 m with a shelf at 0.95 m; the
    door hinges on the right front edge and opens 0-1.9 rad (positive = open)."""
    d, w, h, t = 0.35, 0.35, 1.8, 0.04
    z0 = 0.3
    parts = (
        _box("base", -d, -w, 0.0, d, w, z0, WHITE),
        _box("back", -d, -w, z0, -d + t, w, h, WHITE),
        _box("left", -d, w - t, z0, d, w, h, WHITE),
        _box("right", -d, -w, z0, d, -w + t, h, WHITE),
        _box("roof", -d, -w, h - t, d, w, h, WHITE),
        _box("shelf", -d + t, -w + t, 0.93, d - 0.05, w - t, 0.95, (0.85, 0.9, 0.95, 1.0)),
    )
    door = (
        _box("panel", d, -w, z0, d + 0.04, w, h, WHITE),
        _box("handle", d + 0.07, w - 0.08, 0.95, d + 0.09, w - 0.06, 1.35, METAL),
        _box("handle_t", d + 0.04, w - 0.08, 1.31, d + 0.07, w - 0.06, 1.33, METAL),
        _box("handle_b", d + 0.04, w - 0.08, 0.97, d + 0.07, w - 0.06, 0.99, METAL),
    )
    # hinge on the right edge; the axis is -z so that a positive angle swings the door out
    joint = JointSpec("door_joint", "revolute", (d + 0.02, -w, 0.0), (0.0, 0.0, -1.0), 0.0, 1.9)
    return Fixture(
        name,
        "fridge",
        x,
        y,
        yaw,
        parts,
        links=(LinkSpec("door", joint, door),),
        receptacles=(Receptacle("fridge_shelf", "fridge", (-0.02, 0.0, 0.95), (0.2, 0.22)),),
        handle=Handle("door", (d + 0.08, w - 0.07, 1.15), (0.01, 0.01, 0.2)),
        approach=((d + 1.0, 0.2),),
        clearance=((d, -w - 0.3, d + 0.85, w + 0.1),),
    )


def table(x, y, yaw, name, hx, hy, h, category="table", receptacle=None) -> Fixture:
    leg = 0.03
    parts = [_box("top", -hx, -hy, h - 0.04, hx, hy, h)]
    for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
        cx, cy = sx * (hx - 0.05), sy * (hy - 0.05)
        parts.append(_box(f"leg{i}", cx - leg, cy - leg, 0.0, cx + leg, cy + leg, h - 0.04))
    m = ROBOT_RADIUS + 0.25
    return Fixture(
        name,
        category,
        x,
        y,
        yaw,
        tuple(parts),
        receptacles=(Receptacle(receptacle or name, "open", (0.0, 0.0, h), (hx - 0.06, hy - 0.06)),),
        approach=((hx + m, 0.0), (-hx - m, 0.0), (0.0, hy + m), (0.0, -hy - m)),
    )


def shelf(x, y, yaw, name="shelf") -> Fixture:
    d, w, h = 0.18, 0.45, 0.85
    parts = (
        _box("back", -d, -w, 0.0, -d + 0.02, w, h),
        _box("left", -d, w - 0.02, 0.0, d, w, h),
        _box("right", -d, -w, 0.0, d, -w + 0.02, h),
        _box("bottom", -d, -w, 0.0, d, w, 0.05),
        _box("mid", -d, -w, 0.4, d, w, 0.42),
        _box("top", -d, -w, h - 0.02, d, w, h),
    )
    return Fixture(
        name,
        "shelf",
        x,
        y,
        yaw,
        parts,
        receptacles=(Receptacle("shelf_top", "open", (0.0, 0.0, h), (0.1, 0.35)),),
        approach=((d + ROBOT_RADIUS + 0.3, 0.0),),
    )


def sofa(x, y, yaw, name="sofa") -> Fixture:
    d, w = 0.45, 1.0
    parts = (
        _box("seat", -d, -w, 0.0, d, w, 0.45, FABRIC),
        _box("backrest", -d, -w, 0.45, -d + 0.2, w, 0.85, FABRIC),
        _box("arm_l", -d, w - 0.15, 0.45, d, w, 0.65, FABRIC),
        _box("arm_r", -d, -w, 0.45, d, -w + 0.15, 0.65, FABRIC),
    )
    return Fixture(name, "sofa", x, y, yaw, parts)


def chair(x, y, yaw, name) -> Fixture:
    d = 0.22
    parts = (
        _box("seat", -d, -d, 0.42, d, d, 0.46),
        _box("backrest", -d, -d, 0.46, -d + 0.04, d, 0.9),
    ) + tuple(
        _box(
            f"leg{i}",
            sx * (d - 0.03) - 0.02,
            sy * (d - 0.03) - 0.02,
            0.0,
            sx * (d - 0.03) + 0.02,
            sy * (d - 0.03) + 0.02,
            0.42,
        )
        for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1)))
    )
    return Fixture(name, "chair", x, y, yaw, parts)


# --- generator -----------------------------------------------------------------------------
def make_walls(doorway: tuple[float, float]) -> tuple[BoxPart, ...]:
    W, H, t, h = APARTMENT_SIZE[0], APARTMENT_SIZE[1], WALL_THICKNESS, WALL_HEIGHT
    grey = (0.82, 0.8, 0.76, 1.0)
    walls = [
        _box("wall_south", -t, -t, 0, W + t, 0, h, grey),
        _box("wall_north", -t, H, 0, W + t, H + t, h, grey),
        _box("wall_west", -t, 0, 0, 0, H, h, grey),
        _box("wall_east", W, 0, 0, W + t, H, h, grey),
        _box("wall_mid_a", INTERIOR_WALL_X - t / 2, 0, 0, INTERIOR_WALL_X + t / 2, doorway[0], h, grey),
        _box("wall_mid_b", INTERIOR_WALL_X - t / 2, doorway[1], 0, INTERIOR_WALL_X + t / 2, H, h, grey),
    ]
    return tuple(walls)


def _against_wall(
    rng: np.random.Generator,
    room: tuple[float, float, float, float],
    depth: float,
    width: float,
    sides: tuple[str, ...],
) -> tuple[float, float, float]:
    """Pose (x, y, yaw) of a fixture whose back touches a wall of ``room`` (x0, y0, x1, y1)."""
    x0, y0, x1, y1 = room
    side = sides[int(rng.integers(len(sides)))]
    if side in ("south", "north"):
        x = float(rng.uniform(x0 + width + 0.05, x1 - width - 0.05))
        return (x, y0 + depth, math.pi / 2) if side == "south" else (x, y1 - depth, -math.pi / 2)
    y = float(rng.uniform(y0 + width + 0.05, y1 - width - 0.05))
    return (x0 + depth, y, 0.0) if side == "west" else (x1 - depth, y, math.pi)


def _rect_overlap(a, b, margin=0.0) -> bool:
    return a[0] < b[2] + margin and b[0] < a[2] + margin and a[1] < b[3] + margin and b[1] < a[3] + margin


def _generate(index: int, rng: np.random.Generator) -> tuple[tuple[float, float], list[Fixture]] | None:
    W, H = APARTMENT_SIZE
    d0 = float(rng.uniform(0.9, H - 0.9 - DOORWAY_WIDTH))
    doorway = (d0, d0 + DOORWAY_WIDTH)
    kitchen = (0.0, 0.0, INTERIOR_WALL_X - WALL_THICKNESS / 2, H)
    living = (INTERIOR_WALL_X + WALL_THICKNESS / 2, 0.0, W, H)
    fx: list[Fixture] = []
    x, y, yaw = _against_wall(rng, kitchen, 0.3, 1.0, ("north", "south"))
    fx.append(kitchen_counter(x, y, yaw))
    x, y, yaw = _against_wall(rng, kitchen, 0.35, 0.35, ("west", "north", "south"))
    fx.append(fridge(x, y, yaw))
    tx, ty = float(rng.uniform(5.4, 7.6)), float(rng.uniform(1.7, 4.3))
    tyaw = float(rng.choice([0.0, math.pi / 2]))
    dining = table(tx, ty, tyaw, "dining_table", 0.6, 0.4, 0.75, "dining_table")
    fx.append(dining)
    # chairs on the long sides of the dining table, pushed in
    n_chairs = int(rng.integers(2, 5))
    spots = [
        (0.0, 0.62, -math.pi / 2),
        (0.0, -0.62, math.pi / 2),
        (0.3, 0.62, -math.pi / 2),
        (-0.3, -0.62, math.pi / 2),
    ]
    for k in range(n_chairs):
        lx, ly, lyaw = spots[k]
        cx, cy = dining.to_world([lx, ly])
        fx.append(chair(float(cx), float(cy), tyaw + lyaw, f"chair_{k}"))
    x, y, yaw = _against_wall(rng, living, 0.45, 1.0, ("south", "north", "east"))
    fx.append(sofa(x, y, yaw))
    x, y, yaw = _against_wall(rng, living, 0.25, 0.25, ("south", "north", "east"))
    fx.append(table(x, y, yaw, "side_table", 0.25, 0.25, 0.6, "side_table"))
    x, y, yaw = _against_wall(rng, living, 0.18, 0.45, ("south", "north", "east"))
    fx.append(shelf(x, y, yaw))
    x, y, yaw = _against_wall(rng, kitchen, 0.3, 0.3, ("west", "north", "south"))
    fx.append(table(x, y, yaw, "kitchen_table", 0.3, 0.3, 0.75, "side_table", "kitchen_table"))

    # no overlaps (5 cm gap), nothing in a door sweep, the doorway approach stays free
    door_zone = (INTERIOR_WALL_X - 0.9, doorway[0] - 0.1, INTERIOR_WALL_X + 0.9, doorway[1] + 0.1)
    rects = [f.footprint() for f in fx]
    for i, a in enumerate(rects):
        if _rect_overlap(a, door_zone):
            return None
        for j in range(i):
            both_chairs_or_table = {fx[i].category, fx[j].category} <= {"chair", "dining_table"}
            if not both_chairs_or_table and _rect_overlap(a, rects[j], 0.05):
                return None
        for f in fx:
            if f is fx[i]:
                continue
            for c in f.clearance:
                if _rect_overlap(a, f.world_rect(*c)):
                    return None
    sweeps = [(k, f.world_rect(*c)) for k, f in enumerate(fx) for c in f.clearance]
    for m, (k, a) in enumerate(sweeps):  # door and drawer sweeps stay apart
        if any(k != k2 and _rect_overlap(a, b) for k2, b in sweeps[:m]):
            return None
    if any(_rect_overlap(a, _rect_of(w)) for _, a in sweeps for w in make_walls(doorway)):
        return None  # a wall in a sweep stops the door short of its range (and the hand that pulls it)
    return doorway, fx


def _rect_of(part: BoxPart) -> tuple[float, float, float, float]:
    """The floor rectangle (x0, y0, x1, y1) of an axis-aligned box in the world frame."""
    (cx, cy, _), (hx, hy, _) = part.center, part.half_size
    return cx - hx, cy - hy, cx + hx, cy + hy


def occupancy_grid(walls, fixtures, inflate: float = ROBOT_RADIUS, res: float = GRID_RES) -> np.ndarray:
    """Boolean grid [ix, iy] over the floor; True where a base of radius ``inflate`` collides."""
    W, H = APARTMENT_SIZE
    nx, ny = int(round(W / res)), int(round(H / res))
    xs = (np.arange(nx) + 0.5) * res
    ys = (np.arange(ny) + 0.5) * res
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    occ = np.zeros((nx, ny), dtype=bool)
    rects = [
        (
            w.center[0] - w.half_size[0],
            w.center[1] - w.half_size[1],
            w.center[0] + w.half_size[0],
            w.center[1] + w.half_size[1],
        )
        for w in walls
    ] + [f.footprint() for f in fixtures]
    for x0, y0, x1, y1 in rects:
        dx = np.maximum(np.maximum(x0 - X, 0), X - x1)
        dy = np.maximum(np.maximum(y0 - Y, 0), Y - y1)
        occ |= dx * dx + dy * dy < inflate * inflate
    return occ


def _component(free: np.ndarray, start: tuple[int, int]) -> np.ndarray:
    from collections import deque

    seen = np.zeros_like(free)
    if not free[start]:
        return seen
    q = deque([start])
    seen[start] = True
    nx, ny = free.shape
    while q:
        i, j = q.popleft()
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)):
            a, b = i + di, j + dj
            if 0 <= a < nx and 0 <= b < ny and free[a, b] and not seen[a, b]:
                seen[a, b] = True
                q.append((a, b))
    return seen


@dataclass(frozen=True)
class Navigability:
    ok: bool
    reachable: dict[str, tuple[float, float] | None]
    """Per fixture with receptacles/handles: a free, connected base position (or None)."""


def check_navigable(walls, fixtures, res: float = GRID_RES) -> Navigability:
    """A collision-free base path (disc of ROBOT_RADIUS) links an approach position of every
    fixture that has receptacles or a handle."""
    free = ~occupancy_grid(walls, fixtures, res=res)
    targets = [f for f in fixtures if f.receptacles or f.handle]
    cells: dict[str, list[tuple[int, int]]] = {}
    for f in targets:
        cs = []
        for a in f.approach:
            wx, wy = f.to_world(a)
            i, j = int(wx / res), int(wy / res)
            if 0 <= i < free.shape[0] and 0 <= j < free.shape[1] and free[i, j]:
                cs.append((i, j))
        cells[f.name] = cs
    reach: dict[str, tuple[float, float] | None] = {f.name: None for f in targets}
    for f in targets:
        for start in cells[f.name]:
            comp = _component(free, start)
            hits = {g: next((c for c in cells[g] if comp[c]), None) for g in cells}
            if all(h is not None for h in hits.values()):
                return Navigability(True, {g: ((h[0] + 0.5) * res, (h[1] + 0.5) * res) for g, h in hits.items()})
    return Navigability(False, reach)


def _place_objects(rng: np.random.Generator, fixtures: list[Fixture]) -> list[Placement] | None:
    recs = {r.name: (f, r) for f in fixtures for r in f.receptacles}
    open_recs = [n for n, (_, r) in recs.items() if r.kind == "open"]
    taken: dict[str, list[tuple[float, float, float]]] = {n: [] for n in recs}
    out = []
    specs = {o.name: o for o in OBJECTS}

    def put(obj: str, rec: str) -> bool:
        f, r = recs[rec]
        o = specs[obj]
        hx, hy = r.half_extent[0] - o.radius_xy * 0.7, r.half_extent[1] - o.radius_xy * 0.7
        if hx <= 0 or hy <= 0:
            return False
        for _ in range(50):
            lx, ly = r.center[0] + rng.uniform(-hx, hx), r.center[1] + rng.uniform(-hy, hy)
            if all(math.hypot(lx - a, ly - b) > o.radius_xy + rad + 0.03 for a, b, rad in taken[rec]):
                taken[rec].append((lx, ly, o.radius_xy))
                wx, wy, wz = f.to_world([lx, ly, r.center[2] + o.half_height + 0.002])
                out.append(
                    Placement(obj, str(rec), (float(wx), float(wy), float(wz)), float(rng.uniform(-math.pi, math.pi)))
                )
                return True
        return False

    if not put("bowl", "drawer") or not put("apple", "fridge_shelf"):
        return None
    for obj in TIDY_ITEMS:
        order = list(rng.permutation(open_recs))
        if not any(put(obj, rec) for rec in order):
            return None
    return out


@lru_cache(maxsize=None)
def make_layout(index: int) -> Layout:
    """Layout ``index`` (0 <= index < N_LAYOUTS): deterministic, navigable, objects placed."""
    if not 0 <= index < N_LAYOUTS:
        from mpahrl.errors import ConfigurationError

        raise ConfigurationError(f"unknown layout {index}: the embedded apartments are 0..{N_LAYOUTS - 1}")
    rng = np.random.default_rng([20261212, index])
    for attempt in range(1, 1001):
        gen = _generate(index, rng)
        if gen is None:
            continue
        doorway, fx = gen
        walls = make_walls(doorway)
        if not check_navigable(walls, fx).ok:
            continue
        placements = _place_objects(rng, fx)
        if placements is None:
            continue
        split = "train" if index in SPLITS["train"] else "val"
        return Layout(
            index, split, APARTMENT_SIZE, doorway, walls, tuple(fx), OBJECTS, tuple(placements), attempts=attempt
        )
    raise RuntimeError(f"layout {index}: no valid arrangement in 1000 attempts")  # pragma: no cover
