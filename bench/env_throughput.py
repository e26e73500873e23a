#!/usr/bin/env python
"""Benchmark: steps/s of every subtask env with R_MP on and off, side by side in one run with
ManiSkill's ``PickCube-v1`` for the Fetch (state obs, cpu backend, one env, random actions).

Each env is stepped ``--steps`` times after a warm-up, in interleaved blocks of 50 steps
with PickCube and with its R_MP on/off twin so that machine noise hits all alike, the order
reversed every other round (resets at
episode ends are included;
with R_MP on, the reference path of each spawn comes from the offline cache when
``--path-dir`` holds it, else it is planned online at reset, as the env does).

Last line: one JSON object with ``steps_per_s`` per env, ``mp_on_over_off`` (min over subtasks)
and ``env_over_pickcube`` (min over subtasks, R_MP off).

    .venv/bin/python bench/env_throughput.py [--json] [--steps 600] [--path-dir outputs/reference_paths]
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

SUBTASKS = {"Pick": {}, "Place": {"target": 1}, "Open": {}, "Close": {"target": 1}, "Navigate": {}}


def _make(env_id: str, seed: int, **kw):
    from mpahrl.robot.sapien_fetch import make_maniskill_env

    env = make_maniskill_env(env_id, obs_mode="state", sim_backend="cpu", render_backend="none", **kw)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    for _ in range(20):
        env.step(env.action_space.sample())
    return env


def _run(env, steps: int) -> float:
    import torch

    t = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if bool(torch.as_tensor(term | trunc).any()):
            env.reset()
    return time.perf_counter() - t


def rates(env_ids_kw: list[tuple[str, dict]], steps: int, block: int = 50, seed: int = 0) -> list[float]:
    """steps/s of several envs measured side by side: blocks of ``block`` steps, interleaved,
    so that machine noise hits all of them alike; the order of the envs is reversed every
    other round (A B C C B A ...), so that no env always runs right after the same one."""
    envs = [_make(e, seed, **kw) for e, kw in env_ids_kw]
    spent = [0.0] * len(envs)
    try:
        for r in range(max(1, steps // block)):
            order = range(len(envs)) if r % 2 == 0 else reversed(range(len(envs)))
            for i in order:
                spent[i] += _run(envs[i], block)
    finally:
        for env in envs:
            env.close()
    return [max(1, steps // block) * block / s for s in spent]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="(the last line is JSON in any case)")
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--path-dir", default=None, help="offline reference paths (default: plan online at reset)")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    import mani_skill.envs  # noqa: F401
    import sims.envs  # noqa: F401

    out = {"steps": args.steps, "path_source": "cache" if args.path_dir else "online"}
    on_off, over_pc = {}, {}
    for name, kw in SUBTASKS.items():
        env_id = f"mpahrl/{name}Subtask-v0"
        pc, off, on = rates(
            [
                ("PickCube-v1", {"robot_uids": "fetch", "reward_mode": "normalized_dense"}),
                (env_id, {"mp_reward": False, "reward_mode": "normalized_dense", **kw}),
                (env_id, {"mp_reward": True, "path_dir": args.path_dir, "reward_mode": "normalized_dense", **kw}),
            ],
            args.steps,
        )
        out[f"{name.lower()}_pickcube"], out[f"{name.lower()}_mp_off"], out[f"{name.lower()}_mp_on"] = pc, off, on
        on_off[name], over_pc[name] = on / off, off / pc
        print(
            f"{env_id}: {off:.0f} steps/s R_MP off, {on:.0f} on (x{on / off:.3f}); PickCube-v1 (fetch) {pc:.0f} "
            f"(x{off / pc:.2f})",
            flush=True,
        )
    out["mp_on_over_off"] = min(on_off.values())
    out["env_over_pickcube"] = min(over_pc.values())
    out["mp_on_over_off_per_subtask"] = on_off
    out["env_over_pickcube_per_subtask"] = over_pc
    print(json.dumps(out))


if __name__ == "__main__":
    main()
