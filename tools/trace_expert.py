#!/usr/bin/env python
"""Where a scripted-expert episode spends its steps: the step each phase starts at, the
articulation's position there and the success flags at the end, for the cases of
bench/expert.py. A tool for finding which phase runs a subtask out of time.

    .venv/bin/python tools/trace_expert.py close_fridge 1 3 8 [--planner rrtconnect]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

FLAGS = ("success", "articulation_done", "ee_rest", "robot_rest", "static", "force_ok", "grasped")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("case")
    ap.add_argument("seeds", type=int, nargs="+")
    ap.add_argument("--planner", default="rrtconnect", help="NAME[:key=value,...] (see bench/planning.py)")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    from expert import CASES, make_case_env
    from planning import planner_spec

    from mpahrl.planning.config import PlannerConfig
    from mpahrl.robot.fetch_spec import load_fetch_spec
    from sims.policies import run_episode
    from sims.policies.expert import ScriptedExpert

    if args.case not in CASES:
        raise SystemExit(f"unknown case {args.case!r}: one of {', '.join(CASES)}")
    env = make_case_env(args.case, PlannerConfig(**planner_spec(args.planner)))
    ex = ScriptedExpert(load_fetch_spec())
    try:
        for seed in args.seeds:
            timeline: list[tuple[int, str, float]] = []
            last: dict = {}

            def on_step(info, timeline=timeline, last=last):
                t = last["t"] = last.get("t", 0) + 1
                if not timeline or timeline[-1][1] != ex.phase.value:
                    view = env.unwrapped.view()
                    q_art = view.joint_position() if view.kind in ("open", "close") else float("nan")
                    timeline.append((t, ex.phase.value, q_art))
                last["info"] = info
                if bool(info["success"][0]) and "first" not in last:
                    last["first"] = t

            r = run_episode(env, ex, seed, on_step=on_step)
            level = env.unwrapped.start_variant
            phases = "  ".join(f"{t}:{p}" + ("" if q != q else f"({q:.2f})") for t, p, q in timeline)
            info = last["info"]
            flags = " ".join(f"{k}={int(bool(info[k][0]))}" for k in FLAGS if k in info)
            print(f"seed {seed} variant {level}: success_once={int(r.success_once)} at step {last.get('first', '-')}")
            print(f"  {phases}")
            print(f"  end: {flags}", flush=True)
    finally:
        env.close()


if __name__ == "__main__":
    main()
