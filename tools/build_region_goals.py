#!/usr/bin/env python
"""Build the region-goal maps G_r of embedded layouts offline (also: `mpahrl build-regions`).

    .venv/bin/python tools/build_region_goals.py --all [--tasks tidy_house set_table] \
        [--out outputs/region_maps] [--jobs 2] [--no-png] [--only SUBSTRING] [--force]

Resumable (valid maps are skipped), atomic (a killed build leaves only complete maps), one
worker process per layout. See mpahrl/apps/regions.py and mpahrl/region_goal/storage.py.
"""

from __future__ import annotations

import sys

from mpahrl.cli import main

if __name__ == "__main__":
    sys.exit(main(["build-regions", *sys.argv[1:]]))
