#!/usr/bin/env python
"""Benchmark: what training costs on top of the env, side by side in one run.

With the same ``--workers`` env processes (SB3 ``SubprocVecEnv`` over the subtask env, as
``mpahrl train`` builds them from the shipped config ``--config``):

* ``env_steps_per_s``: random actions, no learning;
* ``ppo_steps_per_s`` / ``sac_steps_per_s``: SB3 PPO / SAC learning (the shipped config's
  hyperparameters, VecNormalize, the metrics callback of ``mpahrl train``; no evaluations or
  checkpoints), over ``--steps`` env steps after a warm-up;
* ``ppo_over_env`` / ``sac_over_env``: their ratios to the raw env rate (goal for PPO: >= 0.8);
* ``rss_growth``: (RSS of the trainer and its workers at the end of a ``--rss-steps`` PPO run
  - RSS after its first 10 %) / RSS after its first 10 % (goal: <= 0.1);
* ``profile``: the share of one process's training time (PPO in-process, ``DummyVecEnv``, one
  env) spent in physics (sapien), ManiSkill's framework, this project's code (mpahrl, sims),
  SB3 and torch (the update and the policy's forward passes), by cProfile's own time per file.

The three rate measurements are interleaved in rounds (env, PPO, SAC, ...) so that machine
noise hits them alike. Last line: one JSON object.

    .venv/bin/python bench/train_throughput.py [--json] [--workers 2] [--steps 6000] [--rounds 2] [--rss-steps 200000]
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def _rss_mb(pid: int) -> float:
    """Resident memory (MB) of ``pid`` and its descendants (Linux /proc)."""
    from pathlib import Path

    def rss(p: int) -> float:
        for line in Path(f"/proc/{p}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return float(line.split()[1]) / 1024
        return 0.0

    def children(p: int) -> list[int]:
        out = []
        for t in Path(f"/proc/{p}/task").iterdir():
            out += [int(c) for c in (t / "children").read_text().split()]
        return out

    todo, total = [pid], 0.0
    while todo:
        p = todo.pop()
        try:
            total += rss(p)
            todo += children(p)
        except (FileNotFoundError, ProcessLookupError):
            continue
    return total


def _venv(cfg):
    from stable_baselines3.common.vec_env import VecNormalize

    from mpahrl.apps.train.envs import make_vec_env

    venv = make_vec_env(cfg)
    return VecNormalize(venv, norm_obs=True, norm_reward=False, gamma=cfg.gamma) if cfg.normalize_obs else venv


def env_rate(cfg, steps: int) -> float:
    venv = _venv(cfg)
    try:
        venv.reset()
        n = venv.num_envs
        act = lambda: np.stack([venv.action_space.sample() for _ in range(n)])  # noqa: E731
        for _ in range(50):
            venv.step(act())
        t0 = time.perf_counter()
        for _ in range(steps // n):
            venv.step(act())
        return (steps // n) * n / (time.perf_counter() - t0)
    finally:
        venv.close()


def learn_rate(cfg, steps: int, rss: list | None = None) -> float:
    """Env steps/s of ``cfg``'s algorithm learning ``steps`` steps after a warm-up of one
    rollout (PPO) or ``learning_starts`` (SAC)."""
    from stable_baselines3.common.callbacks import BaseCallback

    from mpahrl.apps.train.callbacks import EpisodeMetricsCallback
    from mpahrl.apps.train.run import build_model

    class Clock(BaseCallback):
        def __init__(self, warm: int) -> None:
            super().__init__()
            self.warm, self.t0, self.n0, self.marks = warm, None, 0, []

        def _on_step(self) -> bool:
            if self.t0 is None and self.num_timesteps >= self.warm:
                self.t0, self.n0 = time.perf_counter(), self.num_timesteps
            if rss is not None and self.n_calls % 500 == 0:
                rss.append((self.num_timesteps, _rss_mb(os.getpid())))
            return True

    venv = _venv(cfg)
    try:
        model = build_model(cfg, venv)
        warm = cfg.ppo.n_steps * cfg.n_envs if cfg.model_algo == "ppo" else cfg.sac.learning_starts
        clock = Clock(warm)
        model.learn(total_timesteps=warm + steps, callback=[EpisodeMetricsCallback(), clock])
        return (model.num_timesteps - clock.n0) / (time.perf_counter() - clock.t0)
    finally:
        venv.close()


GROUPS = (
    ("physics (sapien)", ("sapien",)),
    ("ManiSkill framework", ("mani_skill",)),
    ("this project (mpahrl, sims)", ("/mpahrl/", "/sims/")),
    ("SB3", ("stable_baselines3",)),
    ("torch", ("torch",)),
    ("gymnasium", ("gymnasium",)),
)


def profile_split(cfg, steps: int) -> dict:
    """Share of cProfile's own time per group over ``steps`` PPO steps in one process."""
    import dataclasses

    one = dataclasses.replace(
        cfg, n_envs=1, vec_env="dummy", env=dataclasses.replace(cfg.env, layouts=cfg.env.layouts[:1])
    )
    pr = cProfile.Profile()
    pr.enable()
    learn_rate(one, steps)
    pr.disable()
    st = pstats.Stats(pr).stats
    total = sum(v[2] for v in st.values())
    out = {name: 0.0 for name, _ in GROUPS}
    out["other (numpy, python, builtins)"] = 0.0
    for (path, _, func), v in st.items():
        where = func if path == "~" else path  # C functions: the owner's name is in the function's
        for name, keys in GROUPS:
            if any(k in where for k in keys):
                out[name] += v[2]
                break
        else:
            out["other (numpy, python, builtins)"] += v[2]
    return {k: round(v / total, 3) for k, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="(the last line is JSON in any case)")
    ap.add_argument("--config", default="navigate_ppo", help="shipped config (or YAML file) of the env and PPO")
    ap.add_argument("--sac-config", default="navigate_sac")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--steps", type=int, default=6000, help="env steps per rate measurement")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--rss-steps", type=int, default=200_000, help="length of the RSS run (0: skip)")
    ap.add_argument("--profile-steps", type=int, default=3000, help="in-process PPO steps profiled (0: skip)")
    ap.add_argument("--cache-dir", default="outputs")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    from mpahrl.apps.train.config import load_train_config
    from mpahrl.apps.train.envs import prepare_caches

    over = [f"n_envs={args.workers}", f"env.cache_dir={args.cache_dir}", f"env.layouts={[0] * args.workers}"]
    ppo = load_train_config(args.config, over)
    sac = load_train_config(args.sac_config, [*over, "sac.learning_starts=1000"])
    prepare_caches(ppo, progress=True)
    rates: dict[str, list[float]] = {"env": [], "ppo": [], "sac": []}
    for r in range(args.rounds):
        for name, fn in (
            ("env", lambda: env_rate(ppo, args.steps)),
            ("ppo", lambda: learn_rate(ppo, args.steps)),
            ("sac", lambda: learn_rate(sac, args.steps)),
        ):
            rates[name].append(fn())
            print(f"round {r}: {name} {rates[name][-1]:.0f} steps/s", flush=True)
    med = {k: statistics.median(v) for k, v in rates.items()}
    out = {
        "workers": args.workers,
        "env_steps_per_s": round(med["env"], 1),
        "ppo_steps_per_s": round(med["ppo"], 1),
        "sac_steps_per_s": round(med["sac"], 1),
        "ppo_over_env": round(med["ppo"] / med["env"], 3),
        "sac_over_env": round(med["sac"] / med["env"], 3),
        "rates": {k: [round(x, 1) for x in v] for k, v in rates.items()},
    }
    if args.profile_steps:
        out["profile"] = profile_split(ppo, args.profile_steps)
        print(f"profile: {out['profile']}", flush=True)
    if args.rss_steps:
        rss: list = []
        learn_rate(ppo, args.rss_steps, rss)
        first = next(m for n, m in rss if n >= 0.1 * args.rss_steps)
        out["rss_mb"] = {"after_10pct": round(first, 1), "end": round(rss[-1][1], 1)}
        out["rss_growth"] = round((rss[-1][1] - first) / first, 4)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
