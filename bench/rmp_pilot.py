#!/usr/bin/env python
"""R_MP pilot: which reading of the MP reward moves a fresh PPO policy, in a few thousand steps.

For each R_MP variant (q* reading x normalisation, and no R_MP) a PPO (SB3 defaults but
n_steps 512, gamma 0.99, 256x256 MLP) trains on Pick (TidyHouse, layout 0, standard init) for
``--steps`` env steps, then runs ``--episodes`` deterministic episodes on held-out seeds. Reported
per variant: the closest approach of the TCP to the object (m), the furthest progress along zeta
(s_traj / L, the way back to rest included), grasped at any step, and R_MP's share of the
training reward.

    .venv/bin/python bench/rmp_pilot.py [--steps 6000] [--episodes 4] [--json]

Last line: one JSON object {variant: {min_tcp_obj, progress, grasped, r_mp_share}}.
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

VARIANTS = {
    "none": {"enabled": False},
    "window_inside": {"q_star": "window", "normalization": "inside"},
    "time_inside": {"q_star": "time", "normalization": "inside"},
    "goal_inside": {"q_star": "goal", "normalization": "inside"},
    "window_added": {"q_star": "window", "normalization": "added"},
    "time_added": {"q_star": "time", "normalization": "added"},
}


def make(reward: dict):
    import sims.envs  # noqa: F401
    from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper
    from mpahrl.robot.sapien_fetch import make_maniskill_env

    env = make_maniskill_env(
        "mpahrl/PickSubtask-v0",
        task="tidy_house",
        obs_mode="state",
        sim_backend="cpu",
        render_backend="none",
        reward_mode="normalized_dense",
        reward=reward,
    )
    return CPUGymWrapper(env)


def run(name: str, reward: dict, steps: int, episodes: int) -> dict:
    import numpy as np
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    env = make(reward)
    u = env.unwrapped
    share = []

    class Share(BaseCallback):
        def _on_step(self) -> bool:
            r = float(self.locals["rewards"][0])
            if r > 0:
                share.append(float(self.locals["infos"][0].get("reward_mp", 0.0)) / r)
            return True

    model = PPO(
        "MlpPolicy",
        env,
        n_steps=512,
        batch_size=128,
        gamma=0.99,
        seed=0,
        verbose=0,
        policy_kwargs={"net_arch": [256, 256]},
    )
    t0 = time.time()
    model.learn(steps, callback=Share())
    out = {"min_tcp_obj": [], "progress": [], "grasped": []}
    for ep in range(episodes):
        obs, _ = env.reset(seed=10_000 + ep)
        best_d, best_p, g = np.inf, 0.0, False
        done = False
        while not done:
            a, _ = model.predict(obs, deterministic=True)
            obs, r, term, trunc, info = env.step(a)
            best_d = min(best_d, float(torch.linalg.norm(u.agent.tcp_pos[0] - u.obj.pose.p[0])))
            if bool(u.tracker.has_path[0]):
                total = float(u.tracker._arc_flat.view(u.num_envs, -1)[0].max())
                best_p = max(best_p, float(u.tracker.s_traj()[0]) / max(total, 1e-6))
            g |= bool(info["grasped"])
            done = term or trunc
        out["min_tcp_obj"].append(best_d)
        out["progress"].append(best_p)
        out["grasped"].append(g)
    env.close()
    res = {k: float(np.mean(v)) for k, v in out.items()}
    res["r_mp_share"] = float(np.mean(share)) if share else 0.0
    res["seconds"] = round(time.time() - t0, 1)
    print(f"{name}: " + ", ".join(f"{k} {v:.3f}" for k, v in res.items()), flush=True)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=6000)
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS))
    ap.add_argument("--json", action="store_true", help="(the last line is JSON in any case)")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    res = {v: run(v, VARIANTS[v], args.steps, args.episodes) for v in args.variants}
    print(json.dumps(res))


if __name__ == "__main__":
    main()
