"""The joint spec: orders, conversions, limits, rest keyframe, action layout, validation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mpahrl.errors import ConfigurationError, RobotModelError
from mpahrl.robot.fetch_spec import (
    ACTION_LAYOUT,
    DRAKE_JOINT_ORDER,
    PLANNING_JOINTS,
    SAPIEN_JOINT_ORDER,
    load_fetch_spec,
)


def test_orders_hold_the_same_joints_and_differ_only_by_the_head_tilt_shoulder_pan_swap():
    assert sorted(SAPIEN_JOINT_ORDER) == sorted(DRAKE_JOINT_ORDER)
    diff = [i for i, (a, b) in enumerate(zip(SAPIEN_JOINT_ORDER, DRAKE_JOINT_ORDER)) if a != b]
    assert [SAPIEN_JOINT_ORDER[i] for i in diff] == ["shoulder_pan_joint", "head_tilt_joint"]


@pytest.mark.parametrize("name", SAPIEN_JOINT_ORDER)
def test_order_conversion_round_trips_every_joint(spec, name):
    q = np.zeros(spec.nq)
    q[spec.index(name)] = 1.0
    qd = spec.to_drake(q)
    assert qd[DRAKE_JOINT_ORDER.index(name)] == 1.0 and qd.sum() == 1.0
    np.testing.assert_array_equal(spec.to_sapien(qd), q)
    t = torch.as_tensor(q)[None].repeat(3, 1)  # batched torch works the same way
    assert torch.equal(spec.to_sapien(spec.to_drake(t)), t)


def test_drake_plant_positions_are_in_drake_order(spec, drake_fetch):
    q = np.linspace(0.01, 0.02, spec.nq)  # distinct values, all within limits
    drake_fetch.set_q(q)
    for name in SAPIEN_JOINT_ORDER:
        j = drake_fetch.joint(name)
        assert j.GetOnePosition(drake_fetch.plant_context) == pytest.approx(q[spec.index(name)])


def test_sapien_articulation_is_in_sapien_order(spec, sapien_fetch):
    assert sapien_fetch.joint_names == SAPIEN_JOINT_ORDER
    q = np.linspace(0.01, 0.02, spec.nq)
    got = sapien_fetch.set_qpos(q)
    np.testing.assert_allclose(got, q, atol=1e-7)


def test_limits_come_from_the_urdf(spec):
    i = spec.index("torso_lift_joint")
    assert (spec.lower[i], spec.upper[i]) == (0.0, 0.38615)
    cont = [SAPIEN_JOINT_ORDER[i] for i in np.flatnonzero(spec.continuous)]
    assert cont == ["root_z_rotation_joint", "upperarm_roll_joint", "forearm_roll_joint", "wrist_roll_joint"]
    lo, hi = spec.sample_bounds(base_xy=2.0)
    assert np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)


def test_rest_keyframe_is_maniskills():
    from mani_skill.agents.robots.fetch.fetch import Fetch

    np.testing.assert_allclose(load_fetch_spec().rest_qpos, Fetch.keyframes["rest"].qpos)


def test_action_layout_matches_maniskill_controller():
    from mpahrl.robot.sapien_fetch import make_maniskill_env

    env = make_maniskill_env(
        "Empty-v1",
        robot_uids="fetch",
        obs_mode="state",
        control_mode="pd_joint_delta_pos",
        sim_backend="cpu",
        render_backend="none",
    )
    try:
        assert env.action_space.shape == (ACTION_LAYOUT.dim,)
        ctrl = env.unwrapped.agent.controller.controllers
        assert list(ctrl) == ["arm", "gripper", "body", "base"]
        assert tuple(j.name for j in ctrl["arm"].joints) == ACTION_LAYOUT.arm_joints
        assert tuple(j.name for j in ctrl["body"].joints) == ACTION_LAYOUT.body_joints
        assert tuple(j.name for j in ctrl["base"].joints) == ACTION_LAYOUT.base_joints
        sizes = [ctrl[k].action_space.shape[0] for k in ctrl]
        slices = [ACTION_LAYOUT.arm, ACTION_LAYOUT.gripper, ACTION_LAYOUT.body, ACTION_LAYOUT.base]
        assert sizes == [s.stop - s.start for s in slices]
    finally:
        env.close()


def test_planning_space_is_base_torso_arm(spec):
    assert len(PLANNING_JOINTS) == 11
    assert list(spec.indices(PLANNING_JOINTS)) == [0, 1, 2, 3, 5, 7, 8, 9, 10, 11, 12]


@pytest.mark.parametrize(
    "q, needle",
    [
        (np.zeros(14), "expected 15 Fetch joint positions"),
        (np.zeros((2, 16)), "shape (2, 16)"),
        ("abc", "not numeric"),
    ],
)
def test_validate_rejects_wrong_shapes(spec, q, needle):
    with pytest.raises(ConfigurationError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        spec.validate(q)


def test_validate_names_nan_and_out_of_limit_joints(spec):
    q = spec.rest_qpos
    q[spec.index("elbow_flex_joint")] = np.nan
    with pytest.raises(ConfigurationError, match="'elbow_flex_joint'.*nan"):
        spec.validate(q)
    q = spec.rest_qpos
    q[spec.index("torso_lift_joint")] = 0.5
    with pytest.raises(ConfigurationError, match=r"'torso_lift_joint'.*0\.5 is outside its limits \[0, 0\.38615\]"):
        spec.validate(q)
    Q = np.stack([spec.rest_qpos] * 3)
    Q[2, spec.index("shoulder_lift_joint")] = -3.0
    with pytest.raises(ConfigurationError, match="'shoulder_lift_joint'.*row 2"):
        spec.validate(Q)
    q = spec.rest_qpos
    q[spec.index("wrist_roll_joint")] = 100.0  # continuous: any finite value is fine
    spec.validate(q)


def test_missing_and_corrupt_urdf_are_clear_errors(tmp_path):
    with pytest.raises(RobotModelError, match="not found"):
        load_fetch_spec(tmp_path / "nope.urdf")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot><joint name='x'")
    with pytest.raises(RobotModelError, match="not valid XML"):
        load_fetch_spec(bad)
    other = tmp_path / "other.urdf"
    other.write_text("<robot name='r'><link name='a'/></robot>")
    with pytest.raises(RobotModelError, match="lacks the active joints"):
        load_fetch_spec(other)
