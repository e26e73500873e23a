"""Grasping an object (Pick) or setting it down (Place): the TCP pose on the target from where
the base stands, and the servo that moves the TCP there along a straight line."""

from __future__ import annotations

import numpy as np

from mpahrl.geometry import axis_angle_matrix, rotation_vector
from mpahrl.ik.pose_ik import PoseIK
from sims.envs.subtask_view import SubtaskView

SERVO_STEP = 0.02
"""Largest TCP move (m) per control step in the pre-grasp and grasp approaches."""
SERVO_ROT_STEP = 0.2
"""Largest TCP rotation (rad) per control step in the same approaches."""
SLOW_IN = 0.5
"""Share of the remaining distance a slowed-in servo step covers (``servo_step(slow_in=True)``):
a Pick's grasp approach at full steps ran 2.4 cm past its target and pressed an apple into the
palm, which counts against the force limit for as long as it is held."""
SLOW_IN_MIN = 0.004
"""m: the shortest slowed-in step."""
PALM_MARGIN = 0.01
"""m: a Pick's TCP stops this much further back than the grasp's standoff (which leaves the palm
5 mm off the object): the palm touching a held object counts against the force limit for as
long as it is held, and the servo ends a few millimetres off its target."""
PLACE_LIFT = (0.08, 0.03)
"""m the TCP rises, and backs off along the approach, after releasing a placed object (without
it the retract knocked the apple off its goal)."""


def object_stand_offs(view: SubtaskView, approach_R: np.ndarray) -> tuple[float, float, object | None]:
    """(pre-grasp stand-off, grasp stand-off, Pick's object spec) along the approach. The finger
    pads reach ~3 cm past the TCP, so the pre-grasp stays clear of the object's extent (a
    rolled-away apple is lost); the palm face is 3.2 cm behind the TCP and the pads span +-3 cm
    about it: a picked object centred 2.5 cm ahead stays in the pads and off the palm."""
    pre_back, align_back, obj = 0.07, (0.025 if view.kind == "pick" else 0.015), None
    if view.kind == "pick":
        from sims.scenes.grasp_points import grasped_by_rim
        from sims.scenes.layout import object_spec

        obj = object_spec(view.target.ignore_bodies[0])
        top_down = abs(float(approach_R[2, 0])) > 0.7
        pre_back = max(0.07, (obj.half_height if top_down else obj.radius_xy) + 0.05)
        if grasped_by_rim(obj):  # the target is already the pads' depth on the wall
            align_back = 0.0
    return pre_back, align_back, obj


def object_grasp_pose(view: SubtaskView, approach_R: np.ndarray, grasp_obj, back: float) -> np.ndarray:
    """World TCP pose on the target from where the base actually is, ``back`` metres before it
    along the approach, in zeta's final gripper orientation (base frame): Pick, the object's
    grasp point where it is now (its centre, or a bowl's rim point); Place, the goal with the
    object as it is held."""
    if view.kind == "place":
        goal = view.goal_position() + view.held_offset()
    else:
        from sims.scenes.grasp_points import grasp_point

        goal = grasp_point(grasp_obj, view.object_position(), view.target.families[0])
    G = np.eye(4)
    G[:3, :3] = view.base_pose()[:3, :3] @ approach_R
    if view.kind == "pick":  # the palm outside the object, with a margin for the servo's error
        back = max(back, view.target.standoff_at(G[:3, :3]) + PALM_MARGIN)
    G[:3, 3] = goal - back * G[:3, 0]
    return G


def servo_step(
    ik: PoseIK,
    X_WB: np.ndarray,
    qa: np.ndarray,
    G: np.ndarray,
    T_tcp: np.ndarray,
    q_ref: np.ndarray | None,
    slow_in: bool = False,
) -> np.ndarray:
    """Torso + arm for a TCP pose at most ``SERVO_STEP`` from the current TCP (world ``T_tcp``) on
    the straight line to ``G``, turned at most ``SERVO_ROT_STEP`` towards G's orientation. A
    joint-space move to the final pose would bend the TCP path and let the fingers sweep into a
    round object; the whole turn at once (zeta's end can be ~1 rad of roll off a handle grasp)
    leaves the IK centimetres off and jumping between branches. ``slow_in``: the step shrinks
    to SLOW_IN of what is left (>= SLOW_IN_MIN), so that the arm, which lags its commands by
    about a step, arrives slowly instead of running on past G."""
    p, R = T_tcp[:3, 3], T_tcp[:3, :3]
    d = G[:3, 3] - p
    n = float(np.linalg.norm(d))
    T = G.copy()
    step = float(np.clip(SLOW_IN * n, SLOW_IN_MIN, SERVO_STEP)) if slow_in else SERVO_STEP
    if n > step:
        T[:3, 3] = p + d * (step / n)
    w = rotation_vector(G[:3, :3] @ R.T)  # world rotation from the current TCP orientation to G's
    th = float(np.linalg.norm(w))
    if th > SERVO_ROT_STEP:
        T[:3, :3] = axis_angle_matrix(w / th, SERVO_ROT_STEP) @ R
    return ik.solve(X_WB, qa, T, q_ref=q_ref)
