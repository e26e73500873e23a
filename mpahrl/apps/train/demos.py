"""Demonstrations of the scripted expert in ManiSkill's trajectory format, and learning from them.

``collect_demos`` runs the expert (sims/policies/expert/) on the training env of a config
(same rules, reward and init, spawn set 0 of each training layout) through ManiSkill's
``RecordEpisode``, so ``<out>/layoutNN/trajectory.{h5,json}`` is what ManiSkill's replay tools
read. Only successful episodes are kept by default. With ``action_noise`` > 0 the expert's
actions are executed with Gaussian noise (DART: the demos then hold the states a cloned
policy drifts into); with a ``learner`` checkpoint the learner acts at each step with
probability 1 - ``beta`` (DAgger: the states are the learner's own). The expert's actions,
the labels behaviour cloning fits, then go to ``<out>/layoutNN/expert_actions.npz`` (one
array per kept trajectory, ``traj_K``); with noise an episode is kept when it succeeded at
some step, with a learner every episode is kept (its labels are the expert's in every state
it visited, which is what DAgger aggregates). Each layout's folder is written under a
hidden name and renamed when complete, so a killed collection resumes at the first missing
layout. ``demos.json`` records the env section the demos were collected with; learning from
demos of another env section is refused.

``bc_pretrain`` fits an SB3 policy's action distribution to the demo actions (maximum
likelihood, the observation normalized as training will normalize it); ``add_to_replay`` puts
the demo transitions into SAC's replay buffer.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mpahrl.apps.train.config import EnvConfig, TrainConfig, with_discount
from mpahrl.atomic_io import write_json
from mpahrl.config_io import to_dict
from mpahrl.errors import ConfigurationError

PARTIAL = ".partial-"
TRAJ = "trajectory"
LABELS = "expert_actions.npz"


def _env_record(env: EnvConfig) -> dict:
    """The parts of the env section that decide what a demo is (not where caches live)."""
    d = to_dict(env)
    for k in ("layouts", "cache_dir", "build_caches", "sim_backend", "region"):
        d.pop(k)
    return d


def _stored_env_record(meta: dict) -> dict:
    """A demo folder's env record, fields added to EnvConfig since it was written at their
    defaults (which is what those demos were collected with)."""
    return {**_env_record(EnvConfig()), **meta["env"]}


def collect_demos(
    cfg: TrainConfig,
    out: Path | str,
    episodes: int,
    successes_only: bool = True,
    progress=False,
    action_noise: float = 0.0,
    learner: str | Path | None = None,
    beta: float = 0.0,
    first_seed: int = 0,
):
    """``episodes`` expert episodes (reset seeds first_seed..first_seed+episodes-1) per training
    layout; returns a summary with the kept and attempted counts per layout. ``action_noise``:
    the std of the noise executed around the executed actions, as a fraction of each action's
    half range; ``learner``: a checkpoint (or run folder: its best) whose deterministic policy
    acts with probability 1 - ``beta`` at each step."""
    from mani_skill.utils.wrappers import RecordEpisode
    from tqdm import tqdm

    import torch

    from mpahrl.apps.train.envs import make_subtask_env, train_layouts
    from mpahrl.robot.fetch_spec import load_fetch_spec
    from sims.policies import run_episode
    from sims.policies.base import RelabelledActions
    from sims.policies.expert import ScriptedExpert

    cfg = with_discount(cfg)
    out = Path(out)
    mixer = None
    if learner is not None:
        from mpahrl.apps.train import checkpoints as ckpt
        from mpahrl.apps.train.evaluation import SB3Policy

        cp = ckpt.read_checkpoint(learner)
        if cp.meta.get("env_id") != cfg.env.env_id:
            raise ConfigurationError(
                f"the learner {cp.path} was trained on {cp.meta.get('env_id')}, the demos are for {cfg.env.env_id}"
            )
        mixer = SB3Policy.from_checkpoint(cp)
        learner = str(cp.path)
    out.mkdir(parents=True, exist_ok=True)
    record = _env_record(cfg.env)
    meta_path = out / "demos.json"
    how = {
        "action_noise": action_noise,
        "learner": learner,
        "beta": beta if learner else None,
        "first_seed": first_seed,
    }
    if meta_path.is_file():
        old = json.loads(meta_path.read_text())
        old_how = {"action_noise": 0.0, "learner": None, "beta": None, "first_seed": 0} | {
            k: old[k] for k in how if k in old
        }
        if _stored_env_record(old) != record or old_how != how:
            raise ConfigurationError(
                f"{out} holds demos of another env section, action noise, learner or seeds; use another --out"
            )
    write_json(meta_path, {"env": record, "episodes": episodes, "successes_only": successes_only, **how})
    relabel = action_noise > 0 or mixer is not None
    for p in out.glob(PARTIAL + "*"):
        shutil.rmtree(p, ignore_errors=True)
    summary = {}
    expert = ScriptedExpert(load_fetch_spec())
    for layout in dict.fromkeys(train_layouts(cfg)):
        dest = out / f"layout{layout:02d}"
        if (dest / f"{TRAJ}.json").is_file():
            summary[str(layout)] = json.loads((dest / "summary.json").read_text())
            continue
        tmp = out / f"{PARTIAL}layout{layout:02d}"
        env = make_subtask_env(cfg.env, layout, build_caches=True)
        env = RecordEpisode(
            env,
            str(tmp),
            save_trajectory=True,
            save_video=False,
            save_on_reset=False,
            trajectory_name=TRAJ,
            record_reward=True,
            record_env_state=True,
            source_type="scripted_expert",
            source_desc="mpahrl ScriptedExpert tracking the planned reference path zeta",
        )
        kept, labels = 0, {}
        policy = (
            RelabelledActions(expert, action_noise, learner=mixer, beta=beta, seed=first_seed * 1000 + layout)
            if relabel
            else expert
        )
        successes = 0
        try:
            seeds = range(first_seed, first_seed + episodes)
            for seed in tqdm(seeds, desc=f"demos layout {layout}", unit="ep", disable=not progress):
                r = run_episode(env, policy, seed=seed, gamma=cfg.gamma)
                successes += int(r.success_once)
                if mixer is not None:
                    keep = True
                else:  # with noise the robot seldom stays still to the end: success at some step
                    keep = (r.success_once if action_noise > 0 else r.success_at_end) or not successes_only
                env.flush_trajectory(save=keep)
                if keep and relabel:
                    labels[f"traj_{kept}"] = torch.stack(policy.labels).numpy()
                kept += int(keep)
        finally:
            env.close()
        if relabel:
            np.savez(tmp / LABELS, **labels)
        row = {"attempted": episodes, "kept": kept, "success_once": successes}
        if mixer is not None:
            row["learner_steps"] = policy.learner_steps
        (tmp / "summary.json").write_text(json.dumps(row) + "\n")
        os.replace(tmp, dest)
        summary[str(layout)] = row
    return {"out": str(out), "per_layout": summary, "kept": sum(r["kept"] for r in summary.values())}


@dataclass
class Transitions:
    obs: np.ndarray
    next_obs: np.ndarray
    actions: np.ndarray
    """The actions executed (with the collection's noise, if any)."""
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    expert_actions: np.ndarray
    """What the expert chose in each state: the labels behaviour cloning fits (= ``actions``
    without action noise)."""

    def __len__(self) -> int:
        return len(self.actions)


def load_demos(path: Path | str, env: EnvConfig, rewards: bool = True) -> Transitions:
    """All transitions of a ``collect_demos`` folder, refused when collected for another env;
    with ``rewards=False`` (behaviour cloning: observations and actions only) the reward
    section may differ (the R_MP on and off arms of an ablation share one demo set)."""
    import h5py

    path = Path(path)
    meta = path / "demos.json"
    if not meta.is_file():
        raise ConfigurationError(f"{path} is not a demo folder (no demos.json); make one with `mpahrl collect-demos`")
    rec = _stored_env_record(json.loads(meta.read_text()))
    want = _env_record(env)
    diff = sorted(k for k in set(rec) | set(want) if rec.get(k) != want.get(k) and (rewards or k != "reward"))
    if diff:
        raise ConfigurationError(f"the demos in {path} were collected with another env: {', '.join(diff)} differ")
    parts: dict[str, list] = {k: [] for k in Transitions.__dataclass_fields__}
    for h5 in sorted(path.glob(f"layout*/{TRAJ}.h5")):
        lab = h5.parent / LABELS
        labels = np.load(lab) if lab.is_file() else None
        with h5py.File(h5, "r") as f:
            for key in sorted(f.keys(), key=lambda k: int(k.split("_")[-1])):
                g = f[key]
                obs = np.asarray(g["obs"], dtype=np.float32)
                parts["obs"].append(obs[:-1])
                parts["next_obs"].append(obs[1:])
                act = np.asarray(g["actions"], dtype=np.float32)
                parts["actions"].append(act)
                parts["expert_actions"].append(act if labels is None else np.asarray(labels[key], np.float32))
                parts["rewards"].append(np.asarray(g["rewards"], dtype=np.float32))
                parts["terminated"].append(np.asarray(g["terminated"], dtype=bool))
                parts["truncated"].append(np.asarray(g["truncated"], dtype=bool))
    if not parts["obs"]:
        raise ConfigurationError(f"no demonstrations under {path}: every episode failed, or none was collected")
    return Transitions(**{k: np.concatenate(v) for k, v in parts.items()})


def load_demo_sets(paths, env: EnvConfig, rewards: bool = True) -> Transitions:
    """The transitions of several ``collect_demos`` folders, concatenated (DAgger's
    aggregate: the expert's demos, then each round's relabelled learner episodes)."""
    sets = [load_demos(p, env, rewards) for p in paths]
    if not sets:
        raise ConfigurationError("no demo folders given")
    return Transitions(**{k: np.concatenate([getattr(t, k) for t in sets]) for k in Transitions.__dataclass_fields__})


def fit_obs_normalizer(vecnorm, demos: Transitions) -> None:
    """Start VecNormalize's observation statistics from the demos (BC trains on them)."""
    vecnorm.obs_rms.update(demos.obs.astype(np.float64))


def demo_tensors(model, demos: Transitions, vecnorm):
    """(observations, actions) of the demos as ``model``'s policy sees and acts them: observations
    normalized by ``vecnorm``'s current statistics, actions clipped to the bounds (SAC's actor:
    scaled to [-1, 1], just inside, where its squashed Gaussian has a density)."""
    import torch
    from stable_baselines3 import SAC

    obs = demos.obs if vecnorm is None else vecnorm.normalize_obs(demos.obs)
    lo, hi = model.action_space.low, model.action_space.high
    act = np.clip(demos.expert_actions, lo, hi)
    if isinstance(model, SAC):
        act = np.clip(2.0 * (act - lo) / (hi - lo) - 1.0, -0.999, 0.999)
    dev = model.device
    return torch.as_tensor(obs, dtype=torch.float32, device=dev), torch.as_tensor(act, dtype=torch.float32, device=dev)


def actor_parameters(model, fit_std: bool = True) -> list:
    """The parameters behaviour cloning fits: SAC's actor; PPO's policy without the value head
    (and without the log-std unless ``fit_std``)."""
    from stable_baselines3 import SAC

    if isinstance(model, SAC):
        return list(model.actor.parameters())
    return [p for n, p in model.policy.named_parameters() if "value" not in n and (fit_std or n != "log_std")]


def demo_nll(model, obs, act):
    """Mean negative log-likelihood of demo actions ``act`` at ``obs`` under the policy (a torch
    scalar with its graph): the one BC loss, before RL and beside it."""
    from stable_baselines3 import SAC

    if isinstance(model, SAC):
        mean, log_std, kw = model.actor.get_action_dist_params(obs)
        dist = model.actor.action_dist.proba_distribution(mean, log_std, **kw)
    else:
        dist = model.policy.get_distribution(obs)
    return -dist.log_prob(act).mean()


def bc_pretrain(
    model,
    demos: Transitions,
    vecnorm,
    epochs: int,
    lr: float,
    batch_size: int,
    seed: int = 0,
    log=None,
    fit_std: bool = True,
) -> list[float]:
    """Maximum-likelihood fit of ``model``'s policy (PPO's Gaussian or SAC's squashed Gaussian)
    to the demo actions (the expert's labels); returns the mean loss per epoch. ``fit_std``
    False (PPO): the log-std stays as it is, only the mean is fitted."""
    import torch

    o_t, a_t = demo_tensors(model, demos, vecnorm)
    opt = torch.optim.Adam(actor_parameters(model, fit_std), lr=lr)
    g = torch.Generator().manual_seed(seed)
    losses = []
    model.policy.set_training_mode(True)
    for epoch in range(epochs):
        perm = torch.randperm(len(o_t), generator=g)
        total, n = 0.0, 0
        for i in range(0, len(perm), batch_size):
            b = perm[i : i + batch_size]
            loss = demo_nll(model, o_t[b], a_t[b])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(b)
            n += len(b)
        losses.append(total / n)
        if log is not None:
            log(epoch, losses[-1])
    model.policy.set_training_mode(False)
    return losses


def value_warmup(model, rollouts: int, epochs: int = 10) -> list[float]:
    """PPO: fit the value function to the returns of ``rollouts`` rollouts of the current
    (cloned) policy before any policy update, so that the first advantages are not those of a
    random critic pulling the actor off the cloned behaviour. The actor is untouched; the step
    counter and episode buffers are reset, so the budget starts after the warm-up, and the
    observation statistics stay those of the demos. Returns the mean squared error per epoch."""
    import torch
    import torch.nn.functional as F

    norm = model.get_vec_normalize_env()
    frozen = norm is not None and norm.training
    if frozen:  # the cloned policy sees the observation statistics it was fitted with
        norm.training = False
    _, callback = model._setup_learn(rollouts * model.n_steps * model.n_envs, callback=None)
    params = [p for n, p in model.policy.named_parameters() if "value" in n]
    opt = torch.optim.Adam(params, lr=3e-4)
    losses = []
    for _ in range(rollouts):
        model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps)
        model.policy.set_training_mode(True)
        for _ in range(epochs):
            total, n = 0.0, 0
            for batch in model.rollout_buffer.get(model.batch_size):
                v = model.policy.predict_values(batch.observations).flatten()
                loss = F.mse_loss(v, batch.returns)
                opt.zero_grad()
                loss.backward()
                opt.step()
                total += loss.item() * len(v)
                n += len(v)
            losses.append(total / n)
        model.policy.set_training_mode(False)
    if frozen:
        norm.training = True
    model.num_timesteps = 0
    model._last_obs = None  # learn() resets the envs
    model.ep_info_buffer = model.ep_success_buffer = None
    return losses


def add_to_replay(model, demos: Transitions, vecnorm) -> int:
    """Every demo transition into SAC's replay buffer (raw observations: SB3 stores them
    unnormalized and normalizes at sampling through the VecNormalize env); returns the count."""
    buf = model.replay_buffer
    lo, hi = model.action_space.low, model.action_space.high
    for i in range(len(demos)):
        a = model.policy.scale_action(np.clip(demos.actions[i], lo, hi))  # SAC stores actions in [-1, 1]
        buf.add(
            demos.obs[i][None],
            demos.next_obs[i][None],
            a[None],
            np.array([demos.rewards[i]]),
            np.array([demos.terminated[i]]),
            [{"TimeLimit.truncated": bool(demos.truncated[i] and not demos.terminated[i])}],
        )
    return len(demos)
