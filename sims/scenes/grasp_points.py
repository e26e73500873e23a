"""Where the TCP grasps each embedded object, and how: the one source of the IK targets of
Pick and Place and of the scripted expert's grasp point.

Objects narrower than the open gripper are grasped at their centre, top-down or from the side,
the TCP stood off along the approach where the object reaches further than the palm's depth
behind the TCP, so that the palm stays ``PALM_CLEARANCE`` outside it (``standoff``); the
target position stays the object's centre. The bowl is wider: it is taken by its rim, top-down, the fingers straddling the wall across it,
the TCP ``RIM_GRASP_DEPTH`` below the rim on the wall's mid-surface, at the rim point that faces
where the robot will stand (the nearest approach base position of the fixture the bowl is on,
or goes to). The rim point is a function of the object's position, so a live target (the bowl
where it lies now) and a planned one come from the same formula."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from mpahrl.geometry import wrap_angle
from mpahrl.ik.targets import SIDE, TOP_DOWN, ApproachFamily, GraspTarget, rim_family
from mpahrl.robot.fetch_spec import PALM_DEPTH
from sims.scenes.layout import Layout, ObjectSpec, bowl_flare, bowl_wall_radius, object_spec

RIM_GRASP_DEPTH = 0.01
"""m: the TCP below the rim. The finger pads span +-3 cm about the TCP along the approach, so
they reach 2 cm above the rim and 4 cm down the wall, clear of the bowl's floor."""


def grasped_by_rim(o: ObjectSpec) -> bool:
    return o.shape == "bowl"


def tcp_offset(o: ObjectSpec, azimuth: float) -> np.ndarray:
    """(3,) the TCP relative to the object's centre (object upright, world axes) for a grasp at
    the rim point of world azimuth ``azimuth``; zero for objects grasped at their centre."""
    if not grasped_by_rim(o):
        return np.zeros(3)
    z = o.dims[1] - RIM_GRASP_DEPTH
    rho = bowl_wall_radius(o, z)
    return np.array([rho * math.cos(azimuth), rho * math.sin(azimuth), z])


PALM_CLEARANCE = 0.005
"""m: the palm's face this far outside a centre-grasped object at the grasp."""


def standoff(o: ObjectSpec, mode: str) -> float:
    """m: how far the TCP stands off the centre of ``o`` along the approach (``mode`` "down":
    top-down, "horizontal": from the side) so that the palm is ``PALM_CLEARANCE`` outside it.
    From the side a box is taken across its thinner side, the approach along its longer half
    width; the pads span about +-3 cm about the TCP, so they still hold the object's near part."""
    if grasped_by_rim(o):
        return 0.0
    if mode == "down":
        reach = o.half_height
    else:
        reach = max(o.dims[0], o.dims[1]) if o.shape == "box" else o.dims[0]
    return max(0.0, reach - PALM_DEPTH + PALM_CLEARANCE)


def families(o: ObjectSpec, azimuth: float) -> tuple[ApproachFamily, ...]:
    """The approach families of ``o``: across the rim at ``azimuth`` for the bowl, else top-down
    and side, each with its standoff."""
    if grasped_by_rim(o):
        return (rim_family(azimuth),)
    return tuple(dataclasses.replace(f, standoff=standoff(o, f.mode)) for f in (TOP_DOWN, SIDE))


def facing_azimuth(layout: Layout, receptacle: str | None, xy) -> float:
    """World azimuth of the rim point to grasp at ``xy``: on an open surface towards the nearest
    approach base position of the receptacle's fixture (away from its centre when it has none);
    in a drawer across its sides (along the front panel), so that neither finger comes near the
    front panel the arm reaches over (towards the robot, the outer finger passes ~2 cm from it
    and catches its edge). ``receptacle`` None: the one under ``xy``, if any."""
    recs = layout.receptacles()
    if receptacle is None:
        receptacle = next(
            (
                n
                for n in recs
                if (lambda b: b[0] <= xy[0] <= b[2] and b[1] <= xy[1] <= b[3])(layout.receptacle_world(n)[1])
            ),
            None,
        )
        if receptacle is None:
            return 0.0
    f, r = recs[receptacle]
    if r.kind == "drawer":
        return float(wrap_angle(f.yaw + math.pi / 2))
    pts = f.to_world(np.asarray(f.approach, dtype=np.float64)) if f.approach else np.array([[f.x, f.y]])
    d = pts - np.asarray(xy, dtype=np.float64)[:2]
    k = int(np.argmin(np.hypot(d[:, 0], d[:, 1])))
    if not f.approach:
        return float(math.atan2(-d[k, 1], -d[k, 0]))
    return float(math.atan2(d[k, 1], d[k, 0]))


PLACE_CLEARANCE = 0.01
"""m: a bowl held tilted by its rim is released this far above the surface at its lowest point."""


def object_target(
    layout: Layout, obj: str, p_obj, kind: str, receptacle: str | None, name: str | None = None
) -> GraspTarget:
    """The IK target of grasping (``kind`` "pick") or setting down (``kind`` "place") object
    ``obj`` centred at ``p_obj`` (upright) on ``receptacle``."""
    o = object_spec(obj)
    az = facing_azimuth(layout, receptacle, p_obj)
    if kind == "place" and ideal_X_GO(o) is not None:
        p = place_tcp(o, p_obj, az)
    else:
        p = np.asarray(p_obj, dtype=np.float64) + tcp_offset(o, az)
    return GraspTarget(name or obj, kind, tuple(float(v) for v in p), families(o, az), (obj,))


def top_down_gripper(azimuth: float) -> np.ndarray:
    """(3, 3) world orientation of a top-down gripper whose closing axis points at ``azimuth``."""
    x = np.array([0.0, 0.0, -1.0])
    y = np.array([math.cos(azimuth), math.sin(azimuth), 0.0])
    return np.c_[x, y, np.cross(x, y)]


def _outline(o: ObjectSpec, n: int = 36) -> np.ndarray:
    """(2n, 3) points of the bowl's foot and rim circles (outer faces), object frame."""
    hh, t = o.dims[1], o.dims[2]
    a = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    rings = []
    for z in (-hh, hh):
        rr = bowl_wall_radius(o, z) + t / 2
        rings.append(np.c_[rr * np.cos(a), rr * np.sin(a), np.full(n, z)])
    return np.concatenate(rings)


def place_tcp(o: ObjectSpec, goal, azimuth: float) -> np.ndarray:
    """The TCP that holds ``o`` at its ideal (fixed) grasp under a top-down gripper closing
    along ``azimuth``, with its centre over ``goal`` (the upright centre on the surface) and
    its lowest point ``PLACE_CLEARANCE`` above the surface: released there it settles upright
    on the goal."""
    X = ideal_X_GO(o)
    R = top_down_gripper(azimuth)
    pts = _outline(o) @ (R @ X[:3, :3]).T  # the outline turned as held, relative to its centre
    goal = np.asarray(goal, dtype=np.float64)
    centre = goal.copy()
    centre[2] = goal[2] - o.half_height + PLACE_CLEARANCE - pts[:, 2].min()
    return centre - R @ X[:3, 3]


def grasp_point(o: ObjectSpec, p_obj, fam: ApproachFamily) -> np.ndarray:
    """The point grasped (the target position) of ``o`` centred at ``p_obj`` with family
    ``fam`` (a rim family carries its azimuth); the TCP stands ``fam.standoff`` before it."""
    az = fam.closing_azimuth if fam.closing == "world" else 0.0
    return np.asarray(p_obj, dtype=np.float64) + tcp_offset(o, az)


def ideal_X_GO(o: ObjectSpec) -> np.ndarray | None:
    """(4, 4) the object in the gripper (gripper_link = TCP frame: x the approach, y the closing
    axis) as an ideal grasp holds it, when that is a fixed transform: the bowl taken by its rim.
    Parallel pads pinch the flared wall where it lies flat between them, so the bowl hangs
    turned by its flare about the gripper's z axis (through the grasp point at the TCP) from
    upright-under-a-top-down-gripper; its centre is on the gripper's -y side. This is the grasp
    a real rim pick settles into. None for objects grasped at their centre: they are held
    upright with their origin at the TCP of whatever configuration holds them
    (``DrakeSceneTwin.attach_upright``)."""
    if not grasped_by_rim(o):
        return None
    off = tcp_offset(o, 0.0)  # rho along world x, the depth below the rim along world z
    upright = np.eye(4)  # under a top-down gripper: object x along the closing axis, z against the approach
    upright[:3, :3] = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    upright[:3, 3] = [off[2], -off[0], 0.0]
    f = bowl_flare(o)
    turn = np.eye(4)
    turn[:2, :2] = [[math.cos(f), -math.sin(f)], [math.sin(f), math.cos(f)]]
    return turn @ upright


def held_tilt(o: ObjectSpec) -> float:
    """How far (rad) the ideal grasp holds ``o`` from upright under a top-down gripper."""
    return bowl_flare(o) if grasped_by_rim(o) else 0.0


def held_finger_qpos(o: ObjectSpec, upper: float) -> float:
    """Finger joint position (each finger's distance from the centre) closed on ``o`` as the
    ideal grasp holds it: across the wall for a rim grasp, else across the object."""
    half = o.dims[2] / 2 + 0.0005 if grasped_by_rim(o) else o.radius_xy  # 0.5 mm off the wall: no overlap at reset
    return float(np.clip(half, 0.0, upper))
