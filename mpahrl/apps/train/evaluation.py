"""Evaluating a policy the way MS-HAB reports it: deterministic actions, held-out spawns on the
val layouts, ``success_once`` (success at any step) and ``success_at_end`` (at the last step).

:class:`SB3Policy` puts a trained SB3 model behind the ``Policy`` protocol of sims.policies, so
the same ``run_episode`` drives the scripted expert, trained policies and (later) the chain.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from mpahrl.apps.train.config import EnvConfig
from mpahrl.errors import ConfigurationError


class SB3Policy:
    """A Stable-Baselines3 model (with its VecNormalize observation statistics, if any)."""

    def __init__(self, model, vecnorm=None, deterministic: bool = True) -> None:
        self.model, self.vecnorm, self.deterministic = model, vecnorm, deterministic

    @classmethod
    def from_checkpoint(cls, cp, device: str = "cpu") -> SB3Policy:
        import pickle

        from stable_baselines3 import PPO, SAC

        algo = {"ppo": PPO, "sac": SAC}[cp.meta["algo"]]
        model = algo.load(cp.model, device=device)
        vecnorm = None
        if cp.vecnormalize is not None:
            with open(cp.vecnormalize, "rb") as f:
                vecnorm = pickle.load(f)  # our own file; VecNormalize without its venv
            vecnorm.training = False
        return cls(model, vecnorm)

    def reset(self, env) -> None:
        pass

    def _own_part(self, o: np.ndarray) -> np.ndarray:
        """The observation this model was trained on: an env that also observes zeta
        (``observe_reference``, for another policy of a chain) appends it, and a model trained
        without it drops that trailing block; any other width is an error."""
        from sims.envs.subtask_env import REFERENCE_DIMS

        want = int(self.model.observation_space.shape[0])
        if o.shape[1] == want:
            return o
        if o.shape[1] == want + REFERENCE_DIMS:
            return o[:, :want]
        raise ConfigurationError(
            f"the policy takes {want}-D observations, the env gives {o.shape[1]}-D: a policy trained with "
            "env.observe_reference needs an env that observes zeta (observe_reference=True)"
        )

    def act(self, obs, env) -> torch.Tensor:
        o = obs.detach().cpu().numpy() if isinstance(obs, torch.Tensor) else np.asarray(obs)
        o = o.reshape(1, -1).astype(np.float32)
        o = self._own_part(o)
        if self.vecnorm is not None:
            o = self.vecnorm.normalize_obs(o)
        a, _ = self.model.predict(o, deterministic=self.deterministic)
        return torch.as_tensor(a[0], dtype=torch.float32)


@dataclass
class EvalResult:
    success_once: float
    success_at_end: float
    episodes: int
    mean_return: float
    mean_length: float
    seconds: float
    per_layout: dict = field(default_factory=dict)
    conditions: dict = field(default_factory=dict)
    """Share of all steps each boolean condition of the info held (at_goal, robot_rest, ...):
    which success condition the policy misses."""

    def to_dict(self) -> dict:
        return asdict(self)

    def line(self) -> str:
        return (
            f"success_once {self.success_once:.2f}  success_at_end {self.success_at_end:.2f}  "
            f"return {self.mean_return:.1f}  length {self.mean_length:.0f}  ({self.episodes} episodes, {self.seconds:.0f} s)"
        )


class EvalEnvs:
    """One batched cpu env per eval layout, made on first use and kept (building one costs seconds)."""

    def __init__(self, env: EnvConfig, spawn_seed: int, init: str | None, build_caches: bool = False) -> None:
        self.env_cfg, self.spawn_seed, self.init, self.build = env, spawn_seed, init, build_caches
        self._envs: dict[int, object] = {}

    def get(self, layout: int):
        from mpahrl.apps.train.envs import make_subtask_env

        if layout not in self._envs:
            self._envs[layout] = make_subtask_env(
                self.env_cfg, layout, build_caches=self.build, spawn_seed=self.spawn_seed, init=self.init
            )
        return self._envs[layout]

    def close(self) -> None:
        for e in self._envs.values():
            e.close()
        self._envs.clear()


def evaluate(policy, envs: EvalEnvs, layouts, episodes: int, progress: bool = False) -> EvalResult:
    """``episodes`` episodes per layout (reset seeds 0..episodes-1, so every call sees the same
    held-out spawns) with ``policy``; returns the success rates over all of them."""
    from tqdm import tqdm

    from mpahrl.apps.train.envs import condition_flags
    from sims.policies import run_episode

    t0 = time.perf_counter()
    rows = []
    per_layout = {}
    counts: dict[str, int] = {}
    steps = [0]

    def count(info):
        steps[0] += 1
        for k, v in condition_flags(info, 1).items():
            counts[k] = counts.get(k, 0) + int(v[0])

    bar = tqdm(total=len(layouts) * episodes, desc="eval", unit="ep", disable=not progress, leave=False)
    for layout in layouts:
        env = envs.get(layout)
        mine = []
        for seed in range(episodes):
            r = run_episode(env, policy, seed=seed, on_step=count)
            mine.append(r)
            bar.update()
        rows += mine
        per_layout[str(layout)] = dict(
            success_once=float(np.mean([r.success_once for r in mine])),
            success_at_end=float(np.mean([r.success_at_end for r in mine])),
        )
    bar.close()
    return EvalResult(
        success_once=float(np.mean([r.success_once for r in rows])),
        success_at_end=float(np.mean([r.success_at_end for r in rows])),
        episodes=len(rows),
        mean_return=float(np.mean([r.ret for r in rows])),
        mean_length=float(np.mean([r.steps for r in rows])),
        seconds=time.perf_counter() - t0,
        per_layout=per_layout,
        conditions={k: c / max(steps[0], 1) for k, c in sorted(counts.items())},
    )
