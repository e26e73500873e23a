#!/usr/bin/env python
"""Write the TidyHouse and SetTable task files of every embedded layout
(sims/scenes/tasks/*.yaml, committed). Deterministic: rerunning rewrites identical files.

    .venv/bin/python tools/build_tasks.py [--check]   # --check: fail if a file is out of date
"""

from __future__ import annotations

import sys

from mpahrl.cli import main

if __name__ == "__main__":
    sys.exit(main(["build-tasks", *sys.argv[1:]]))
