#!/usr/bin/env python
"""Scripted-expert success rates per subtask (standard init, cpu, R_MP on so that each episode's
reference path is planned at reset; the expert tracks it, see sims/policies/expert/).

Every episode rebuilds the scene at reset (``reconfiguration_freq=1``, ~1.5 s): on the cpu
backend PhysX keeps contact caches across a plain reset, so without it an episode depends on
the ones before it, and seed k here would not be the seed k of the fixed-seed tests.

Last line: one JSON object with ``success_once``, ``success_at_end``, ``failed_seeds`` (no
success) and ``fail_seeds`` (the episode ended in the env's ``fail``: a force overrun, or the
horizon without success) per subtask case (a case with start-state variants, Close's articulation levels and Pick's object
placements, adds ``per_variant``: variant -> [episodes, successes]) and ``min_success_once``
over the cases.

    .venv/bin/python bench/expert.py [--json] [--seeds 10] [--cases open_drawer ...]
        [--planner rrtconnect:score_weight=0.3]

``--planner`` takes the same ``NAME[:key=value,...]`` as bench/planning.py's ``--planners``:
the reference paths the expert tracks are planned with that PlannerConfig.
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

CASES = {
    "navigate": ("Navigate", {}),
    "pick_tidy": ("Pick", {"task": "tidy_house"}),
    "pick_bowl_drawer": ("Pick", {}),
    "place_bowl": ("Place", {}),
    "pick_apple_fridge": ("Pick", {"target": 1}),
    "place_tidy": ("Place", {"task": "tidy_house"}),
    "place_apple": ("Place", {"target": 1}),
    "open_drawer": ("Open", {}),
    "close_drawer": ("Close", {}),
    "open_fridge": ("Open", {"target": 1}),
    "close_fridge": ("Close", {"target": 1}),
}


def make_case_env(case: str, planner):
    """The env of ``case`` as this bench runs it (cpu, state obs, a scene rebuilt at every reset,
    ``planner`` a PlannerConfig for the paths planned at reset)."""
    import sims.envs  # noqa: F401
    from mpahrl.robot.sapien_fetch import make_maniskill_env

    name, kw = CASES[case]
    return make_maniskill_env(
        f"mpahrl/{name}Subtask-v0",
        obs_mode="state",
        sim_backend="cpu",
        render_backend="none",
        reward_mode="normalized_dense",
        reconfiguration_freq=1,
        planner=planner,
        **kw,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="(the last line is JSON in any case)")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--cases", nargs="+", default=list(CASES))
    ap.add_argument("--planner", default="rrtconnect", help="NAME[:key=value,...] (see bench/planning.py)")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    from mpahrl.planning.config import PlannerConfig
    from planning import planner_spec
    from sims.policies.expert import run_expert

    planner = PlannerConfig(**planner_spec(args.planner))

    out = {}
    for case in args.cases:
        env = make_case_env(case, planner)
        try:
            rows = []
            for seed in range(args.seeds):
                rows.append(run_expert(env, seed))
                rows[-1]["variant"] = env.unwrapped.start_variant
        finally:
            env.close()
        once = sum(r["success_once"] for r in rows) / len(rows)
        end = sum(r["success_at_end"] for r in rows) / len(rows)
        failed = [seed for seed, r in enumerate(rows) if not r["success_once"]]
        fails = [seed for seed, r in enumerate(rows) if r["fail"]]  # a force overrun, or the horizon without success
        out[case] = {
            "success_once": once,
            "success_at_end": end,
            "n": len(rows),
            "failed_seeds": failed,
            "fail_seeds": fails,
        }
        variants = sorted({r["variant"] for r in rows if r["variant"] >= 0})
        if variants:  # success_once per start-state variant (episodes, successes)
            out[case]["per_variant"] = {
                str(k): [
                    sum(r["variant"] == k for r in rows),
                    sum(r["variant"] == k and r["success_once"] for r in rows),
                ]
                for k in variants
            }
        print(
            f"{case}: success_once {once:.2f}, success_at_end {end:.2f} over {len(rows)} seeds; "
            f"failed: {failed} (phases {[rows[k]['phase'] for k in failed]})",
            flush=True,
        )
    res = {
        "planner": args.planner,
        "per_subtask": out,
        "min_success_once": min((v["success_once"] for v in out.values()), default=None),
    }
    print(json.dumps(res))


if __name__ == "__main__":
    main()
