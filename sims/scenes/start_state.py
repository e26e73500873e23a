"""A subtask's start state placed in the simulation, and recorded from it into the context.

The chain before the subtask decides it: articulations opened or closed as the earlier
subtasks left them, objects already placed standing on their goals, objects still in an
opened drawer carried out with it. The state is set in SAPIEN (every env in ``env_idx``) and
then read back from env 0 (``sims.scenes.twin_sync``), so that the Drake twin, the region map,
the spawns and the reference paths are all built for, and hashed by, what the simulation holds.
"""

from __future__ import annotations

import torch

from mani_skill.utils.structs.pose import Pose


def put(obj, env_idx: torch.Tensor, p: torch.Tensor, q: torch.Tensor) -> None:
    """Set a rigid object's pose (position (3,) or (b, 3), quaternion wxyz) at rest in envs ``env_idx``."""
    b = len(env_idx)
    obj.set_pose(Pose.create_from_pq(p=p.expand(b, 3), q=q.expand(b, 4)))
    obj.set_linear_velocity(torch.zeros((b, 3)))
    obj.set_angular_velocity(torch.zeros((b, 3)))


def place_start_state(env, ctx, sub, env_idx: torch.Tensor) -> bool:
    """Put envs ``env_idx`` of ``env`` (its scene builder's objects and articulations) in the
    start state of ``sub`` (the held object is the env's to place, in the hand); when env 0 is
    among them, record its state in ``ctx``. Returns True when the recorded state changed."""
    from mpahrl.geometry import yaw_quat
    from sims.scenes.subtask_targets import object_start
    from sims.scenes.twin_sync import read_sim_state

    sb = env.scene_builder
    state = dict(sub.target.articulation_qpos)
    with torch.device(env.device):
        for name, art in sb.articulations.items():  # those the task does not move: closed
            art.set_qpos(torch.full_like(art.qpos[env_idx], float(state.get(name, 0.0))))
            art.set_qvel(torch.zeros_like(art.qvel[env_idx]))
        carried, placed = ctx.task.object_progress(sub.index)
        # every object is put, the task's and the rest, position and yaw: a start state placed
        # after another one (a variant after another, as prepare_caches does) is then the one a
        # fresh reset gives, and so are its maps, which are stored under its name
        goals = {o.name: o.goal_position for o in ctx.task.objects}
        for name, obj in sb.movable_objects.items():
            if name == sub.held_object or name in carried:
                continue
            yaw = ctx.layout.placement(name).yaw
            if name in placed:
                p = goals[name]
            else:  # where it was placed, carried along by an opened drawer
                moved = sub.target.object_placement if name in sub.target.target.ignore_bodies else None
                p = object_start(ctx.layout, name, state, moved)
                if moved is not None:  # a placement-noise variant (sims.scenes.placement_noise)
                    yaw = moved.yaw
            put(obj, env_idx, torch.as_tensor(p, dtype=torch.float32), torch.tensor(yaw_quat(yaw), dtype=torch.float32))
    if 0 not in env_idx.tolist():
        return False
    return ctx.record_start_state(sub, read_sim_state(sb.movable_objects, sb.articulations))
