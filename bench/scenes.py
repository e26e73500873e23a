#!/usr/bin/env python
"""Benchmark: embedded apartments on the cpu backend, side by side with ManiSkill's Empty-v1.

For every layout: env build time (gym.make + reset), Drake twin build time, and control steps
per second (env.step with a zero action, state obs, no rendering, 5 physics steps each).
The same is measured for Empty-v1 with the Fetch in the same run, giving a ratio.
Last line: one JSON object with ``build_s``, ``twin_build_s`` and ``steps_per_s`` per layout,
``empty_steps_per_s``, ``min_steps_ratio_vs_empty`` and medians.

    .venv/bin/python bench/scenes.py [--steps 300]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def steps_per_s(env, steps: int) -> float:
    a = np.zeros(env.action_space.shape, dtype=np.float32)
    for _ in range(20):
        env.step(a)
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step(a)
    return steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=300)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    import sims.envs  # noqa: F401
    from mpahrl.robot.sapien_fetch import make_maniskill_env
    from mpahrl.scene.drake_twin import DrakeSceneTwin
    from sims.scenes.layout import N_LAYOUTS

    common = dict(obs_mode="state", sim_backend="cpu", render_backend="none", control_mode="pd_joint_delta_pos")
    env = make_maniskill_env("Empty-v1", robot_uids="fetch", **common)
    env.reset(seed=0)
    empty = steps_per_s(env, args.steps)
    env.close()
    build, twin_build, sps = {}, {}, {}
    for i in range(N_LAYOUTS):
        t0 = time.perf_counter()
        env = make_maniskill_env("mpahrl/ApartmentScene-v0", layout=i, **common)
        env.reset(seed=0)
        build[i] = time.perf_counter() - t0
        u = env.unwrapped
        t0 = time.perf_counter()
        DrakeSceneTwin(u.scene.sub_scenes[0], u.agent.robot._objs[0])
        twin_build[i] = time.perf_counter() - t0
        sps[i] = steps_per_s(env, args.steps)
        env.close()
        print(f"layout {i}: build {build[i]:.2f} s, twin {twin_build[i]:.2f} s, {sps[i]:.0f} steps/s")
    out = {
        "build_s": {str(k): round(v, 3) for k, v in build.items()},
        "twin_build_s": {str(k): round(v, 3) for k, v in twin_build.items()},
        "steps_per_s": {str(k): round(v, 1) for k, v in sps.items()},
        "median_build_s": round(statistics.median(build.values()), 3),
        "median_twin_build_s": round(statistics.median(twin_build.values()), 3),
        "median_steps_per_s": round(statistics.median(sps.values()), 1),
        "empty_steps_per_s": round(empty, 1),
        "min_steps_ratio_vs_empty": round(min(sps.values()) / empty, 3),
    }
    print(f"Empty-v1 (Fetch): {empty:.0f} steps/s")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
