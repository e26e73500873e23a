"""Grasp points of the embedded objects: where the TCP takes each one, and the bowl's rim grasp
(geometry, targets, the ideal held transform and the members that set it down on its goal)."""

from __future__ import annotations

import math

import numpy as np


class _Recorder:
    """Stands in for a SAPIEN actor builder: records the collision boxes."""

    def __init__(self) -> None:
        self.boxes = []

    def add_box_collision(self, pose, half_size, density=None):
        self.boxes.append(
            (np.asarray(pose.p), np.asarray(pose.to_transformation_matrix())[:3, :3], np.asarray(half_size))
        )

    def __getattr__(self, name):
        return lambda *a, **k: None


def test_the_bowls_wall_flares_from_its_foot_to_its_rim():
    from sims.scenes.apartment_builder import add_object_shapes
    from sims.scenes.layout import bowl_wall_radius, object_spec

    o = object_spec("bowl")
    r, hh = o.dims[0], o.dims[1]
    rec = _Recorder()
    add_object_shapes(rec, o)
    assert len(rec.boxes) == 10
    for p, R, half in rec.boxes:
        top, bottom = p + R @ [0, 0, half[2]], p - R @ [0, 0, half[2]]
        assert math.isclose(np.hypot(*top[:2]), r, abs_tol=1e-6) and math.isclose(top[2], hh, abs_tol=1e-6)
        assert math.isclose(np.hypot(*bottom[:2]), bowl_wall_radius(o, -hh), abs_tol=1e-6)
        assert math.isclose(bottom[2], -hh, abs_tol=1e-6)


def test_objects_are_grasped_at_their_centre_and_the_bowl_by_its_rim():
    from mpahrl.ik.targets import SIDE, TOP_DOWN
    from mpahrl.robot.fetch_spec import PALM_DEPTH
    from sims.scenes.grasp_points import PALM_CLEARANCE, RIM_GRASP_DEPTH, object_target
    from sims.scenes.layout import bowl_wall_radius, make_layout, object_spec

    L = make_layout(0)
    apple = L.placement("apple")
    t = object_target(L, "apple", apple.position, "pick", apple.receptacle)
    assert np.allclose(t.position, apple.position) and [f.name for f in t.families] == [TOP_DOWN.name, SIDE.name]
    # the TCP stands off so that the palm's face (PALM_DEPTH behind it) is outside the object
    for name in ("apple", "cracker_box", "chef_can", "soup_can", "bottle"):
        o = object_spec(name)
        down, side = object_target(L, name, apple.position, "pick", apple.receptacle).families
        side_reach = max(o.dims[:2]) if o.shape == "box" else o.dims[0]
        for fam, reach in ((down, o.half_height), (side, side_reach)):
            assert fam.standoff + PALM_DEPTH >= reach + PALM_CLEARANCE - 1e-12  # the palm outside
            assert fam.standoff <= reach + 0.031 - 0.02  # the pads (to 3.1 cm past the TCP) 2 cm over the object
    bowl = L.placement("bowl")
    t = object_target(L, "bowl", bowl.position, "pick", bowl.receptacle)
    (fam,) = t.families
    o = object_spec("bowl")
    z = o.dims[1] - RIM_GRASP_DEPTH
    d = np.subtract(t.position, bowl.position)
    assert fam.name == "rim" and fam.mode == "down" and fam.closing == "world"
    assert math.isclose(np.hypot(d[0], d[1]), bowl_wall_radius(o, z), abs_tol=1e-9) and math.isclose(d[2], z)
    assert math.isclose(math.cos(math.atan2(d[1], d[0]) - fam.closing_azimuth), 1.0)  # the fingers close radially
    counter = L.fixture("kitchen_counter")  # in the drawer: along the front panel, not towards it
    assert abs(math.cos(fam.closing_azimuth - counter.yaw)) < 1e-9


def test_the_ideal_rim_grasp_sets_the_bowl_down_on_its_goal_above_the_surface():
    from sims.scenes.grasp_points import PLACE_CLEARANCE, ideal_X_GO, place_tcp, top_down_gripper, _outline
    from sims.scenes.layout import bowl_flare, object_spec

    o = object_spec("bowl")
    X = ideal_X_GO(o)
    assert np.allclose(X[:3, :3] @ X[:3, :3].T, np.eye(3)) and math.isclose(np.linalg.det(X[:3, :3]), 1.0)
    goal, az = np.array([1.0, 2.0, 0.78]), 0.4
    R = top_down_gripper(az)
    p = place_tcp(o, goal, az)
    R_WO, p_WO = R @ X[:3, :3], p + R @ X[:3, 3]
    assert np.allclose(p_WO[:2], goal[:2])  # its centre over the goal
    assert math.isclose(math.acos(R_WO[2, 2]), bowl_flare(o), abs_tol=1e-9)  # hanging turned by the flare
    lowest = (_outline(o) @ R_WO.T + p_WO)[:, 2].min()
    assert math.isclose(lowest, goal[2] - o.half_height + PLACE_CLEARANCE, abs_tol=1e-9)


def test_only_members_that_hold_the_bowl_over_its_goal_are_kept(spec):
    """Of two top-down configurations closing along the same axis, the one whose held bowl lands
    on the goal is kept; the other sense puts it two rim radii away."""
    from mpahrl.ik.arm_kinematics import ArmChain
    from mpahrl.region_goal.held_grasp import placing_configs
    from mpahrl.robot.fetch_spec import ARM_JOINTS, BASE_JOINTS, TORSO_JOINT
    from sims.scenes.grasp_points import ideal_X_GO
    from sims.scenes.layout import object_spec

    chain = ArmChain(spec)
    cols = np.r_[spec.index(TORSO_JOINT), spec.indices(ARM_JOINTS)]
    base = spec.indices(BASE_JOINTS)
    X = ideal_X_GO(object_spec("bowl"))
    q = np.tile(spec.rest_qpos, (2, 1))
    q[1, spec.index("wrist_roll_joint")] += math.pi  # the same closing axis, the other sense
    p, R = chain.forward(q[:, cols])
    centre = p + R @ X[:3, 3]  # base frame (base at the origin, yaw 0)
    keep = placing_configs(q, X, chain, cols, base, centre[0], tol=math.pi)
    assert keep.tolist() == [True, False]
    assert np.hypot(*(centre[1, :2] - centre[0, :2])) > 0.1
