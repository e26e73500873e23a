#!/usr/bin/env python
"""Benchmark: region goals G_r, build time and precision/recall against brute-force Drake IK.

Targets (layout 0): an object on a table (TidyHouse pick), the bowl in the open drawer and
the apple in the open fridge (SetTable picks). For each, G_r is built on the default grid
(5 cm x 10 deg, 4 m x 4 m window, one core) and compared on a coarse sub-grid (20 cm x 30 deg
by default; every coarse pose is a default-grid cell centre) with brute force: full Drake IK
(SNOPT, position + approach, then collision-aware with minimum distance) at every coarse pose
within reach whose base is collision-free.

* ``precision``: share of G_r's coarse poses that are feasible (their stored configuration
  passes an independent Drake check: limits, TCP within 1 cm / 5 deg, collision-free);
  ``precision_vs_bruteforce``: share that brute force also solved.
* ``recall``: share of the truly feasible coarse poses (brute force or verified G_r) in G_r;
  ``recall_vs_bruteforce``: share of brute force's poses in G_r.

``incremental_seconds``: the median time of ``update_region`` over random single-object
changes (``--changes`` per target: a random other object set down 15-45 cm from the target at
its height, as an earlier subtask may leave one), each checked against a full rebuild in the
changed state (``incremental_equal``: every update equalled it); ``full_rebuild_seconds``: the
median of those rebuilds, timed in the same run.

``seconds_per_target``: a build with the reachability tables on disk (they are solved once
per robot model, family and height, and shared by every target, layout and process);
``seconds_per_target_cold_tables``: the same build solving its tables first.

Last line: one JSON object (``seconds_per_target`` is the median over the targets).

    .venv/bin/python bench/region_goals.py [--json] [--coarse-xy 0.2] [--coarse-yaw 30] [--changes 3]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

REACH = 1.45  # m: no TCP target farther than this from the base centre is reachable by the Fetch


def brute_force(twin, target, poses, seed=0):
    """Feasible flags for ``poses`` by full Drake IK (no region-goal code involved)."""
    from mpahrl.ik.drake_ik import solve_ik_at_base

    spec = twin.spec
    base_group = {"base_link", "r_wheel_link", "l_wheel_link", "laser_link", "estop_link", "torso_fixed_link", "root"}
    feas = np.zeros(len(poses), dtype=bool)
    n_ik = 0
    for i, p in enumerate(poses):
        if math.hypot(p[0] - target.position[0], p[1] - target.position[1]) > REACH:
            continue
        q = spec.rest_qpos
        q[:3] = p
        twin.set_robot_q(q, validate=False)
        if any(a in base_group for kind, a, b, d in twin.penetrations() if kind == "robot-scene"):
            continue  # the base itself collides: no arm configuration helps
        n_ik += 1
        q_free = solve_ik_at_base(twin, target, p, collision=False, restarts=2, seed=seed + i)
        if q_free is None:
            continue
        from mpahrl.ik.drake_ik import verify

        if verify(twin, target, q_free):
            feas[i] = True
            continue
        feas[i] = (
            solve_ik_at_base(twin, target, p, q_seed=q_free, collision=True, restarts=1, seed=seed + i) is not None
        )
    return feas, n_ik


def incremental_changes(twin, sub, region, cfg, n: int, rng) -> dict:
    """Time ``update_region`` over ``n`` random single-object changes near the target, each
    compared with (and timed against) a full rebuild; the objects are put back afterwards."""
    from pydrake.math import RigidTransform

    from mpahrl.region_goal.builder import build_region
    from mpahrl.region_goal.incremental import body_spheres, update_region

    t = np.asarray(sub.target.position)
    objs = sorted(o for o, tb in twin.entities.items() if tb.kind == "dynamic" and o not in sub.target.ignore_bodies)
    times, rebuilds, affected, equal = [], [], [], True
    for _ in range(n):
        name = objs[rng.integers(len(objs))]
        X0 = twin.object_pose(name)
        before = body_spheres(twin, [name])
        a, d = rng.uniform(0, 2 * math.pi), rng.uniform(0.15, 0.45)
        twin.set_object_pose(name, RigidTransform(X0.rotation(), t + [d * math.cos(a), d * math.sin(a), 0]))
        after = body_spheres(twin, [name])
        t0 = time.perf_counter()
        upd = update_region(region, twin, sub.target, before, after, cfg)
        times.append(time.perf_counter() - t0)
        affected.append(upd.meta["n_affected"])
        t0 = time.perf_counter()
        full = build_region(twin, sub.target, cfg)
        rebuilds.append(time.perf_counter() - t0)
        equal &= bool(np.array_equal(upd.mask, full.mask) and np.array_equal(upd.q, full.q))
        twin.set_object_pose(name, X0)
        build_region(twin, sub.target, cfg)  # the original state's prefilter grid, for the next change
    return {
        "incremental_runs_s": [round(x, 3) for x in times],
        "full_rebuild_runs_s": [round(x, 3) for x in rebuilds],
        "incremental_affected_poses": affected,
        "incremental_equal": equal,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="(the last line is JSON in any case)")
    ap.add_argument("--layout", type=int, default=0)
    ap.add_argument("--coarse-xy", type=float, default=0.2)
    ap.add_argument("--coarse-yaw", type=float, default=30.0)
    ap.add_argument("--no-bruteforce", action="store_true", help="time the builds only")
    ap.add_argument("--changes", type=int, default=3, help="random single-object changes per target (incremental)")
    ap.add_argument(
        "--targets", nargs="+", default=None, help="subset of object_on_table bowl_in_open_drawer apple_in_open_fridge"
    )
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    from mpahrl.apps.scenes import open_apartment_env
    from mpahrl.ik.drake_ik import verify
    from mpahrl.region_goal.builder import RegionBuildConfig, build_region
    from mpahrl.scene.drake_twin import DrakeSceneTwin
    from sims.scenes.layout import make_layout
    from sims.scenes.subtask_targets import apply_start_state, reset_state, subtask_targets
    from sims.scenes.task_gen import load_embedded_task

    L = make_layout(args.layout)
    env = open_apartment_env(args.layout)
    u = env.unwrapped
    twin = DrakeSceneTwin(u.scene.sub_scenes[0], u.agent.robot._objs[0])
    th = subtask_targets(twin, L, load_embedded_task(args.layout, "tidy_house"))
    st = subtask_targets(twin, L, load_embedded_task(args.layout, "set_table"))
    on_table = next(
        t
        for t in th
        if t.type == "pick" and L.placement(t.target.name).receptacle in ("dining_table", "kitchen_table", "side_table")
    )
    chosen = {
        "object_on_table": on_table,
        "bowl_in_open_drawer": next(t for t in st if t.type == "pick" and t.target.name == "bowl"),
        "apple_in_open_fridge": next(t for t in st if t.type == "pick" and t.target.name == "apple"),
    }
    if args.targets:
        chosen = {k: v for k, v in chosen.items() if k in args.targets}
    cfg = RegionBuildConfig()
    per = {}
    for label, sub in chosen.items():
        reset_state(twin, L)
        apply_start_state(twin, sub)
        from mpahrl.region_goal import builder as B

        # cold: the reachability tables solved from scratch (an empty table folder); then the
        # build as every later one runs, with the tables on disk (shared across targets,
        # layouts and processes) but nothing kept in this process
        user_dir = os.environ.get("MPAHRL_TABLE_DIR")
        with tempfile.TemporaryDirectory() as cold_dir:
            os.environ["MPAHRL_TABLE_DIR"] = cold_dir
            B.forget_tables()
            t0 = time.perf_counter()
            build_region(twin, sub.target, cfg)
            secs_cold = time.perf_counter() - t0
            B.forget_tables()
            t0 = time.perf_counter()
            region = build_region(twin, sub.target, cfg)
            secs = time.perf_counter() - t0
        if user_dir is None:
            os.environ.pop("MPAHRL_TABLE_DIR")
        else:
            os.environ["MPAHRL_TABLE_DIR"] = user_dir
        g = region.grid
        sx, sy = int(round(args.coarse_xy / g.res)), int(round(args.coarse_yaw / math.degrees(g.yaw_res)))
        ix, iy, ik = np.meshgrid(
            np.arange(0, g.n_xy, sx), np.arange(0, g.n_xy, sx), np.arange(0, g.n_yaw, sy), indexing="ij"
        )
        coarse = np.stack([g.xs()[ix.ravel()], g.ys()[iy.ravel()], g.yaws()[ik.ravel()]], axis=1)
        fast = region.contains(coarse)
        # independent check of every fast coarse pose's stored configuration
        members = {tuple(np.round(p, 6)): q for p, q in zip(region.member_poses(), region.q)}
        verified = np.zeros(len(coarse), dtype=bool)
        for i in np.flatnonzero(fast):
            q = members[tuple(np.round(coarse[i], 6))].astype(np.float64)
            verified[i] = verify(twin, sub.target, q)
        t1 = time.perf_counter()
        brute, n_ik = (np.zeros(len(coarse), bool), 0) if args.no_bruteforce else brute_force(twin, sub.target, coarse)
        t_brute = time.perf_counter() - t1
        truth = brute | verified
        per[label] = {
            "target": sub.target.name,
            "seconds": round(secs, 3),
            "seconds_cold_tables": round(secs_cold, 3),
            "n_region_poses": region.n_poses,
            "n_coarse": int(len(coarse)),
            "n_coarse_ik": n_ik,
            "n_fast": int(fast.sum()),
            "n_brute": int(brute.sum()),
            "precision": float(verified[fast].mean()) if fast.any() else 1.0,
            "precision_vs_bruteforce": float(brute[fast].mean()) if fast.any() else 1.0,
            "recall": float(fast[truth].mean()) if truth.any() else 1.0,
            "recall_vs_bruteforce": float(fast[brute].mean()) if brute.any() else 1.0,
            "bruteforce_seconds": round(t_brute, 1),
            "n_ring_candidates_feasible": None,
        }
        from mpahrl.region_goal.ring import select_ring_target

        q0 = twin.spec.rest_qpos
        choice = select_ring_target(twin, sub.target, current_base=q0[:3], region=region)
        per[label]["n_ring_candidates_feasible"] = int(sum(c.feasible for c in choice.candidates))
        inc = incremental_changes(twin, sub, region, cfg, args.changes, np.random.default_rng(0))
        per[label].update(inc)
        print(f"{label}: {json.dumps(per[label])}", flush=True)
        reset_state(twin, L)
    env.close()
    inc_s = [t for p in per.values() for t in p["incremental_runs_s"]]
    out = {
        "seconds_per_target": statistics.median(p["seconds"] for p in per.values()),
        "seconds_per_target_cold_tables": statistics.median(p["seconds_cold_tables"] for p in per.values()),
        "incremental_seconds": statistics.median(inc_s) if inc_s else None,
        "incremental_equal": all(p["incremental_equal"] for p in per.values()),
        "full_rebuild_seconds": statistics.median(t for p in per.values() for t in p["full_rebuild_runs_s"])
        if inc_s
        else None,
        "precision": min(p["precision"] for p in per.values()),
        "precision_vs_bruteforce": min(p["precision_vs_bruteforce"] for p in per.values()),
        "recall": min(p["recall"] for p in per.values()),
        "recall_vs_bruteforce": min(p["recall_vs_bruteforce"] for p in per.values()),
        "n_region_poses": {k: p["n_region_poses"] for k, p in per.items()},
        "n_ring_candidates_feasible": {k: p["n_ring_candidates_feasible"] for k, p in per.items()},
        "grid": {"res": cfg.res, "yaw_deg": 360 / cfg.n_yaw, "window_m": 2 * cfg.half_size},
        "coarse": {"xy": args.coarse_xy, "yaw_deg": args.coarse_yaw},
        "per_target": per,
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
