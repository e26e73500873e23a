#!/usr/bin/env python
"""Region-goal members replayed in SAPIEN in the start state the subtask env really holds.

For each case a region map is built twice with the same settings: from the task's planned
state (the twin never synced from the simulation: objects placed by earlier subtasks missing,
an object in an opened drawer where the closed drawer held it) and from the start state
recorded from the simulation (what the envs use now). ``--members`` members of each map are
then put on the robot in the env's live start state, one physics substep is taken, and a
member counts as colliding when a robot link penetrates anything but the subtask's own object
by more than 5 mm.

    .venv/bin/python bench/live_state_members.py [--members 200] [--json]

Last line: one JSON object {case: {"planned": share, "live": share, "n": members}}.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile

os.environ.setdefault("OMP_NUM_THREADS", "1")

CASES = {
    "tidy_place_2": ("Place", {"task": "tidy_house", "target": 1}),
    "tidy_pick_2": ("Pick", {"task": "tidy_house", "target": 1}),
    "set_table_pick_bowl": ("Pick", {}),
    "set_table_place_bowl": ("Place", {}),
}
PENETRATION = 0.005


def colliding_share(env, region, n: int) -> float:
    import numpy as np
    import torch

    u = env.unwrapped
    allowed = {u.obj._objs[0]} if u.obj is not None else set()
    robot = u._robot_entities
    state = u.get_state_dict()
    rng = np.random.default_rng(0)
    idx = rng.choice(len(region.q), size=min(n, len(region.q)), replace=False)
    hits = 0
    for k in idx:
        u.set_state_dict(state)
        q = torch.as_tensor(region.q[k], dtype=torch.float32)[None]
        u.agent.robot.set_qpos(q)
        u.agent.robot.set_qvel(torch.zeros_like(q))
        u.scene.px.step()
        for c in u.scene.px.get_contacts():
            e0, e1 = c.bodies[0].entity, c.bodies[1].entity
            if (e0 in robot) == (e1 in robot) or e0 in allowed or e1 in allowed:
                continue
            if any(p.separation < -PENETRATION for p in c.points):
                hits += 1
                break
    u.set_state_dict(state)
    return hits / len(idx)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--members", type=int, default=200)
    ap.add_argument("--cases", nargs="+", default=list(CASES))
    ap.add_argument("--json", action="store_true", help="(the last line is JSON in any case)")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    import sims.envs  # noqa: F401
    from mpahrl.robot.sapien_fetch import make_maniskill_env
    from sims.scenes.region_cache import load_or_build_region
    from sims.scenes.subtask_context import SubtaskContext

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for case in args.cases:
            name, kw = CASES[case]
            env = make_maniskill_env(
                f"mpahrl/{name}Subtask-v0",
                obs_mode="state",
                sim_backend="cpu",
                render_backend="none",
                reward_mode="normalized_dense",
                region_dir=f"{tmp}/live",
                spawn_dir=f"{tmp}/spawns",
                n_spawns=8,
                **kw,
            )
            try:
                env.reset(seed=0)
                u = env.unwrapped
                planned = SubtaskContext.from_scene(
                    u.scene.sub_scenes[0], u.agent.robot._objs[0], u.layout_index, u.task_name
                )
                psub = planned.resolve(u.chain_index)
                planned.set_state(psub)  # the planned state: no record from the simulation
                old = load_or_build_region(planned.twin, u.layout_index, u.task_name, psub.target, f"{tmp}/planned")
                env.reset(seed=0)
                row = {
                    "planned": colliding_share(env, old, args.members),
                    "live": colliding_share(env, u.region, args.members),
                    "n": args.members,
                    "members_planned": int(old.n_poses),
                    "members_live": int(u.region.n_poses),
                }
            finally:
                env.close()
            out[case] = row
            print(
                f"{case}: colliding share planned-state map {row['planned']:.3f}, live-state map {row['live']:.3f} "
                f"({row['members_planned']} / {row['members_live']} members)",
                flush=True,
            )
    print(json.dumps(out))


if __name__ == "__main__":
    main()
