"""The read-only view of a one-env subtask env that scripted policies act on: the subtask's
facts (fixed for the episode) and live readings of the simulation (numpy, world frame, env
0: poses and joint positions as float64, points as the simulation's float32). A policy that reads only this view works in the subtask envs and in the chain
(``SequentialTaskEnv`` is a ``SubtaskEnv`` whose subtask changes)."""

from __future__ import annotations

import numpy as np


def _matrix(pose) -> np.ndarray:
    """4x4 world transform of a one-env ManiSkill pose."""
    return pose.to_transformation_matrix()[0].cpu().numpy().astype(np.float64)


class SubtaskView:
    """``env.unwrapped.view()``: what the current subtask is and where things are now."""

    def __init__(self, env) -> None:
        u = env.unwrapped
        self._u = u
        sub = u.sub
        self.kind: str = sub.type
        """"navigate" | "pick" | "place" | "open" | "close"."""
        self.holds_object: bool = bool(sub.held_object)
        """The subtask starts with an object in the hand (Place, a carrying Navigate)."""
        self.target = sub.target.target
        """The subtask's IK target (mpahrl.ik.targets.GraspTarget): approach families, stand-off."""
        self.fixture = u.ctx.layout.fixture(u.art_name) if u.art_name else None
        """Open / Close: the articulated fixture (joint axis, origin, type, handle and panel boxes)."""
        self.joint_target = u.art_target
        """Open / Close: the joint position that succeeds (above it for Open, below for Close)."""
        self.joint_range = u.art_range
        """Open / Close: (lower, upper) of the joint."""

    def reference_path(self):
        """The episode's reference path zeta (None when planning failed)."""
        return self._u.reference_path(0)

    def qpos(self) -> np.ndarray:
        """(15,) robot joint positions (SAPIEN order: base x, y, yaw first)."""
        return self._u.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)

    def tcp_pose(self) -> np.ndarray:
        return _matrix(self._u.agent.tcp.pose)

    def base_pose(self) -> np.ndarray:
        return _matrix(self._u.agent.base_link.pose)

    def handle_link_pose(self) -> np.ndarray:
        return _matrix(self._u.handle_link.pose)

    def handle_point(self) -> np.ndarray:
        return self._u.handle_point()[0].cpu().numpy()

    def joint_position(self) -> float:
        return float(self._u.art.get_qpos()[0, 0])

    def joint_velocity(self) -> float:
        return float(self._u.art.get_qvel()[0, 0])

    def grasped(self) -> bool:
        """The fingers grasp the subtask's object (Open / Close: the handle) now."""
        return bool(self._u.grasped()[0])

    def object_position(self) -> np.ndarray:
        return self._u.obj.pose.p[0].cpu().numpy()

    def held_offset(self) -> np.ndarray:
        """TCP minus held-object position (world)."""
        return (self._u.agent.tcp.pose.p[0] - self._u.obj.pose.p[0]).cpu().numpy()

    def goal_position(self) -> np.ndarray:
        """The subtask's goal point (Place: where the object goes)."""
        return self._u.goal_position()[0].cpu().numpy()
