"""Navigate: drive to the base poses from which the next manipulation is feasible.

Goal modes: "region" (the paper's: the base pose inside G_r of the next subtask) and "point"
(one pose; with ``point_rule="pose"`` the G_r member nearest the target within
``point_tolerance``; with ``"mshab"`` MS-HAB's rule: within 2 m of the target and facing it
within 0.5 rad). Success: at the goal ∧ static ∧ robot_rest ∧ ee_rest (MS-HAB's arm checks;
``require_arm_rest=False`` is its ``ignore_arm_checkers``) ∧ grasped if carrying. The reward's
distance is geodesic over the navigable floor (``distance="geodesic"``) or straight-line."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from mpahrl.errors import ConfigurationError
from mpahrl.geometry import wrap_angle
from mpahrl.reward.subtask_rewards import navigate_reward
from mpahrl.robot.fetch_spec import ACTION_LAYOUT, ARM_JOINTS, TORSO_JOINT
from mpahrl.robot.joint_servo import servo_deltas
from sims.envs.subtasks.base import RulesConfig, SubtaskRules

GOAL_MODES = ("region", "point")
POINT_RULES = ("pose", "mshab")
DISTANCES = ("geodesic", "euclidean")
ARM_CONTROLS = ("policy", "stow")


@dataclass(frozen=True)
class NavigateConfig(RulesConfig):
    horizon: int = 500
    termination: str = "episodic"
    goal_mode: str = "region"
    point_rule: str = "pose"
    point_tolerance: tuple[float, float] = (0.15, 0.25)
    """Point mode: position (m) and heading (rad) tolerances; MS-HAB's are (2.0, 0.5), with
    ``point_rule="mshab"`` measured to the target itself."""
    require_arm_rest: bool = True
    distance: str = "geodesic"
    arm_control: str = "policy"
    """"policy": the policy drives every joint (MS-HAB's and the paper's action). "stow": the
    env servos torso and arm to the rest pose (and keeps the gripper closed on a carried object,
    open otherwise) and the policy drives the base only; its other action dims are ignored.
    Delta-position control integrates any bias of a learned mean into a drifting arm, which
    fails robot_rest long after the base has learned to reach G_r."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name, v, ok in (
            ("goal_mode", self.goal_mode, GOAL_MODES),
            ("point_rule", self.point_rule, POINT_RULES),
            ("distance", self.distance, DISTANCES),
            ("arm_control", self.arm_control, ARM_CONTROLS),
        ):
            if v not in ok:
                raise ConfigurationError(f"unknown {name} {v!r}; choose one of {', '.join(repr(o) for o in ok)}")
        if len(self.point_tolerance) != 2 or min(self.point_tolerance) <= 0:
            raise ConfigurationError(
                f"point_tolerance must be two positive numbers (m, rad), got {self.point_tolerance!r}"
            )


_STOW: dict = {}


def stow_action(action: torch.Tensor, qpos: torch.Tensor, spec, carrying: bool) -> torch.Tensor:
    """``action`` (N, 13) with torso and arm servoed to the rest pose and the gripper closed on
    a carried object (open otherwise): Navigate's ``arm_control="stow"``."""
    L = ACTION_LAYOUT
    key = (id(spec), qpos.device, qpos.dtype)
    if key not in _STOW:  # the joint indices, rest pose and step sizes, once per spec and device
        idx = torch.as_tensor(np.r_[spec.index(TORSO_JOINT), spec.indices(ARM_JOINTS)], device=qpos.device)
        rest = torch.as_tensor(spec.rest_qpos, dtype=qpos.dtype, device=qpos.device)[idx]
        step = torch.tensor([L.body_step] + [L.arm_step] * len(ARM_JOINTS), dtype=qpos.dtype, device=qpos.device)
        _STOW[key] = (spec, idx, rest, step)
    _, idx, rest, step = _STOW[key]
    u = servo_deltas(rest - qpos[:, idx], step)
    action = action.clone()
    action[:, L.body.stop - 1], action[:, L.arm] = u[:, 0], u[:, 1:]
    action[:, L.gripper] = -1.0 if carrying else 1.0
    return action


class NavigateRules(SubtaskRules):
    type = "navigate"
    Config = NavigateConfig

    def __init__(self, env, sub, cfg=None) -> None:
        super().__init__(env, sub, cfg)
        self.carrying_rest_wide = self.carrying
        self.region = env.region
        self.obj = env.scene_builder.movable_objects[sub.held_object] if self.carrying else None
        self._target = torch.as_tensor(sub.target.target.position, dtype=torch.float32, device=self.device)
        self._pgoal = torch.as_tensor(self._point_goal(), dtype=torch.float32, device=self.device)
        self.geodesic = None
        if self.cfg.distance == "geodesic":
            from mpahrl.planning.geodesic import GeodesicField
            from sims.scenes.spawns import BASE_DISC

            goals = self.region.member_poses()[:, :2] if self.cfg.goal_mode == "region" else self._goal_xy()
            self.geodesic = GeodesicField(env.ctx.clearance(sub), BASE_DISC, goals)

    def command(self, action):
        if self.cfg.arm_control == "policy":
            return action
        return stow_action(action, self.env.agent.robot.get_qpos(), self.env.fetch_spec, self.carrying)

    def _point_goal(self) -> np.ndarray:
        """The region member whose base is nearest the target."""
        poses = self.region.member_poses()
        t = self._target[:2].cpu().numpy()
        return poses[np.argmin(np.hypot(poses[:, 0] - t[0], poses[:, 1] - t[1]))]

    def _goal_xy(self) -> np.ndarray:
        src = self._target if self.cfg.point_rule == "mshab" else self._pgoal
        return src[:2].cpu().numpy()[None]

    def grasp_body(self):
        return self.obj

    def observed_object(self):
        return self.obj

    def goal_position(self):
        return self._target.repeat(self.env.num_envs, 1)

    def evaluate(self, info):
        pose = info["base_pose"]
        c = self.cfg
        if c.goal_mode == "region":
            at_goal, straight = self.region.contains_and_distance(pose)
        elif c.point_rule == "pose":
            dxy = torch.linalg.norm(pose[:, :2] - self._pgoal[:2], dim=1)
            at_goal = (dxy <= c.point_tolerance[0]) & (
                wrap_angle(pose[:, 2] - self._pgoal[2]).abs() <= c.point_tolerance[1]
            )
            straight = dxy
        else:
            d = self._target[:2] - pose[:, :2]
            dxy = torch.linalg.norm(d, dim=1)
            bearing = wrap_angle(torch.atan2(d[:, 1], d[:, 0]) - pose[:, 2])
            at_goal = (dxy <= c.point_tolerance[0]) & (bearing.abs() <= c.point_tolerance[1])
            straight = dxy
        dist = straight if self.geodesic is None else torch.maximum(straight, self.geodesic.distance(pose[:, :2]))
        info["at_goal"], info["goal_distance"] = at_goal, torch.where(at_goal, torch.zeros_like(dist), dist)
        ok = at_goal & info["static"]
        if c.require_arm_rest:
            ok = ok & info["robot_rest"] & info["ee_rest"]
        return ok & info["grasped"] if self.carrying else ok

    def fill_reward_state(self, st, info):
        st.nav_distance, st.nav_at_goal = info["goal_distance"], info["at_goal"]

    def reward(self, st):
        return navigate_reward(st)
