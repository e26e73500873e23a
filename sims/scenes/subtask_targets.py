"""The IK target of every manipulation subtask of an embedded task, and the scene state it
starts from (articulation openings, held object), read from the layout and the Drake twin."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mpahrl.ik.targets import GraspTarget, handle_family
from sims.scenes.grasp_points import grasp_point, object_target
from mpahrl.tasks.schema import TaskSpec
from sims.scenes.layout import Layout, object_spec


def with_articulation(twin, layout: Layout, st: SubtaskTarget, fraction: float) -> SubtaskTarget:
    """``st`` (an Open or Close) with its articulation at ``fraction`` of its joint's upper limit:
    the handle target moved with the link, tagged as the variant ``open<fraction>``."""
    import dataclasses

    name = st.target.name.removesuffix("_handle")
    q = float(fraction) * layout.fixture(name).links[0].joint.upper
    arts = {**st.articulation_qpos, name: q}
    for n, v in arts.items():
        twin.set_articulation_qpos(n, [v])
    target = _handle_target(twin, layout, name, q, st.type)
    return dataclasses.replace(st, target=target, articulation_qpos=arts, variant=f"open{fraction:.3f}")


def with_object_placement(layout: Layout, st: SubtaskTarget, placement) -> SubtaskTarget:
    """``st`` (a Pick) with its object started at ``placement`` (a
    sims.scenes.placement_noise.Placement2D) instead of the layout's spot: the grasp target
    moved with it, tagged as the variant ``placement.tag`` (the layout's own spot keeps the
    plain subtask)."""
    import dataclasses

    obj = st.target.ignore_bodies[0]
    if placement.dx == 0.0 and placement.dy == 0.0 and placement.yaw == layout.placement(obj).yaw:
        return st
    p = object_start(layout, obj, st.articulation_qpos, placement)
    target = object_target(layout, obj, p, "pick", layout.placement(obj).receptacle)
    return dataclasses.replace(st, target=target, object_placement=placement, variant=placement.tag)


def handle_closing(half_size) -> str:
    """How the fingers close across a handle bar of (fixture-frame) ``half_size``: vertically
    across a horizontal bar (its longest side along x or y), horizontally across a vertical one."""
    return "horizontal" if int(np.argmax(half_size)) == 2 else "vertical"


@dataclass(frozen=True)
class SubtaskTarget:
    index: int  # position of the subtask in the task's chain
    type: str  # pick | place | open | close
    target: GraspTarget
    articulation_qpos: dict[str, float] = field(default_factory=dict)
    held_object: str | None = None
    object_at_goal: tuple[str, tuple[float, float, float]] | None = None
    """Place: the object stands at its goal (upright) while the robot releases it."""
    object_placement: object | None = None
    """Pick: the object's start off the layout's spot (a sims.scenes.placement_noise.Placement2D;
    None: where the layout places it)."""
    variant: str = ""
    """A start-state variant of the subtask (e.g. ``open0.84``: its articulation opened to 0.84
    of the range instead of the chain's value); cached maps, spawn sets and paths carry it in
    their file names, so that the variants of one subtask keep their own files."""


def _articulation_open(layout: Layout, task: TaskSpec) -> dict[str, float]:
    return {a.name: a.open_fraction * layout.fixture(a.name).links[0].joint.upper for a in task.articulations}


def _handle_target(twin, layout: Layout, name: str, q: float, kind: str) -> GraspTarget:
    f = layout.fixture(name)
    link = f.links[0]
    twin.set_articulation_qpos(name, [q])
    X = twin.plant.EvalBodyPoseInWorld(twin.plant_context, twin.entities[link.name].body)
    X_WF = np.eye(4)
    X_WF[:3, :3] = X.rotation().matrix()
    X_WF[:3, 3] = X.translation()
    p = X_WF[:3, :3] @ np.asarray(f.handle.center) + X_WF[:3, 3]
    normal = X_WF[:3, :3] @ np.array([1.0, 0.0, 0.0])  # out of the fixture front, moved with the link
    approach_az = math.atan2(-normal[1], -normal[0])  # approach points into the handle
    return GraspTarget(
        f"{name}_handle",
        kind,
        tuple(float(v) for v in p),
        (handle_family(approach_az, handle_closing(f.handle.half_size)),),
        (link.name,),
    )


def subtask_targets(twin, layout: Layout, task: TaskSpec) -> list[SubtaskTarget]:
    """Targets of ``task``'s manipulation subtasks, in chain order, with their start state."""
    opened = _articulation_open(layout, task)
    state = {a.name: 0.0 for a in task.articulations}
    held: str | None = None
    out = []
    for i, s in enumerate(task.subtasks):
        if s.type == "navigate":
            continue
        if s.type == "open":
            t = _handle_target(twin, layout, s.articulation, 0.0, "open")
            out.append(SubtaskTarget(i, "open", t, dict(state)))
            state[s.articulation] = opened[s.articulation]
        elif s.type == "close":
            t = _handle_target(twin, layout, s.articulation, state[s.articulation], "close")
            out.append(SubtaskTarget(i, "close", t, dict(state)))
            state[s.articulation] = 0.0
        elif s.type == "pick":
            for n, v in state.items():
                twin.set_articulation_qpos(n, [v])
            p = object_start(layout, s.object, state)
            t = object_target(layout, s.object, p, "pick", layout.placement(s.object).receptacle)
            out.append(SubtaskTarget(i, "pick", t, dict(state)))
            held = s.object
        else:  # place
            og = task.object(s.object)
            goal = og.goal_position
            out.append(
                SubtaskTarget(
                    i,
                    "place",
                    object_target(layout, s.object, goal, "place", og.goal_receptacle, f"{s.object}_goal"),
                    dict(state),
                    held,
                    (s.object, tuple(goal)),
                )
            )
            held = None
    for n in state:
        twin.set_articulation_qpos(n, [0.0])
    return out


def object_start(layout: Layout, obj: str, state: dict[str, float], placement=None) -> tuple[float, float, float]:
    """Object position at pick time: where it was placed (moved by ``placement``, a
    Placement2D, in its receptacle fixture's frame), carried along by an opened drawer."""
    pl = layout.placement(obj)
    p = np.asarray(pl.position, dtype=np.float64)
    f, r = layout.receptacles()[pl.receptacle]
    if placement is not None:
        p = p + f.to_world([placement.dx, placement.dy, 0.0]) - f.to_world(np.zeros(3))
    if r.link is not None and state.get(f.name, 0.0):
        j = next(l for l in f.links if l.name == r.link).joint
        if j.type == "prismatic":
            axis = f.to_world(np.asarray(j.axis)) - f.to_world(np.zeros(3))
            p = p + axis * state[f.name]
    return tuple(float(v) for v in p)


def apply_start_state(twin, st: SubtaskTarget) -> None:
    """Put the twin in the state the subtask's target is evaluated in."""
    from pydrake.math import RigidTransform

    for n, v in st.articulation_qpos.items():
        twin.set_articulation_qpos(n, [v])
    if st.object_at_goal is not None:
        name, pos = st.object_at_goal
        twin.set_object_pose(name, RigidTransform(np.asarray(pos, dtype=np.float64)))


def reset_state(twin, layout: Layout) -> None:
    """Articulations closed, objects where the layout places them."""
    from pydrake.math import RigidTransform, RollPitchYaw

    for f in layout.fixtures:
        if f.articulated:
            twin.set_articulation_qpos(f.name, [0.0])
    for p in layout.placements:
        twin.set_object_pose(p.object, RigidTransform(RollPitchYaw(0, 0, p.yaw), np.asarray(p.position)))


def live_target(twin, layout: Layout, st: SubtaskTarget, state) -> SubtaskTarget:
    """``st`` in the live state ``state`` (a SimState read from the simulation): articulations
    where the simulation holds them (an Open that stopped at 0.93 of the range leaves the
    Close there), a Pick's object where it lies, a handle where its link is. Place goals are the
    task's and stay. The twin's articulations are left in ``state``."""
    import dataclasses

    arts = {n: float(twin.clip_articulation_qpos(n, state.articulation_qpos[n])[0]) for n in st.articulation_qpos}
    target = st.target
    if st.type == "pick":  # the same grasp as planned, moved with the object (upright: symmetric about z)
        obj = target.ignore_bodies[0]
        X = state.object_poses[obj]
        p = grasp_point(object_spec(obj), X[:3, 3], target.families[0])
        target = dataclasses.replace(target, position=tuple(float(v) for v in p))
    elif st.type in ("open", "close"):
        name = target.name.removesuffix("_handle")
        for n, v in arts.items():
            twin.set_articulation_qpos(n, [v])
        q = float(twin.clip_articulation_qpos(name, state.articulation_qpos[name])[0])
        target = _handle_target(twin, layout, name, q, st.type)
    return dataclasses.replace(st, target=target, articulation_qpos=arts)
