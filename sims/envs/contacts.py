"""Contact summaries of one control step, read once per step.

On the cpu backend, ManiSkill's per-link queries each walk the whole contact list (27 robot
links, plus two per grasp check); :func:`cpu_contact_summary` walks it once and returns the
same quantities: the summed norm of the net contact force on every robot link except the
fingers, and the net force of each finger on a given body. On the gpu backend the batched
ManiSkill queries are used as they are.
"""

from __future__ import annotations

import numpy as np
import torch


def cpu_contact_summary(px, robot_entities: set, finger_entities: tuple, other_entity, dt: float):
    """(summed robot-link force norm, {finger entity: (3,) force of contacts with other_entity})."""
    net: dict = {}
    finger = {f: np.zeros(3) for f in finger_entities}
    for c in px.get_contacts():
        e0, e1 = c.bodies[0].entity, c.bodies[1].entity
        r0, r1 = e0 in robot_entities, e1 in robot_entities
        if not (r0 or r1) or not c.points:
            continue
        imp = np.sum([p.impulse for p in c.points], axis=0)  # applied on bodies[0]
        if r0:
            net[e0] = net.get(e0, 0.0) + imp
        if r1:
            net[e1] = net.get(e1, 0.0) - imp
        if other_entity is not None:
            if e0 in finger and e1 is other_entity:
                finger[e0] += imp
            elif e1 in finger and e0 is other_entity:
                finger[e1] -= imp
    total = sum(float(np.linalg.norm(v)) for e, v in net.items() if e not in finger) / dt
    return total, {f: v / dt for f, v in finger.items()}


def grasp_from_finger_forces(agent, forces: dict, min_force: float = 0.5, max_angle_deg: float = 30.0) -> torch.Tensor:
    """ManiSkill's Fetch ``is_grasping`` rule on precomputed finger forces (batch of one)."""
    from mani_skill.utils import common

    if min(float(np.linalg.norm(v)) for v in forces.values()) < min_force:
        return torch.zeros(1, dtype=torch.bool)  # a finger without contact force: not grasping
    ok = []
    for link, sign in ((agent.finger1_link, -1.0), (agent.finger2_link, 1.0)):
        f = torch.as_tensor(forces[link._bodies[0].entity], dtype=torch.float32)[None]
        direction = sign * link.pose.to_transformation_matrix()[..., :3, 1]
        angle = common.compute_angle_between(direction, f.to(direction.device))
        ok.append(
            (torch.linalg.norm(f, dim=1).to(direction.device) >= min_force) & (torch.rad2deg(angle) <= max_angle_deg)
        )
    return ok[0] & ok[1]
