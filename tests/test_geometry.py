"""The small geometry helpers: one frame transform for the per-step observation."""

from __future__ import annotations

import torch


def _random_poses(n, k, gen):
    p = torch.randn(n, k, 3, generator=gen)
    q = torch.randn(n, k, 4, generator=gen)
    return torch.cat((p, q / q.norm(dim=-1, keepdim=True)), -1)


def test_poses_in_frame_matches_maniskill_pose_algebra():
    from mani_skill.utils.structs.pose import Pose

    from mpahrl.geometry import poses_in_frame

    gen = torch.Generator().manual_seed(0)
    X_WF = _random_poses(5, 1, gen)[:, 0]
    X_WP = _random_poses(5, 3, gen)
    got = poses_in_frame(X_WF, X_WP)
    inv = Pose.create_from_pq(p=X_WF[:, :3], q=X_WF[:, 3:]).inv()
    for j in range(3):
        want = (inv * Pose.create_from_pq(p=X_WP[:, j, :3], q=X_WP[:, j, 3:])).raw_pose
        sign = torch.sign((want[:, 3:] * got[:, j, 3:]).sum(-1, keepdim=True))  # q and -q are one rotation
        assert torch.allclose(got[:, j, :3], want[:, :3], atol=1e-5)
        assert torch.allclose(got[:, j, 3:] * sign, want[:, 3:], atol=1e-5)


def test_wrap_angle_is_one_formula_for_floats_arrays_and_tensors():
    import math

    import numpy as np

    from mpahrl.geometry import wrap_angle

    for a in (3 * math.pi, -math.pi, 0.5):
        w = wrap_angle(a)
        assert -math.pi <= w < math.pi and math.isclose(math.cos(w), math.cos(a), abs_tol=1e-12)
    assert np.allclose(wrap_angle(np.array([4.0, -4.0])), wrap_angle(torch.tensor([4.0, -4.0])).numpy())


def test_grasp_target_approach_families():
    import math

    import numpy as np

    from mpahrl.ik.targets import SIDE, TOP_DOWN, GraspTarget, handle_family

    down, level = np.array([0.0, 0.0, -1.0]), np.array([1.0, 0.0, 0.0])
    tilt = lambda deg: np.array([math.cos(math.radians(deg)), 0.0, -math.sin(math.radians(deg))])  # noqa: E731
    pick = GraspTarget("o", "pick", (0, 0, 0), (TOP_DOWN,))
    assert pick.admits_approach(down, 0.05) and not pick.admits_approach(level, 0.05)
    both = GraspTarget("o", "pick", (0, 0, 0), (TOP_DOWN, SIDE))
    assert both.admits_approach(tilt(4.0), math.radians(5)) and not both.admits_approach(tilt(45.0), math.radians(5))
    handle = GraspTarget("h", "open", (0, 0, 0), (handle_family(0.0, "vertical", math.radians(45)),))
    assert handle.admits_approach(np.array([math.cos(0.7), math.sin(0.7), 0.0]), 0.1)
    assert not handle.admits_approach(np.array([math.cos(1.2), math.sin(1.2), 0.0]), 0.1)
    assert not handle.admits_approach(down, 0.1)


def test_a_rim_family_admits_fingers_across_the_wall_only():
    import math

    import numpy as np

    from mpahrl.ik.targets import GraspTarget, closing_roll_error, rim_family

    def top_down(closing_az):
        x = np.array([0.0, 0.0, -1.0])
        y = np.array([math.cos(closing_az), math.sin(closing_az), 0.0])
        return np.c_[x, y, np.cross(x, y)]

    rim = GraspTarget("bowl", "pick", (0, 0, 0), (rim_family(0.6),))
    tol = math.radians(5)
    assert rim.admits(top_down(0.6), tol) and rim.admits(top_down(0.6 + math.pi), tol)  # either finger inside
    assert rim.admits(top_down(0.6 + math.radians(4)), tol)
    assert not rim.admits(top_down(0.6 + math.radians(10)), tol)  # a finger would cut the wall
    assert not rim.admits(top_down(0.6 + math.pi / 2), tol)
    assert rim.admits_approach(top_down(2.0)[:, 0], tol)  # the approach alone does not look at the closing
    err = closing_roll_error(np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]), 0.6)
    assert np.allclose(err, [0.6, 0.6, 0.6 - math.pi / 2])


def test_rotation_vector_inverts_axis_angle_also_near_pi():
    import math

    import numpy as np

    from mpahrl.geometry import axis_angle_matrix, rotation_vector

    rng = np.random.default_rng(0)
    for angle in [1e-8, 0.3, 2.0, math.pi - 1e-5, math.pi - 0.02]:
        for _ in range(20):
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            R = axis_angle_matrix(axis, angle)
            assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
            w = rotation_vector(R)
            if angle > math.pi - 1e-3:  # axis and -axis are the same turn by pi
                w = w if w @ axis >= 0 else -w
            tol = 1e-4 if angle > math.pi - 1e-3 else 1e-6  # the axis from R + I: ~1e-5 near pi
            assert np.allclose(w, axis * angle, atol=tol), (angle, w, axis * angle)


def test_pose_ik_reaches_poses_of_the_arm_from_elsewhere():
    """DLS pose IK lands on a reachable TCP pose (FK of a random configuration) from a start
    up to 0.3 rad away per joint, to a millimetre and a few milliradians."""
    import numpy as np

    from mpahrl.geometry import rotation_vector
    from mpahrl.ik.arm_kinematics import ArmChain
    from mpahrl.ik.pose_ik import PoseIK, PoseIKConfig

    chain = ArmChain()
    ik = PoseIK(chain, PoseIKConfig(iterations=200))
    rng = np.random.default_rng(1)
    lo, hi = np.nan_to_num(chain.lower, nan=-3.0, neginf=-3.0), np.nan_to_num(chain.upper, nan=3.0, posinf=3.0)
    X_WB = np.eye(4)
    X_WB[:3, 3] = (1.0, -2.0, 0.0)
    hits = 0
    for _ in range(10):
        q_goal = rng.uniform(lo + 0.2 * (hi - lo), hi - 0.2 * (hi - lo))
        p, R = chain.forward(q_goal[None])
        X_WG = np.eye(4)
        X_WG[:3, :3], X_WG[:3, 3] = R[0], p[0] + X_WB[:3, 3]
        q = ik.solve(X_WB, q_goal + rng.uniform(-0.3, 0.3, size=len(q_goal)), X_WG, orientation_weight=1.0)
        assert np.all(q >= ik.lower - 1e-12) and np.all(q <= ik.upper + 1e-12)
        p2, R2 = chain.forward(q[None])
        hits += np.linalg.norm(p2[0] - p[0]) < 1e-3 and np.linalg.norm(rotation_vector(R2[0] @ R[0].T)) < 5e-3
    assert hits >= 9
