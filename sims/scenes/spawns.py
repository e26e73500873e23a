"""Robot start poses for subtask episodes: ``standard`` (MS-HAB-like: a random collision-free
base position within 2 m of the target, or for Open and Close inside MS-HAB's box in front of
the articulation (``FrontBox``), facing the target up to +-0.5 rad of noise), ``challenging``
(exactly the positions of ``standard``, facing exactly away from the target: drawn from the
same stream, a position is kept only where both headings are valid) and ``door_compartment`` (Close of the fridge: the
base inside the area the door swept while opening, facing exactly away from the handle).

Hand-off coverage: a share (``handoff_share``) of the standard / challenging spawns of a
manipulation subtask are poses of its region goal G_r, where a chained Navigate ends, with the
target often off to the side (turned by pi for challenging).

A spawn is kept only if the robot (at its start arm configuration, with a held object when
carrying) is collision-free in the Drake twin and its base cell is connected, through floor
where the base disc fits, to a pose of the subtask's region goal G_r (if one is given).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mpahrl.errors import MpahrlError
from mpahrl.geometry import wrap_angle
from sims.scenes.door_orbit import hinge_of
from sims.scenes.layout import Layout

INIT_MODES = ("standard", "challenging", "door_compartment")
SPAWN_RADIUS = (0.6, 2.0)
YAW_NOISE_STD, YAW_NOISE_CLIP = 0.25, 0.5
HANDOFF_SHARE = 0.25
"""Share of standard / challenging manipulation spawns drawn from G_r (hand-off coverage)."""
BASE_DISC = 0.26
"""Connectivity test radius: the base's inscribed disc at its widest, slightly padded."""


DOOR_FRONT_BOX = ((0.933, 1.833), (-0.6, 0.6))
"""MS-HAB's Open / Close spawn box of the fridge (a door on a revolute joint), in the fixture's
root frame: (x range out of its front, lateral range), m (gen_spawn_positions)."""
DRAWER_FRONT_BOX = ((0.3, 1.5), (-0.6, 0.6))
"""The same for the kitchen counter's drawers (a prismatic joint), in the handle link's frame."""


@dataclass(frozen=True)
class FrontBox:
    """A rectangle in front of an articulated fixture where Open and Close episodes start:
    ``x`` along the fixture's outward front axis, ``y`` across it, from ``origin`` (world xy)."""

    origin: np.ndarray
    yaw: float
    x: tuple[float, float]
    y: tuple[float, float]

    @classmethod
    def of(cls, fixture) -> "FrontBox":
        """MS-HAB's box for ``fixture`` (a sims.scenes.layout.Fixture): a door's in the fixture
        frame, a drawer's in its handle link's (at the handle, the link's axes the fixture's).
        Our fixture frame is the fridge's centre, as ReplicaCAD's root frame is."""
        if fixture.links[0].joint.type == "revolute":
            (x0, x1), (y0, y1) = DOOR_FRONT_BOX
            origin = np.array([fixture.x, fixture.y])
        else:
            (x0, x1), (y0, y1) = DRAWER_FRONT_BOX
            origin = fixture.to_world(np.asarray(fixture.handle.center[:2], dtype=np.float64))
        return cls(origin, float(fixture.yaw), (x0, x1), (y0, y1))

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        """A uniform world xy in the box."""
        u = np.array([rng.uniform(*self.x), rng.uniform(*self.y)])
        return self.origin + self._R() @ u

    def local(self, xy) -> np.ndarray:
        """(N, 2) box-frame coordinates of world points (N, 2)."""
        return (np.atleast_2d(xy) - self.origin) @ self._R()

    def contains(self, xy, tol: float = 1e-9) -> np.ndarray:
        p = self.local(xy)
        return (
            (p[:, 0] >= self.x[0] - tol)
            & (p[:, 0] <= self.x[1] + tol)
            & (p[:, 1] >= self.y[0] - tol)
            & (p[:, 1] <= self.y[1] + tol)
        )

    def _R(self) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, -s], [s, c]])


class SpawnError(MpahrlError):
    """No valid spawn could be drawn (bad init mode for the subtask, or a blocked target)."""


def check_init_mode(init: str, subtask_type: str, articulation: str | None) -> None:
    if init not in INIT_MODES:
        raise SpawnError(f"unknown init mode {init!r}; choose one of {', '.join(INIT_MODES)}")
    if init == "door_compartment" and not (subtask_type == "close" and articulation == "fridge"):
        raise SpawnError(
            "init 'door_compartment' exists only for Close of the fridge (the robot starts inside the "
            f"opened door's swept area); got subtask {subtask_type!r} of {articulation!r}"
        )


def door_sector(layout: Layout, name: str, q_open: float) -> tuple[np.ndarray, float, float, float]:
    """(hinge xy, radius, start angle, end angle) of the floor area a door swept from 0 to q_open."""
    f = layout.fixture(name)
    link = f.links[0]
    if link.joint.type != "revolute":
        raise SpawnError(f"{name} has no door (its joint is {link.joint.type})")
    hinge, sign = hinge_of(layout, name)
    ys = [
        c for p in link.parts if p.name == "panel" for c in (p.center[1] - p.half_size[1], p.center[1] + p.half_size[1])
    ]
    radius = max(abs(v - link.joint.origin[1]) for v in ys)
    a0 = f.yaw + math.pi / 2  # closed door runs along the fixture's local +y from the hinge
    return hinge, radius, a0, a0 + sign * q_open


def sample_spawns(
    twin,
    layout: Layout,
    target_xy,
    init: str,
    n: int,
    rng: np.random.Generator,
    start_q: np.ndarray,
    clearance,
    region=None,
    door: tuple[str, float] | None = None,
    max_tries: int = 20000,
    radius: tuple[float, float] | None = None,
    handoff_share: float = 0.0,
    box: FrontBox | None = None,
) -> np.ndarray:
    """(n, 3) base poses (x, y, yaw) for ``init``; ``start_q`` gives the arm (and its validity
    is checked with the twin as it is: articulations set, held object attached). ``box``: the
    standard / challenging positions are drawn in it instead of the ring ``radius`` around the
    target (the hand-off share still comes from G_r)."""
    from scipy.ndimage import label

    target_xy = np.asarray(target_xy, dtype=np.float64)
    free = clearance.dist > BASE_DISC
    comp, _ = label(free, structure=np.ones((3, 3)))

    def cell(xy):
        ij = np.rint((np.atleast_2d(xy) - clearance.origin) / clearance.res).astype(np.int64)
        ij = ij.clip(0, np.array(clearance.shape) - 1)
        return comp[ij[:, 0], ij[:, 1]]

    goal_comps = None
    if region is not None and not region.empty:
        goal_comps = set(np.unique(cell(region.member_poses()[:, :2]))) - {0}
    if init == "door_compartment":
        if door is None:
            raise SpawnError("door_compartment needs the door (articulation name, opening)")
        hinge, radius, a0, a1 = door_sector(layout, *door)

    def valid(xy, yaw) -> bool:
        q = np.asarray(start_q, dtype=np.float64).copy()
        q[:3] = (xy[0], xy[1], yaw)
        twin.set_robot_q(q, validate=False)
        return not twin.has_collisions()

    n_handoff = int(round(handoff_share * n)) if init != "door_compartment" and region is not None else 0
    out = []
    for i in range(max_tries):
        if len(out) == n:
            break
        from_region = len(out) < n_handoff
        if from_region:  # a pose of G_r (its yaw is the standard heading of this position)
            pose, _ = region.sample(1, rng)
            xy, yaw = pose[0, :2].astype(np.float64), float(pose[0, 2])
        elif init == "door_compartment":
            ang = rng.uniform(min(a0, a1), max(a0, a1))
            r = radius * math.sqrt(rng.uniform(0.0, 1.0))
            xy = hinge + r * np.array([math.cos(ang), math.sin(ang)])
        elif box is not None:
            xy = box.sample(rng)
        else:
            ang = rng.uniform(-math.pi, math.pi)
            r0, r1 = radius or SPAWN_RADIUS
            r = math.sqrt(rng.uniform(r0**2, r1**2))
            xy = target_xy + r * np.array([math.cos(ang), math.sin(ang)])
        if not from_region:
            bearing = math.atan2(target_xy[1] - xy[1], target_xy[0] - xy[0])
            noise = float(np.clip(rng.normal(0.0, YAW_NOISE_STD), -YAW_NOISE_CLIP, YAW_NOISE_CLIP))
            yaw = bearing + (math.pi if init == "door_compartment" else noise)
        c = int(cell(xy)[0])
        if c == 0 or (goal_comps is not None and c not in goal_comps):
            continue
        if init == "door_compartment":
            ok = valid(xy, wrap_angle(yaw))
        else:  # standard and challenging keep the same positions: both headings must be valid
            away = yaw + math.pi if from_region else bearing + math.pi
            ok = valid(xy, wrap_angle(yaw)) and valid(xy, wrap_angle(away))
            yaw = away if init == "challenging" else yaw
        if ok:
            out.append((xy[0], xy[1], wrap_angle(yaw)))
    if len(out) < n:
        raise SpawnError(
            f"only {len(out)} of {n} {init} spawns found in {max_tries} tries near {target_xy.round(2).tolist()}"
            f"{' in the front box' if box is not None and init != 'door_compartment' else ''}; "
            "the target may be enclosed or its region goal empty"
        )
    return np.asarray(out)
