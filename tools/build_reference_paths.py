#!/usr/bin/env python
"""Plan the reference paths of a spawn set offline (also: `mpahrl build-paths`).

    .venv/bin/python tools/build_reference_paths.py --all [--tasks tidy_house set_table] \
        [--inits standard challenging door_compartment] [--per 8] [--out outputs/reference_paths] \
        [--jobs 2] [--planner rrtconnect] [--budget 1.0]

One file per (layout, task, subtask, init, spawn): format mpahrl-path/2 with the robot-model
hash, the scene hash at the subtask's start state and the spawn; current files are skipped,
stale ones re-planned, failures recorded as .failed.json. See mpahrl/apps/planning.py.
"""

from __future__ import annotations

import sys

from mpahrl.cli import main

if __name__ == "__main__":
    sys.exit(main(["build-paths", *sys.argv[1:]]))
