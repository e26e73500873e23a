#!/usr/bin/env python
"""Draw and store the spawn sets of the subtask environments (also: `mpahrl build-spawns`).

    .venv/bin/python tools/build_spawns.py --all [--tasks tidy_house set_table] \
        [--inits standard challenging door_compartment] [--n 8] [--out outputs/spawns]

One file per (layout, task, subtask, init): format mpahrl-spawns/1 with the robot-model and
scene hashes; current sets are kept, stale ones redrawn. See sims/scenes/spawn_sets.py.
"""

from __future__ import annotations

import sys

from mpahrl.cli import main

if __name__ == "__main__":
    sys.exit(main(["build-spawns", *sys.argv[1:]]))
