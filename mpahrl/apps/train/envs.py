"""The training env factory: SB3 VecEnvs over the subtask envs, with per-episode metrics.

* cpu: one env per worker process (``SubprocVecEnv``, or ``DummyVecEnv`` in this process),
  worker ``rank`` on ``layouts[rank % len(layouts)]``, seeded ``seed + rank`` by SB3's
  ``VecEnv.seed``. Workers never build caches (``build_caches=False``): :func:`prepare_caches`
  builds them first in the main process.
* gpu: one batched env of ``n_envs`` sub-scenes behind :class:`BatchedVecEnv`, an SB3 VecEnv
  with partial auto-reset (ManiSkill's own SB3 wrapper fails on gymnasium 1.x wrapped envs).

Both report a finished episode as ``info["mpahrl_episode"]`` (:class:`EpisodeStats`: the
same numbers whatever the backend), which the metrics callback logs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from mpahrl.apps.train.config import EnvConfig, TrainConfig

EPISODE_KEY = "mpahrl_episode"


def env_kwargs(env: EnvConfig, layout: int, *, spawn_seed: int | None = None, init: str | None = None) -> dict:
    """Keyword arguments of ``make_maniskill_env`` for one layout of ``env``."""
    kw: dict[str, Any] = dict(
        layout=int(layout),
        task=env.task,
        target=env.target,
        init=init or env.init,
        rules=dict(env.rules),
        reward=dict(env.reward),
        n_spawns=env.n_spawns,
        spawn_seed=env.spawn_seed if spawn_seed is None else spawn_seed,
        region_dir=str(Path(env.cache_dir) / "region_maps"),
        spawn_dir=str(Path(env.cache_dir) / "spawns"),
        region_config=dict(env.region) if env.region else None,
        obs_mode="state",
        reward_mode=env.reward_mode,
        render_backend="none",
    )
    if env.goal_mode is not None:
        kw["goal_mode"] = env.goal_mode
    if env.observe_reference:  # (left out otherwise: the env kwargs of older demos stay equal)
        kw["observe_reference"] = True
    return kw


def make_subtask_env(env: EnvConfig, layout: int, *, build_caches: bool, sim_backend: str = "cpu", **over):
    """The batched ManiSkill subtask env (torch tensors, leading env dim)."""
    import sims.envs  # noqa: F401  (registers the ids)
    from mpahrl.robot.sapien_fetch import make_maniskill_env

    kw = {**env_kwargs(env, layout), **over}
    return make_maniskill_env(env.env_id, sim_backend=sim_backend, build_caches=build_caches, **kw)


def condition_flags(info: dict, n: int) -> dict[str, torch.Tensor]:
    """The boolean (n,) conditions of a step's info (success, at_goal, grasped, robot_rest, ...)."""
    return {k: v for k, v in info.items() if isinstance(v, torch.Tensor) and v.dtype == torch.bool and v.shape == (n,)}


class EpisodeStats:
    """Per-env running sums of one episode, on batched torch tensors; ``update`` returns the
    finished episodes' summaries (success_once / success_at_end as MS-HAB reports them, return,
    length, R_MP's part of the return and the final cumulative contact force)."""

    def __init__(self, n: int, device) -> None:
        z = lambda dt=torch.float32: torch.zeros(n, dtype=dt, device=device)  # noqa: E731
        self.ret, self.ret_mp, self.length = z(), z(), z(torch.long)
        self.success_once, self.fail_once = z(torch.bool), z(torch.bool)
        self.flags: dict[str, torch.Tensor] = {}
        """Steps each boolean condition of the info (at_goal, grasped, robot_rest, ...) held:
        which success condition a policy never meets."""

    def reset(self, idx=None) -> None:
        for t in (self.ret, self.ret_mp, self.length, self.success_once, self.fail_once, *self.flags.values()):
            if idx is None:
                t.zero_()
            else:
                t[idx] = 0

    def update(self, reward, done, info: dict) -> list[dict | None]:
        reward = torch.as_tensor(reward, dtype=torch.float32, device=self.ret.device).reshape(-1)
        self.ret += reward
        self.ret_mp += torch.as_tensor(info.get("reward_mp", 0.0), device=self.ret.device).reshape(-1).float()
        self.length += 1
        self.success_once |= info["success"].reshape(-1).to(self.ret.device)
        self.fail_once |= info["fail"].reshape(-1).to(self.ret.device)
        for k, v in condition_flags(info, len(self.ret)).items():
            if k not in self.flags:
                self.flags[k] = torch.zeros_like(self.length)
            self.flags[k] += v.to(self.ret.device).long()
        out: list[dict | None] = [None] * len(reward)
        done = torch.as_tensor(done, device=self.ret.device).reshape(-1)
        for i in torch.nonzero(done).flatten().tolist():
            ret = float(self.ret[i])
            out[i] = dict(
                success_once=bool(self.success_once[i]),
                success_at_end=bool(info["success"].reshape(-1)[i]),
                fail_once=bool(self.fail_once[i]),
                ret=ret,
                length=int(self.length[i]),
                ret_mp=float(self.ret_mp[i]),
                mp_share=float(self.ret_mp[i]) / ret if ret > 0 else 0.0,
                cumulative_force=float(info["cumulative_force"].reshape(-1)[i]),
                flags={k: float(c[i]) / int(self.length[i]) for k, c in self.flags.items()},
            )
        return out


def _np(x):
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    if isinstance(x, dict):
        return {k: _np(v) for k, v in x.items()}
    return x


def _first(x):
    if isinstance(x, dict):
        return {k: _first(v) for k, v in x.items()}
    if isinstance(x, np.ndarray) and x.ndim >= 1 and len(x) == 1:
        v = x[0]
        return v.item() if isinstance(v, np.generic) else v
    return x


class SingleEnv(gym.Wrapper):
    """A one-env ManiSkill env as a plain gymnasium env (numpy, unbatched) for one SB3 worker:
    its info holds ``success``, ``fail`` and, at the episode's last step, the
    :class:`EpisodeStats` summary in ``info["mpahrl_episode"]``."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        base = env.unwrapped
        if base.num_envs != 1:
            raise ValueError("SingleEnv wraps a one-env ManiSkill env")
        self.observation_space = base.single_observation_space
        self.action_space = base.single_action_space
        self.stats = EpisodeStats(1, "cpu")

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.stats.reset()
        return _first(_np(obs)), _first(_np(info))

    def step(self, action):
        obs, rew, term, trunc, info = self.env.step(torch.as_tensor(np.asarray(action), dtype=torch.float32)[None])
        ep = self.stats.update(rew.cpu(), (term | trunc).cpu(), {k: v.cpu() for k, v in _tensors(info).items()})[0]
        # a slim info: SubprocVecEnv pickles it through a pipe every step; the rest is in the episode summary
        out = {"success": bool(info["success"][0]), "fail": bool(info["fail"][0])}
        if ep is not None:
            out[EPISODE_KEY] = ep
        return _first(_np(obs)).astype(np.float32), float(rew[0]), bool(term[0]), bool(trunc[0]), out


def _tensors(info: dict) -> dict:
    return {k: v for k, v in info.items() if isinstance(v, torch.Tensor)}


def make_worker_env(env: EnvConfig, layout: int, build_caches: bool = False):
    """A picklable-friendly constructor of one SB3 worker's env (Monitor on top)."""
    from stable_baselines3.common.monitor import Monitor

    return Monitor(SingleEnv(make_subtask_env(env, layout, build_caches=build_caches, sim_backend="cpu")))


class _WorkerFactory:
    """``SubprocVecEnv`` pickles its env constructors: a class, not a closure."""

    def __init__(self, env: EnvConfig, layout: int) -> None:
        self.env, self.layout = env, layout

    def __call__(self):
        import os

        import torch as _torch

        os.environ.setdefault("OMP_NUM_THREADS", "1")
        _torch.set_num_threads(1)
        return make_worker_env(self.env, self.layout, build_caches=False)


def make_vec_env(cfg: TrainConfig):
    """The SB3 VecEnv of ``cfg`` (see the module docstring)."""
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    if cfg.env.sim_backend == "gpu":
        if len(cfg.env.layouts) != 1:
            from mpahrl.errors import ConfigurationError

            raise ConfigurationError("the gpu backend batches one layout: set env.layouts to one layout")
        base = make_subtask_env(cfg.env, cfg.env.layouts[0], build_caches=False, sim_backend="gpu", num_envs=cfg.n_envs)
        return BatchedVecEnv(base)
    fns = [_WorkerFactory(cfg.env, layout) for layout in train_layouts(cfg)]
    if cfg.vec_env == "dummy" or cfg.n_envs == 1:
        return DummyVecEnv(fns)
    return SubprocVecEnv(fns, start_method="forkserver")


def train_layouts(cfg: TrainConfig) -> list[int]:
    """The layout of every worker (one per sub-scene on the gpu backend: all the same)."""
    if cfg.env.sim_backend == "gpu":
        return [cfg.env.layouts[0]]
    return [cfg.env.layouts[i % len(cfg.env.layouts)] for i in range(cfg.n_envs)]


def prepare_caches(cfg: TrainConfig, progress: bool = False) -> dict[str, dict]:
    """Build (if ``env.build_caches``) or check the region maps and spawn sets of every train
    and eval layout in this process, and return their fingerprints per ``layout/role``; with
    ``build_caches=False`` a missing one raises :class:`CacheMissingError` naming the command."""
    from tqdm import tqdm

    jobs = [(l, "train", cfg.env.spawn_seed, cfg.env.init) for l in dict.fromkeys(train_layouts(cfg))]
    jobs += [(l, "eval", cfg.eval.spawn_seed, cfg.eval.init or cfg.env.init) for l in cfg.eval.layouts]
    out = {}
    for layout, role, seed, init in tqdm(jobs, desc="caches", unit="env", disable=not progress):
        env = make_subtask_env(cfg.env, layout, build_caches=cfg.env.build_caches, spawn_seed=seed, init=init)
        try:
            env.reset(seed=0)
            out[f"{layout}/{role}"] = env.unwrapped.cache_fingerprint()
        finally:
            env.close()
    return out


class BatchedVecEnv(VecEnv):
    """An SB3 VecEnv over one batched ManiSkill env (the gpu backend; also runs with one env
    on the cpu backend). Done sub-envs are reset in place (partial reset) and their last
    observation goes to ``info["terminal_observation"]``, as SB3 expects."""

    def __init__(self, env) -> None:
        base = env.unwrapped
        self._env, self.base = env, base
        super().__init__(base.num_envs, base.single_observation_space, base.single_action_space)
        self.stats = EpisodeStats(base.num_envs, base.device)
        self._seed: int | None = None
        self._actions = None

    def seed(self, seed: int | None = None):
        self._seed = seed
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    def reset(self):
        seed = None if self._seed is None else [self._seed + i for i in range(self.num_envs)]
        obs, _ = self._env.reset(seed=seed)
        self._seed = None
        self.stats.reset()
        return obs.detach().cpu().numpy().copy()

    def step_async(self, actions) -> None:
        self._actions = torch.as_tensor(np.asarray(actions), dtype=torch.float32, device=self.base.device)

    def step_wait(self):
        obs, rew, term, trunc, info = self._env.step(self._actions)
        done = term | trunc
        eps = self.stats.update(rew, done, info)
        obs_np = obs.detach().cpu().numpy().copy()
        infos: list[dict] = [{} for _ in range(self.num_envs)]
        idx = torch.nonzero(done).flatten()
        if len(idx):
            for i in idx.tolist():
                infos[i] = {"terminal_observation": obs_np[i].copy(), EPISODE_KEY: eps[i]}
                infos[i]["TimeLimit.truncated"] = bool(trunc[i]) and not bool(term[i])
                infos[i]["episode"] = {"r": eps[i]["ret"], "l": eps[i]["length"], "t": 0.0}
            new_obs, _ = self._env.reset(options={"env_idx": idx})
            self.stats.reset(idx)
            obs_np[idx.cpu().numpy()] = new_obs.detach().cpu().numpy()[idx.cpu().numpy()]
        return obs_np, rew.detach().cpu().numpy().astype(np.float32).copy(), done.cpu().numpy().copy(), infos

    def close(self) -> None:
        self._env.close()

    def get_attr(self, name, indices=None):
        return [getattr(self.base, name)] * len(self._idx(indices))

    def set_attr(self, name, value, indices=None) -> None:
        setattr(self.base, name, value)

    def env_method(self, name, *args, indices=None, **kwargs):
        return [getattr(self.base, name)(*args, **kwargs)]

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._idx(indices))

    def _idx(self, indices):
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else list(indices)
