"""Full Drake IK of the Fetch at a given base pose, collision-aware (SNOPT), in a scene twin.

Independent of the batched region-goal machinery: it is the reference used to verify region
poses, as the brute force of the benchmark, and by the paper's 16-candidate selection.
"""

from __future__ import annotations

import math

import numpy as np

from mpahrl.ik.targets import ApproachFamily, GraspTarget

BASE = ("root_x_axis_joint", "root_y_axis_joint", "root_z_rotation_joint")
HELD_FIXED = ("head_pan_joint", "head_tilt_joint", "l_gripper_finger_joint", "r_gripper_finger_joint")


def _full_index(twin, name: str) -> int:
    return twin.plant.GetJointByName(name, twin.robot).position_start()


def solve_ik_at_base(
    twin,
    target: GraspTarget,
    base_pose,
    q_seed: np.ndarray | None = None,
    collision: bool = True,
    restarts: int = 2,
    tol_pos: float = 0.005,
    tol_ang: float = math.radians(4.0),
    min_distance: float = 1e-4,
    seed: int = 0,
    finger_opening: float = 0.045,
) -> np.ndarray | None:
    """A collision-free 15-D configuration (SAPIEN order) with the base at ``base_pose`` whose TCP
    reaches ``target`` with one of its approach families, or ``None``."""
    from pydrake.multibody.inverse_kinematics import InverseKinematics
    from pydrake.solvers import Solve

    spec = twin.spec
    plant, ctx = twin.plant, twin.plant_context
    rest = spec.rest_qpos if q_seed is None else np.asarray(q_seed, dtype=np.float64)
    rest = rest.copy()
    rest[[spec.index(j) for j in BASE]] = base_pose
    rest[spec.indices(("l_gripper_finger_joint", "r_gripper_finger_joint"))] = finger_opening
    twin.set_robot_q(rest, validate=False)
    q_all0 = plant.GetPositions(ctx).copy()
    fixed = [_full_index(twin, j) for j in BASE + HELD_FIXED]
    robot_idx = {_full_index(twin, j) for j in spec.joint_names}
    tcp = plant.GetFrameByName("tcp", twin.robot)
    W = plant.world_frame()
    rng = np.random.default_rng(seed)
    lo, hi = spec.sample_bounds()
    with twin.allow_gripper_contact(target.ignore_bodies, palm=False):  # the palm clear of them: verify lets it graze
        for fam in target.families:
            for attempt in range(restarts + 1):
                ik = InverseKinematics(plant, ctx, with_joint_limits=True)
                q = ik.q()
                prog = ik.prog()
                for i in range(len(q_all0)):
                    if i in fixed or i not in robot_idx:
                        prog.AddBoundingBoxConstraint(q_all0[i], q_all0[i], q[i])
                p = target.p
                ik.AddPositionConstraint(tcp, np.array([fam.standoff, 0.0, 0.0]), W, p - tol_pos, p + tol_pos)
                _add_approach(ik, fam, tcp, W, tol_ang)
                if collision:
                    ik.AddMinimumDistanceLowerBoundConstraint(min_distance, 0.02)
                guess = q_all0.copy()
                if attempt > 0:
                    qs = spec.to_drake(rng.uniform(lo, hi))
                    for n, v in zip(spec.to_drake(np.array(spec.joint_names)), qs):
                        k = _full_index(twin, str(n))
                        if k not in fixed:
                            guess[k] = v
                nominal = q_all0.copy()
                prog.AddQuadraticErrorCost(0.01 * np.eye(len(q_all0)), nominal, q)
                prog.SetInitialGuess(q, guess)
                res = Solve(prog)
                if res.is_success():
                    q_sol = res.GetSolution(q)
                    plant.SetPositions(ctx, q_sol)
                    out = spec.to_sapien(np.asarray(plant.GetPositions(ctx, twin.robot)))
                    if verify(twin, target, out, tol_pos * 2, tol_ang * 1.25):
                        return out
    return None


def _add_approach(ik, fam: ApproachFamily, tcp, W, tol: float) -> None:
    x = np.array([1.0, 0.0, 0.0])
    if fam.mode == "down":
        ik.AddAngleBetweenVectorsConstraint(tcp, x, W, np.array([0.0, 0.0, -1.0]), 0.0, tol)
        if fam.closing == "world":  # the closing axis horizontal, along the azimuth (either sense)
            y = np.array([0.0, 1.0, 0.0])
            a = fam.closing_azimuth
            across = np.array([-math.sin(a), math.cos(a), 0.0])
            ik.AddAngleBetweenVectorsConstraint(
                tcp, y, W, np.array([0.0, 0.0, 1.0]), math.pi / 2 - tol, math.pi / 2 + tol
            )
            ik.AddAngleBetweenVectorsConstraint(tcp, y, W, across, math.pi / 2 - tol, math.pi / 2 + tol)
    elif fam.mode == "horizontal":
        ik.AddAngleBetweenVectorsConstraint(tcp, x, W, np.array([0.0, 0.0, 1.0]), math.pi / 2 - tol, math.pi / 2 + tol)
    else:
        d = np.array([math.cos(fam.azimuth), math.sin(fam.azimuth), 0.0])
        ik.AddAngleBetweenVectorsConstraint(tcp, x, W, np.array([0.0, 0.0, 1.0]), math.pi / 2 - tol, math.pi / 2 + tol)
        ik.AddAngleBetweenVectorsConstraint(tcp, x, W, d, 0.0, fam.half_width)


def verify(twin, target: GraspTarget, q: np.ndarray, tol_pos: float = 0.01, tol_ang: float = math.radians(5.0)) -> bool:
    """Independent check of a configuration: within limits, the grasped point on target with an
    allowed approach, and collision-free (the fingers may touch ``target.ignore_bodies``, the
    palm graze them)."""
    from mpahrl.errors import ConfigurationError

    try:
        twin.spec.validate(q)
    except ConfigurationError:
        return False
    twin.set_robot_q(q, validate=False)
    X = twin.plant.GetFrameByName("tcp", twin.robot).CalcPoseInWorld(twin.plant_context)
    if not target.reached(X.translation(), X.rotation().matrix(), tol_pos, tol_ang):
        return False
    with twin.allow_gripper_contact(target.ignore_bodies):
        return not twin.has_collisions()
