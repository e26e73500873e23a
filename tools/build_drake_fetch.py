#!/usr/bin/env python
"""Generate the Drake-loadable Fetch (drake_models/fetch) from the Fetch that mani-skill ships.

    .venv/bin/python tools/build_drake_fetch.py            # (re)build
    .venv/bin/python tools/build_drake_fetch.py --if-stale # build only if missing or stale

See mpahrl/robot/drake_export.py for what is generated and why.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from mpahrl.paths import DRAKE_FETCH_DIR
from mpahrl.robot.drake_export import export_drake_fetch, model_status


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=DRAKE_FETCH_DIR, help="output folder (default: %(default)s)")
    ap.add_argument("--if-stale", action="store_true", help="do nothing if the model is present and current")
    args = ap.parse_args(argv)
    if args.if_stale:
        why = model_status(args.out)
        if why is None:
            print(f"[drake-fetch] {args.out} is current")
            return 0
        print(f"[drake-fetch] {why}; regenerating")
    t0 = time.perf_counter()
    res = export_drake_fetch(args.out)
    print(
        f"[drake-fetch] wrote {res.out_dir} ({res.n_collision_hulls} convex hulls, "
        f"<= {res.max_hull_vertices} vertices each) in {time.perf_counter() - t0:.1f} s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
