"""The Drake twin synced from the live simulation: each scene's SAPIEN state is the truth.

``read_sim_state`` reads one sub-scene's state through ManiSkill's batched handles (so it works
on the cpu and the gpu backend): every movable object's pose, every articulation's joint
positions and the robot's configuration. ``sync_twin`` writes it into the twin and attaches a
held object with the grasp transform X_GO the simulation actually has (not an assumed one).
``SimState`` is also what a subtask's start state is recorded as (see SubtaskContext)."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np


@dataclass
class SimState:
    """One sub-scene's state: object poses (4x4 X_WO), articulation positions, robot q (15, SAPIEN order)."""

    object_poses: dict[str, np.ndarray] = field(default_factory=dict)
    articulation_qpos: dict[str, np.ndarray] = field(default_factory=dict)
    robot_q: np.ndarray | None = None

    def without(self, *names: str | None) -> "SimState":
        """The same state without the objects ``names`` (e.g. a held one)."""
        drop = {n for n in names if n}
        return SimState(
            {k: v for k, v in self.object_poses.items() if k not in drop}, dict(self.articulation_qpos), self.robot_q
        )

    def digest(self) -> str:
        """A short hash of the scene part (objects and articulations, rounded to 0.1 mm / 1e-4)."""
        h = hashlib.sha256()
        for k in sorted(self.object_poses):
            h.update(k.encode() + np.round(self.object_poses[k][:3], 4).tobytes())
        for k in sorted(self.articulation_qpos):
            h.update(k.encode() + np.round(self.articulation_qpos[k], 4).tobytes())
        return h.hexdigest()[:16]


def changed_bodies(a: SimState, b: SimState, tol: float = 1e-4) -> list[str]:
    """Objects and articulations whose pose / joint positions differ between ``a`` and ``b``
    (beyond ``tol``, m or rad; an object in only one of them counts)."""
    out = []
    for name in sorted(set(a.object_poses) | set(b.object_poses)):
        Xa, Xb = a.object_poses.get(name), b.object_poses.get(name)
        if Xa is None or Xb is None or np.abs(Xa[:3] - Xb[:3]).max() > tol:
            out.append(name)
    for name in sorted(set(a.articulation_qpos) | set(b.articulation_qpos)):
        qa, qb = a.articulation_qpos.get(name), b.articulation_qpos.get(name)
        if qa is None or qb is None or np.abs(qa - qb).max() > tol:
            out.append(name)
    return out


def _pose_matrix(pose, i: int) -> np.ndarray:
    return pose.to_transformation_matrix()[i].cpu().numpy().astype(np.float64)


def read_sim_state(movable_objects: dict, articulations: dict, robot=None, env_index: int = 0) -> SimState:
    """The state of sub-scene ``env_index`` from ManiSkill actors / articulations (batched)."""
    objs = {name: _pose_matrix(a.pose, env_index) for name, a in movable_objects.items()}
    arts = {name: a.get_qpos()[env_index].cpu().numpy().astype(np.float64) for name, a in articulations.items()}
    q = robot.get_qpos()[env_index].cpu().numpy().astype(np.float64) if robot is not None else None
    return SimState(objs, arts, q)


def apply_to_twin(twin, state: SimState) -> None:
    """Write ``state``'s objects and articulations (and robot, when it has one) into the twin;
    articulation positions are clipped to the twin's limits (PhysX overshoots them by 1e-7 to 1e-5)."""
    from pydrake.math import RigidTransform

    for name, X in state.object_poses.items():
        if name in twin.entities:
            twin.set_object_pose(name, RigidTransform(X))
    for name, q in state.articulation_qpos.items():
        if name in twin.articulations:
            twin.set_articulation_qpos(name, twin.clip_articulation_qpos(name, q))
    if state.robot_q is not None:
        twin.set_robot_q(state.robot_q, validate=False)


def sync_twin(twin, state: SimState, held: str | None = None) -> None:
    """The twin in ``state``; ``held`` (an object in the hand) attached at the X_GO the
    simulation has, read from the synced robot and object poses."""
    twin.detach()
    apply_to_twin(twin, state)
    if held is not None:
        twin.attach(held)  # X_GO = X_WG^-1 X_WO of the synced poses: the real grasp
