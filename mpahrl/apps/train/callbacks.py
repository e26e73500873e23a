"""SB3 callbacks of ``mpahrl train``: episode metrics to TensorBoard, a tqdm bar, and the
periodic evaluation + checkpointing (best by eval success kept apart)."""

from __future__ import annotations

import json
import time
from collections import deque
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from mpahrl.apps.train import checkpoints as ckpt
from mpahrl.apps.train.envs import EPISODE_KEY
from mpahrl.atomic_io import write_json

METRICS = ("success_once", "success_at_end", "fail_once", "ret", "length", "mp_share", "cumulative_force")


class EpisodeMetricsCallback(BaseCallback):
    """Every finished training episode's metrics as ``episode/<name>`` scalars, and the share of
    its steps each boolean condition held as ``conditions/<name>`` (means over the log
    interval); ``recent`` keeps the last 50 for the progress bar."""

    def __init__(self) -> None:
        super().__init__()
        self.recent: deque = deque(maxlen=50)

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", ()):
            ep = info.get(EPISODE_KEY)
            if ep is None:
                continue
            self.recent.append(ep)
            for k in METRICS:
                self.logger.record_mean(f"episode/{k}", float(ep[k]))
            for k, v in ep.get("flags", {}).items():
                self.logger.record_mean(f"conditions/{k}", v)
        return True

    def success_rate(self) -> float | None:
        return float(np.mean([e["success_once"] for e in self.recent])) if self.recent else None


class TqdmCallback(BaseCallback):
    """A progress bar over the whole run's steps (it starts at the resumed step count)."""

    def __init__(self, total: int, metrics: EpisodeMetricsCallback | None = None, enabled: bool = True) -> None:
        super().__init__()
        self.total, self.metrics, self.enabled = total, metrics, enabled
        self.bar = None

    def _on_training_start(self) -> None:
        from tqdm import tqdm

        self.bar = tqdm(
            total=self.total, initial=self.num_timesteps, unit="step", desc="train", disable=not self.enabled
        )
        self._last = self.num_timesteps
        self._t = time.perf_counter()

    def _on_step(self) -> bool:
        self.bar.update(self.num_timesteps - self._last)
        self._last = self.num_timesteps
        if self.metrics is not None and time.perf_counter() - self._t > 2.0:
            s = self.metrics.success_rate()
            if s is not None:
                self.bar.set_postfix(success=f"{s:.2f}", refresh=False)
            self._t = time.perf_counter()
        return True

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.close()


class EvalCheckpointCallback(BaseCallback):
    """Every ``eval_every`` steps: evaluate (held-out spawns, val layouts), log, print one line,
    and save ``best/`` when the success (``success_once``, ties by ``success_at_end``) beats the
    best so far; every ``ckpt_every`` steps: a periodic checkpoint (``keep`` kept).

    The schedule continues from the model's step count, so a resumed run evaluates and saves
    at the same steps as an uninterrupted one. ``evals.json`` in the run folder lists every
    evaluation (rewritten atomically)."""

    def __init__(self, run: Path, evaluate_fn, meta_fn, config_yaml: str, cfg, console=print) -> None:
        super().__init__()
        self.run, self.evaluate_fn, self.meta_fn, self.config_yaml = Path(run), evaluate_fn, meta_fn, config_yaml
        self.cfg = cfg
        self.console = console
        self.history: list[dict] = []
        p = self.run / "evals.json"
        if p.is_file():
            self.history = json.loads(p.read_text())
        best = ckpt.read_checkpoint(self.run / "best") if (self.run / "best" / ckpt.META).is_file() else None
        self.best_key = tuple(best.meta["eval"]["key"]) if best is not None else None

    def _on_training_start(self) -> None:
        ev, ck = self.cfg.eval.every_steps, self.cfg.checkpoint.every_steps
        self.next_eval = (self.num_timesteps // ev + 1) * ev
        self.next_ckpt = (self.num_timesteps // ck + 1) * ck
        # evaluations from a killed segment past the resumed step are redone
        self.history = [h for h in self.history if h["step"] <= self.num_timesteps]
        if self.cfg.eval.at_start and self.num_timesteps == 0 and not self.history:
            self.evaluate_now()

    def _vecnorm(self):
        from stable_baselines3.common.vec_env import VecNormalize

        env = self.model.get_env()
        return env if isinstance(env, VecNormalize) else None

    def _save(self, dest: Path, extra: dict | None = None) -> ckpt.Checkpoint:
        meta = {**self.meta_fn(self.num_timesteps), **(extra or {})}
        return ckpt.save_checkpoint(
            dest,
            self.model,
            self._vecnorm(),
            meta,
            self.config_yaml,
            replay=self.cfg.algo == "sac" and self.cfg.sac.save_replay_buffer,
        )

    def evaluate_now(self) -> dict:
        res = self.evaluate_fn(self.model, self._vecnorm())
        row = {"step": int(self.num_timesteps), **res.to_dict()}
        self.history.append(row)
        write_json(self.run / "evals.json", self.history)
        for k in ("success_once", "success_at_end", "mean_return", "mean_length"):
            self.logger.record(f"eval/{k}", row[k])
        self.logger.dump(self.num_timesteps)
        self.console(f"[eval] step {self.num_timesteps:,}  {res.line()}")
        key = (row["success_once"], row["success_at_end"])
        if self.best_key is None or key > self.best_key:
            self.best_key = key
            self._save(self.run / "best", {"eval": {**row, "key": list(key)}})
        return row

    def save_periodic(self) -> ckpt.Checkpoint:
        cp = self._save(ckpt.checkpoint_dir(self.run) / f"step_{self.num_timesteps:09d}")
        ckpt.write_latest(self.run, cp)
        ckpt.prune(self.run, self.cfg.checkpoint.keep)
        return cp

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.next_eval:
            self.evaluate_now()
            self.next_eval += self.cfg.eval.every_steps
        if self.num_timesteps >= self.next_ckpt:
            self.save_periodic()
            self.next_ckpt += self.cfg.checkpoint.every_steps
        return True
