#!/usr/bin/env python
"""Whole tasks with the scripted expert, teleport-free, on the held-out layouts 8 and 9: the
chain's success with recovery (retries of a failed subtask from the live state) and without it.

One evaluation per task (``mpahrl evaluate`` with ``--recovery``): an episode runs exactly as
it would without recovery up to its first failure, so the rate without recovery is read from
the same episodes (the episode ended there). Episodes are stored one file each under ``--out``
as they finish: a killed run resumes where it stopped with the same command.

Last line: one JSON object with ``set_table_success``, ``tidy_house_success`` (without
recovery), ``set_table_success_recovery``, ``tidy_house_success_recovery``, ``progressive``
(per task: the progressive completion rate per subtask index, with and without recovery),
``seconds_per_episode`` (per task) and ``episodes`` (per task).

    .venv/bin/python bench/long_horizon.py [--episodes 10] [--workers 2] [--json]
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

TASKS = ("set_table", "tidy_house")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="(the last line is JSON in any case)")
    ap.add_argument("--episodes", type=int, default=10, help="episodes per layout (2 layouts: 20 per task)")
    ap.add_argument("--layouts", type=int, nargs="+", default=[8, 9])
    ap.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    ap.add_argument("--recovery", type=int, default=2, help="retries per subtask")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument(
        "--out", default=None, help="one folder per task below it (default: outputs/bench/long_horizon/<source hash>)"
    )
    args = ap.parse_args()
    from mpahrl.apps.chain.evaluate import TaskEvalConfig, evaluate_task
    from mpahrl.apps.source_hash import source_hash

    args.out = args.out or os.path.join("outputs", "bench", "long_horizon", source_hash())

    out: dict = {"progressive": {}, "seconds_per_episode": {}, "episodes": {}}
    for task in args.tasks:
        cfg = TaskEvalConfig(
            task=task,
            layouts=tuple(args.layouts),
            episodes=args.episodes,
            policies="expert",
            recovery=args.recovery,
            videos=0,
            workers=args.workers,
            out=os.path.join(args.out, task),
        )
        m = evaluate_task(cfg)
        out[f"{task}_success"] = m["task_success_without_recovery"]
        out[f"{task}_success_recovery"] = m["task_success"]
        out["progressive"][task] = {
            "subtasks": m["subtasks"],
            "with_recovery": m["progressive_completion"],
            "without_recovery": m["progressive_completion_without_recovery"],
        }
        out["seconds_per_episode"][task] = m["seconds_per_episode"]
        out["episodes"][task] = m["episodes"]
        print(
            f"{task}: success {m['task_success_without_recovery']:.2f} without recovery, "
            f"{m['task_success']:.2f} with {args.recovery} retries, {m['episodes']} episodes, "
            f"{m['seconds_per_episode']:.0f} s each",
            flush=True,
        )
    print(json.dumps(out))


if __name__ == "__main__":
    main()
