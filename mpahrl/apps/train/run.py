"""``mpahrl train``: one linear run (config -> caches -> envs -> model -> learn -> checkpoint).

A new run writes its resolved config to ``<run>/config.yaml`` and refuses a folder that holds
one; ``resume(run)`` reads it back, removes what a killed write left half done, loads the
latest complete checkpoint (model, VecNormalize statistics, SAC's replay buffer when stored)
and continues with the same step counter until ``total_timesteps``.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from pathlib import Path

from mpahrl.apps.train import checkpoints as ckpt
from mpahrl.apps.train.config import TrainConfig, config_to_yaml, load_train_config, with_discount
from mpahrl.atomic_io import write_json, write_text
from mpahrl.errors import ConfigurationError


def _versions() -> dict:
    import stable_baselines3
    import torch

    import mani_skill

    return {"sb3": stable_baselines3.__version__, "torch": torch.__version__, "mani_skill": mani_skill.__version__}


def build_model(cfg: TrainConfig, venv):
    """A fresh SB3 model of ``cfg.model_algo`` on ``venv``."""
    from stable_baselines3 import PPO, SAC

    if cfg.model_algo == "ppo":
        p = cfg.ppo
        model = PPO(
            "MlpPolicy",
            venv,
            learning_rate=p.learning_rate,
            n_steps=p.n_steps,
            batch_size=p.batch_size,
            n_epochs=p.n_epochs,
            gamma=p.gamma,
            gae_lambda=p.gae_lambda,
            clip_range=p.clip_range,
            ent_coef=p.ent_coef,
            vf_coef=p.vf_coef,
            max_grad_norm=p.max_grad_norm,
            target_kl=p.target_kl,
            policy_kwargs=dict(net_arch=list(p.net_arch), log_std_init=p.log_std_init, ortho_init=p.ortho_init),
            seed=cfg.seed,
            device=cfg.device,
            verbose=0,
        )
        import torch

        from mpahrl.robot.fetch_spec import ACTION_LAYOUT

        with torch.no_grad():
            for group, v in p.log_std_init_groups.items():
                model.policy.log_std[getattr(ACTION_LAYOUT, group)] = float(v)
        return model
    s = cfg.sac
    return SAC(
        "MlpPolicy",
        venv,
        learning_rate=s.learning_rate,
        buffer_size=s.buffer_size,
        learning_starts=s.learning_starts,
        batch_size=s.batch_size,
        tau=s.tau,
        gamma=s.gamma,
        train_freq=s.train_freq,
        gradient_steps=s.gradient_steps,
        ent_coef=s.ent_coef,
        policy_kwargs=dict(net_arch=list(s.net_arch)),
        seed=cfg.seed,
        device=cfg.device,
        verbose=0,
    )


def _learn_from_demos(cfg: TrainConfig, model, vecnorm) -> None:
    """Observation statistics from the demos, then BC of the actor and (SAC) the demos in the
    replay buffer, as ``cfg.demos`` asks."""
    from mpahrl.apps.train.demos import add_to_replay, bc_pretrain, fit_obs_normalizer, load_demo_sets, value_warmup

    replay = cfg.model_algo == "sac" and cfg.demos.replay
    demos = load_demo_sets(cfg.demos.folders, cfg.env, rewards=replay)  # BC needs observations and actions only
    if vecnorm is not None:
        fit_obs_normalizer(vecnorm, demos)
    d = cfg.demos
    if d.bc_epochs > 0:

        def log(epoch, loss):
            model.logger.record("bc/nll", loss)
            model.logger.dump(epoch)

        bc_pretrain(model, demos, vecnorm, d.bc_epochs, d.bc_lr, d.bc_batch_size, cfg.seed, log, fit_std=d.bc_fit_std)
        if d.rl_log_std is not None and cfg.algo == "ppo":
            import torch

            with torch.no_grad():
                model.policy.log_std.fill_(float(d.rl_log_std))
    if replay:
        add_to_replay(model, demos, vecnorm)
    if cfg.algo == "ppo" and d.value_warmup_rollouts > 0 and d.bc_epochs > 0:
        for i, loss in enumerate(value_warmup(model, d.value_warmup_rollouts)):
            model.logger.record("bc/value_mse", loss)
            model.logger.dump(i)


def _check_caches(start, fingerprints: dict) -> None:
    """A resumed run continues on the episode distribution it was trained on."""
    old = start.meta.get("caches", {})
    for key, fp in fingerprints.items():
        if key in old and old[key] != fp:
            diff = sorted(k for k in fp if old[key].get(k) != fp.get(k))
            raise ckpt.CheckpointError(
                f"the caches of {key} changed since {start.path} was written ({', '.join(diff)}): the robot model, "
                "start state or spawn set differs; start a new run, or resume anyway with --allow-cache-change"
            )


def train(
    cfg: TrainConfig | None,
    run_dir: Path | str,
    *,
    resume: bool = False,
    progress: bool = True,
    allow_cache_change: bool = False,
) -> dict:
    """Train (or, with ``resume``, continue) the run in ``run_dir``; returns a summary."""
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import VecNormalize

    from mpahrl.apps.train.callbacks import EpisodeMetricsCallback, EvalCheckpointCallback, TqdmCallback
    from mpahrl.apps.train.envs import make_vec_env, prepare_caches
    from mpahrl.apps.train.evaluation import EvalEnvs, SB3Policy, evaluate

    run = Path(run_dir)
    if resume:
        if not (run / "config.yaml").is_file():
            raise ckpt.CheckpointError(f"{run} is not a run folder (no config.yaml); start one with --config")
        cfg = load_train_config(run / "config.yaml")
        ckpt.remove_partial(run)
        start = ckpt.latest_checkpoint(run)
    else:
        if cfg is None:
            raise ConfigurationError("train() needs a config for a new run")
        if (run / "config.yaml").exists():
            raise ConfigurationError(
                f"{run} already holds a run; continue it with --resume {run}, or choose another --out"
            )
        cfg = with_discount(cfg)
        if cfg.algo == "bc":  # no RL steps: one in-process env only gives the network its spaces
            cfg = dataclasses.replace(
                cfg, n_envs=1, vec_env="dummy", env=dataclasses.replace(cfg.env, layouts=cfg.env.layouts[:1])
            )
        run.mkdir(parents=True, exist_ok=True)
        write_text(run / "config.yaml", config_to_yaml(cfg))
        write_text(run / "command.txt", " ".join(["mpahrl", *sys.argv[1:]]) + "\n")
        start = None
    config_yaml = config_to_yaml(cfg)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    torch.set_num_threads(cfg.torch_threads)

    fingerprints = prepare_caches(cfg, progress=progress)
    if start is not None and not allow_cache_change:
        _check_caches(start, fingerprints)
    venv = make_vec_env(cfg)
    eval_envs = EvalEnvs(cfg.env, cfg.eval.spawn_seed, cfg.eval.init or cfg.env.init)
    try:
        if start is None:
            if cfg.normalize_obs:
                venv = VecNormalize(venv, norm_obs=True, norm_reward=False, gamma=cfg.gamma)
            model = build_model(cfg, venv)
            model.set_logger(configure(str(run / "tb"), ["tensorboard"]))
            if cfg.demos.path:
                _learn_from_demos(cfg, model, venv if cfg.normalize_obs else None)
        else:
            if cfg.normalize_obs:
                if start.vecnormalize is None:
                    raise ckpt.CheckpointError(f"{start.path} lacks {ckpt.VECNORM} although normalize_obs is on")
                venv = VecNormalize.load(str(start.vecnormalize), venv)
                venv.training = True
            algo = {"ppo": PPO, "sac": SAC}[cfg.model_algo]
            model = algo.load(start.model, env=venv, device=cfg.device)
            if start.replay_buffer is not None and cfg.model_algo == "sac":
                model.load_replay_buffer(start.replay_buffer)
            model.set_random_seed(cfg.seed + model.num_timesteps)  # fresh worker seeds after the resume point
            if cfg.model_algo == "sac" and cfg.demos.path and cfg.demos.replay and start.replay_buffer is None:
                from mpahrl.apps.train.demos import add_to_replay, load_demo_sets

                add_to_replay(model, load_demo_sets(cfg.demos.folders, cfg.env), None)
            model.set_logger(configure(str(run / "tb"), ["tensorboard"]))

        def meta(step: int) -> dict:
            return {
                "step": int(step),
                "algo": cfg.model_algo,
                "trained_by": cfg.algo,
                "env_id": cfg.env.env_id,
                "caches": fingerprints,
                **_versions(),
            }

        def eval_fn(model_, vecnorm):
            return evaluate(SB3Policy(model_, vecnorm), eval_envs, cfg.eval.layouts, cfg.eval.episodes)

        from tqdm import tqdm

        metrics = EpisodeMetricsCallback()
        saver = EvalCheckpointCallback(run, eval_fn, meta, config_yaml, cfg, console=tqdm.write)
        callbacks = [metrics, TqdmCallback(cfg.total_timesteps, metrics, enabled=progress), saver]
        if cfg.demos.reg_steps > 0:
            from mpahrl.apps.train.demo_regularizer import DemoRegularizer
            from mpahrl.apps.train.demos import load_demo_sets

            d = cfg.demos
            demos = load_demo_sets(d.folders, cfg.env, rewards=False)
            vecnorm = venv if cfg.normalize_obs else None
            callbacks.append(
                DemoRegularizer(demos, vecnorm, d.reg_steps, d.reg_lr, d.reg_decay, d.bc_batch_size, cfg.seed)
            )
        remaining = 0 if cfg.algo == "bc" else cfg.total_timesteps - model.num_timesteps
        t0 = time.perf_counter()
        if remaining > 0:
            model.learn(total_timesteps=remaining, reset_num_timesteps=False, callback=callbacks)
        wall = time.perf_counter() - t0
        saver.init_callback(model)  # (learn() may not have run: nothing remained)
        saver.num_timesteps = model.num_timesteps
        last = ckpt.latest_checkpoint(run)
        if last is None or last.step != model.num_timesteps:
            saver.save_periodic()
        final = saver.history[-1] if saver.history else None
        if final is None or final["step"] != model.num_timesteps:
            final = saver.evaluate_now()
        summary = {
            "run": str(run),
            "steps": int(model.num_timesteps),
            "resumed_from": start.step if start is not None else None,
            "seconds": wall,
            "success_once": final["success_once"],
            "success_at_end": final["success_at_end"],
        }
        write_json(run / "summary.json", summary)
        return summary
    finally:
        venv.close()
        eval_envs.close()
