#!/usr/bin/env python
"""Benchmark: forward kinematics and collision queries of the Fetch, Drake and SAPIEN side by side.

Every figure is measured in this one run, on the same random configurations, one core.
Last line of output: one JSON object with

* ``drake_fk_per_s`` / ``sapien_fk_per_s``: configurations per second, set the configuration
  and read the world pose of every link (29 links);
* ``drake_tcp_fk_per_s``: set the configuration and read the TCP only;
* ``drake_collision_queries_per_s``: set + ``HasCollisions`` (the fast self-collision verdict);
* ``drake_penetration_queries_per_s``: set + the list of penetrating pairs with depths;
* ``sapien_contact_queries_per_s``: set + one PhysX step + read contacts (its collision verdict);
* ``sapien_over_drake_fk``: ratio of the two FK rates.

    .venv/bin/python bench/kinematics.py [--n 2000] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def rate(fn, Q: np.ndarray, repeats: int = 3) -> float:
    """Best-of-``repeats`` configurations per second of ``fn`` over ``Q``."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for q in Q:
            fn(q)
        best = min(best, time.perf_counter() - t0)
    return len(Q) / best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from mpahrl.robot.drake_fetch import DrakeFetch
    from mpahrl.robot.sapien_fetch import SapienFetch

    drake = DrakeFetch()
    sapien = SapienFetch(spec=drake.spec)
    spec = drake.spec
    Q = spec.sample_uniform(np.random.default_rng(args.seed), args.n)
    Qd = spec.to_drake(Q)
    plant, ctx, model = drake.plant, drake.plant_context, drake.model
    bodies = list(drake.bodies.values())
    tcp = drake.bodies["gripper_link"]
    art = sapien.articulation
    links = list(sapien.links.values())
    Q32 = Q.astype(np.float32)
    px = sapien._px

    def drake_fk(i):
        plant.SetPositions(ctx, model, Qd[i])
        for b in bodies:
            plant.EvalBodyPoseInWorld(ctx, b)

    def drake_tcp(i):
        plant.SetPositions(ctx, model, Qd[i])
        plant.EvalBodyPoseInWorld(ctx, tcp)

    def sapien_fk(i):
        art.set_qpos(Q32[i])
        for l in links:
            l.get_entity_pose()

    query = drake._query_port

    def drake_coll(i):
        plant.SetPositions(ctx, model, Qd[i])
        query.Eval(drake.sg_context).HasCollisions()

    def drake_pen(i):
        plant.SetPositions(ctx, model, Qd[i])
        query.Eval(drake.sg_context).ComputePointPairPenetration()

    def sapien_contacts(i):
        art.set_qpos(Q32[i])
        px.step()
        px.get_contacts()

    idx = np.arange(args.n)
    small = idx[: max(200, args.n // 4)]
    figures = {
        "n_configs": args.n,
        "drake_fk_per_s": rate(drake_fk, idx),
        "drake_tcp_fk_per_s": rate(drake_tcp, idx),
        "sapien_fk_per_s": rate(sapien_fk, idx),
        "drake_collision_queries_per_s": rate(drake_coll, idx),
        "drake_penetration_queries_per_s": rate(drake_pen, idx),
        "sapien_contact_queries_per_s": rate(sapien_contacts, small),
    }
    figures["sapien_over_drake_fk"] = figures["sapien_fk_per_s"] / figures["drake_fk_per_s"]
    sapien.close()
    for k, v in figures.items():
        print(f"{k:34s} {v:12.1f}" if isinstance(v, float) else f"{k:34s} {v:12d}")
    print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in figures.items()}))


if __name__ == "__main__":
    main()
