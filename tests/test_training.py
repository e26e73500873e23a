"""mpahrl train / evaluate-policy: typed configs, the env factory, metrics, checkpoints that
survive a kill mid-write, resume with the same step counter, deterministic evaluation."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
import yaml

from mpahrl.apps.train.config import EnvConfig, TrainConfig, config_to_yaml, load_train_config, shipped_configs
from mpahrl.errors import ConfigurationError

TINY = {
    "algo": "ppo",
    "total_timesteps": 768,
    "n_envs": 2,
    "env": {
        "env_id": "mpahrl/PickSubtask-v0",
        "layouts": [0],
        "task": "tidy_house",
        "init": "challenging",
        "n_spawns": 4,
        "rules": {"horizon": 50},
        "region": {"res": 0.1, "n_yaw": 18},
    },
    "ppo": {"n_steps": 128, "batch_size": 64, "n_epochs": 2},
    "eval": {"every_steps": 512, "episodes": 1, "layouts": [0]},
    "checkpoint": {"every_steps": 256, "keep": 2},
}


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("train_cache")


def _tiny(cache_dir: Path, **over) -> dict:
    import copy

    d = copy.deepcopy(TINY)
    d["env"]["cache_dir"] = str(cache_dir)
    for k, v in over.items():
        d[k] = {**d[k], **v} if isinstance(v, dict) and isinstance(d.get(k), dict) else v
    return d


# --- configs ------------------------------------------------------------------------------------
def test_every_shipped_config_loads_and_round_trips():
    names = shipped_configs()
    for sub in ("pick", "place", "open", "close", "navigate"):
        assert f"{sub}_ppo" in names and f"{sub}_sac" in names
    for n in names:
        cfg = load_train_config(n)
        again = load_train_config(yaml.safe_load(config_to_yaml(cfg)))
        assert again == cfg, n


def test_unknown_keys_are_rejected_naming_the_key():
    with pytest.raises(ConfigurationError, match="ppo.n_stepz"):
        load_train_config("pick_ppo", ["ppo.n_stepz=10"])
    with pytest.raises(ConfigurationError, match="horizn"):
        load_train_config("pick_ppo", ["env.rules.horizn=10"])
    with pytest.raises(ConfigurationError, match="weigth"):
        load_train_config("pick_ppo", ["env.reward.weigth=2"])
    with pytest.raises(ConfigurationError, match="pick_ppo"):
        load_train_config("no_such_config")


def test_scalar_fields_take_their_type_or_fail_naming_the_key():
    """YAML 1.1 reads 1e-4 as a string: a float field takes it as the number, an int field a
    whole number written as a float; a value of another kind is refused naming the key."""
    cfg = load_train_config("open_ppo", ["ppo.learning_rate=1e-4", "total_timesteps=3e5", "ppo.clip_range=1"])
    assert cfg.ppo.learning_rate == 1e-4 and isinstance(cfg.ppo.learning_rate, float)
    assert cfg.total_timesteps == 300000 and isinstance(cfg.total_timesteps, int)
    assert isinstance(cfg.ppo.clip_range, float)
    for bad, key in (("ppo.n_steps=1.5", "ppo.n_steps"), ("normalize_obs=3", "normalize_obs"), ("seed=abc", "seed")):
        with pytest.raises(ConfigurationError, match=key):
            load_train_config("open_ppo", [bad])


def test_overrides_apply_and_bad_values_fail():
    cfg = load_train_config("open_ppo", ["seed=3", "ppo.n_steps=512", "env.reward.enabled=false", "env.layouts=[4]"])
    assert (cfg.seed, cfg.ppo.n_steps, cfg.env.reward["enabled"], cfg.env.layouts) == (3, 512, False, (4,))
    with pytest.raises(ConfigurationError, match="algo"):
        load_train_config("open_ppo", ["algo=a2c"])
    with pytest.raises(ConfigurationError, match="never be trained"):
        load_train_config("open_ppo", ["env.layouts=[0,1,2]"])
    with pytest.raises(ConfigurationError, match="not a subtask env"):
        TrainConfig(env=EnvConfig(env_id="PickCube-v1"))


def test_cli_errors_are_typed(tmp_path):
    from mpahrl.cli import main

    assert main(["train"]) == 2
    assert main(["train", "--config", "pick_ppo", "ppo.bad=1"]) == 2
    assert main(["train", "--resume", str(tmp_path)]) == 2
    assert main(["evaluate-policy", "--checkpoint", str(tmp_path)]) == 2


# --- metrics ------------------------------------------------------------------------------------
def test_episode_stats_report_success_once_and_at_end_per_env():
    from mpahrl.apps.train.envs import EpisodeStats

    st = EpisodeStats(2, "cpu")

    def info(success, fail=(False, False)):
        return {
            "success": torch.tensor(success),
            "fail": torch.tensor(fail),
            "reward_mp": torch.tensor([0.5, 0.0]),
            "cumulative_force": torch.tensor([1.0, 2.0]),
        }

    assert st.update(torch.tensor([1.0, 1.0]), torch.tensor([False, False]), info([True, False])) == [None, None]
    out = st.update(torch.tensor([1.0, 3.0]), torch.tensor([True, False]), info([False, False]))
    assert out[1] is None
    assert out[0]["success_once"] and not out[0]["success_at_end"]
    assert out[0]["ret"] == 2.0 and out[0]["length"] == 2 and out[0]["mp_share"] == pytest.approx(0.5)
    st.reset(torch.tensor([0]))
    out = st.update(torch.tensor([1.0, 1.0]), torch.tensor([True, True]), info([True, True]))
    assert out[0]["length"] == 1 and out[1]["length"] == 3 and out[1]["ret"] == 5.0
    assert out[0]["success_at_end"] and out[1]["success_once"]
    assert out[1]["flags"]["success"] == pytest.approx(1 / 3) and out[0]["flags"]["fail"] == 0.0


def test_batched_vec_env_autoresets_and_trains_ppo(cache_dir):
    """The gpu path's VecEnv adapter, run with one env on the cpu backend: partial auto-reset,
    terminal observations, per-episode metrics, and an SB3 PPO update on it."""
    from stable_baselines3 import PPO

    from mpahrl.apps.train.envs import EPISODE_KEY, BatchedVecEnv, make_subtask_env

    cfg = load_train_config(_tiny(cache_dir, env={"rules": {"horizon": 10}}))
    venv = BatchedVecEnv(make_subtask_env(cfg.env, 0, build_caches=True))
    try:
        venv.seed(5)
        obs = venv.reset()
        assert obs.shape == (1, venv.observation_space.shape[0])
        ends = []
        for t in range(25):
            obs, rew, done, infos = venv.step(np.zeros((1, venv.action_space.shape[0]), dtype=np.float32))
            if done[0]:
                ends.append(t)
                assert infos[0]["terminal_observation"].shape == obs.shape[1:]
                assert infos[0][EPISODE_KEY]["length"] == 10
        assert ends == [9, 19]
        model = PPO("MlpPolicy", venv, n_steps=32, batch_size=16, n_epochs=1, seed=0)
        model.learn(64)
        assert model.num_timesteps == 64
    finally:
        venv.close()


def test_workers_never_build_caches(tmp_path):
    from mpahrl.apps.train.envs import prepare_caches
    from mpahrl.errors import CacheMissingError

    cfg = load_train_config(_tiny(tmp_path / "empty", env={"build_caches": False}))
    # Pick's first map is a placement variant's: built by a building env, not by build-regions
    with pytest.raises(CacheMissingError, match=r"no region map at .*build them first.*cache_fingerprint\(\)") as e:
        prepare_caches(cfg)
    assert "build-regions" not in str(e.value)


def test_subproc_workers_get_their_own_seeds(cache_dir):
    from mpahrl.apps.train.envs import make_vec_env, prepare_caches

    cfg = load_train_config(_tiny(cache_dir))
    prepare_caches(cfg)
    venv = make_vec_env(cfg)
    try:
        venv.seed(0)
        obs = venv.reset()
        assert obs.shape[0] == 2 and not np.allclose(obs[0], obs[1])  # other spawn / arm noise per worker
    finally:
        venv.close()


# --- a run: kill mid-write, resume, finish --------------------------------------------------------
def _mpahrl(*args, env=None, timeout=600):
    return subprocess.run(
        [sys.executable, "-m", "mpahrl.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "OMP_NUM_THREADS": "1", **(env or {})},
    )


def test_a_run_killed_mid_checkpoint_resumes_and_finishes(cache_dir, tmp_path):
    from stable_baselines3 import PPO

    from mpahrl.apps.train import checkpoints as ckpt

    cfg_file = tmp_path / "tiny.yaml"
    cfg_file.write_text(json.dumps(_tiny(cache_dir, n_envs=1, vec_env="dummy")))  # JSON is YAML
    run = tmp_path / "run"
    # the second checkpoint write (best/ after the eval at step 512) is killed after model.zip
    # is written, before the folder is renamed into place
    p = _mpahrl("train", "--config", str(cfg_file), "--out", str(run), env={ckpt.KILL_ENV: "2"})
    assert p.returncode == -9, p.stderr[-2000:]
    assert [c.step for c in ckpt.periodic_checkpoints(run)] == [256]
    assert not (run / "best").exists()
    assert [x.name for x in run.iterdir() if x.name.startswith(ckpt.PARTIAL_PREFIX + "best")]
    assert not (run / "summary.json").exists()

    p = _mpahrl("train", "--config", str(cfg_file), "--out", str(run))
    assert p.returncode == 2 and "--resume" in p.stderr  # a run folder is never overwritten

    p = _mpahrl("train", "--resume", str(run))
    assert p.returncode == 0, p.stderr[-2000:]
    summary = json.loads(p.stdout.strip().splitlines()[-1])
    assert summary["steps"] == 768 and summary["resumed_from"] == 256
    cps = ckpt.periodic_checkpoints(run)
    assert [c.step for c in cps] == [512, 768]  # keep=2 (one worker: rollouts of 128 steps)
    for d in (run, run / "checkpoints"):
        assert not any(x.name.startswith(ckpt.PARTIAL_PREFIX) for x in d.iterdir())
    for c in cps:
        assert PPO.load(c.model).num_timesteps == c.step
        assert c.vecnormalize is not None and c.meta["caches"]["0/train"]["robot_hash"]
    evals = json.loads((run / "evals.json").read_text())
    assert [e["step"] for e in evals] == [512, 768]
    assert (run / "best" / "model.zip").is_file()
    assert list((run / "tb").glob("events.out.tfevents.*"))

    # a resumed run refuses caches that changed since its checkpoint (another episode distribution)
    meta = json.loads((cps[-1].path / "meta.json").read_text())
    meta["caches"]["0/train"]["spawn_hash"] = "0" * 16
    (cps[-1].path / "meta.json").write_text(json.dumps(meta))
    p = _mpahrl("train", "--resume", str(run))
    assert p.returncode == 2 and "spawn_hash" in p.stderr and "--allow-cache-change" in p.stderr

    # deterministic evaluation of a stored checkpoint, twice the same
    a = _mpahrl("evaluate-policy", "--checkpoint", str(cps[-1].path), "--episodes", "2", "--layouts", "0", "--json")
    vid = tmp_path / "videos"
    b = _mpahrl(
        "evaluate-policy",
        "--checkpoint",
        str(cps[-1].path),
        "--episodes",
        "2",
        "--layouts",
        "0",
        "--json",
        "--video",
        str(vid),
        "--videos",
        "1",
    )
    assert a.returncode == 0, a.stderr[-2000:]
    ra, rb = (json.loads(x.stdout.strip().splitlines()[-1]) for x in (a, b))
    assert ra["episodes"] == 2 and ra["step"] == 768
    assert 0.0 <= ra["conditions"]["grasped"] <= 1.0 and "robot_rest" in ra["conditions"]
    assert (ra["mean_return"], ra["success_once"]) == (rb["mean_return"], rb["success_once"])
    assert rb["videos"] == [str(vid / "0.mp4")] and (vid / "0.mp4").stat().st_size > 1000


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device: the gpu training path cannot run here")
def test_gpu_training_runs(cache_dir, tmp_path):
    from mpahrl.apps.train.run import train

    cfg = load_train_config(
        _tiny(cache_dir, n_envs=4, total_timesteps=1024, env={"sim_backend": "gpu"}, eval={"every_steps": 10**6})
    )
    summary = train(cfg, tmp_path / "gpu_run", progress=False)
    assert summary["steps"] >= 1024


# --- demonstrations ------------------------------------------------------------------------------
def _nav(cache_dir: Path, demo_path: Path | None = None, **over) -> dict:
    d = {
        "algo": "ppo",
        "total_timesteps": 256,
        "n_envs": 1,
        "vec_env": "dummy",
        "env": {
            "env_id": "mpahrl/NavigateSubtask-v0",
            "layouts": [0],
            "task": "set_table",
            "init": "standard",
            "n_spawns": 4,
            "rules": {"horizon": 120},
            "region": {"res": 0.1, "n_yaw": 18},
            "cache_dir": str(cache_dir),
        },
        "ppo": {"n_steps": 128, "batch_size": 64, "n_epochs": 1},
        "eval": {"every_steps": 10**6, "episodes": 1, "layouts": [0]},
        "demos": {"path": str(demo_path) if demo_path else None},
    }
    for k, v in over.items():
        d[k] = {**d[k], **v} if isinstance(v, dict) and isinstance(d.get(k), dict) else v
    return d


@pytest.fixture(scope="module")
def nav_demos(cache_dir, tmp_path_factory) -> Path:
    from mpahrl.apps.train.demos import collect_demos

    out = tmp_path_factory.mktemp("demos")
    res = collect_demos(load_train_config(_nav(cache_dir)), out, episodes=2)
    row = res["per_layout"]["0"]
    assert row["attempted"] == 2 and row["kept"] == res["kept"] >= 1 and row["success_once"] >= row["kept"]
    return out


def test_demos_are_maniskill_trajectories_and_resume(nav_demos, cache_dir):
    from mani_skill.trajectory.dataset import ManiSkillTrajectoryDataset

    from mpahrl.apps.train.demos import collect_demos, load_demos

    ds = ManiSkillTrajectoryDataset(str(nav_demos / "layout00" / "trajectory.h5"))
    assert ds.env_id == "mpahrl/NavigateSubtask-v0" and len(ds) > 0
    assert ds[0]["obs"].shape == (42,) and tuple(ds[0]["action"].shape) == (13,)
    from mpahrl.apps.train.config import with_discount

    cfg = load_train_config(_nav(cache_dir))
    demos = load_demos(nav_demos, with_discount(cfg).env)
    assert len(demos) == len(ds) and demos.truncated.sum() + demos.terminated.sum() >= 1
    # a complete layout is not collected again; another env section is refused
    assert (
        collect_demos(cfg, nav_demos, episodes=2)["kept"]
        == json.loads((nav_demos / "layout00" / "summary.json").read_text())["kept"]
    )
    other = load_train_config(_nav(cache_dir, env={"init": "challenging"}))
    with pytest.raises(ConfigurationError, match="init"):
        load_demos(nav_demos, other.env)
    base = with_discount(load_train_config(_nav(cache_dir, env={"reward": {"enabled": False}})))
    with pytest.raises(ConfigurationError, match="reward"):
        load_demos(nav_demos, base.env)  # SAC's replay needs the demos' rewards to be this env's
    assert len(load_demos(nav_demos, base.env, rewards=False)) == len(demos)  # BC: obs and actions only


def test_bc_fits_the_demo_actions_and_sac_gets_them_in_its_buffer(nav_demos, cache_dir, tmp_path):
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from mpahrl.apps.train.config import with_discount
    from mpahrl.apps.train.demos import add_to_replay, bc_pretrain, fit_obs_normalizer, load_demos, value_warmup
    from mpahrl.apps.train.envs import make_worker_env
    from mpahrl.apps.train.run import build_model, train

    cfg = with_discount(load_train_config(_nav(cache_dir, nav_demos)))
    demos = load_demos(nav_demos, cfg.env)
    venv = VecNormalize(DummyVecEnv([lambda: make_worker_env(cfg.env, 0, build_caches=False)]), norm_reward=False)
    try:
        fit_obs_normalizer(venv, demos)
        ppo = build_model(cfg, venv)
        obs = torch.as_tensor(venv.normalize_obs(demos.obs))
        act = torch.as_tensor(np.clip(demos.actions, -1, 1))
        with torch.no_grad():
            err0 = float(((ppo.policy.get_distribution(obs).distribution.mean - act) ** 2).mean())
        losses = bc_pretrain(ppo, demos, venv, epochs=40, lr=3e-3, batch_size=64)
        with torch.no_grad():
            err1 = float(((ppo.policy.get_distribution(obs).distribution.mean - act) ** 2).mean())
        assert losses[-1] < losses[0] and err1 < 0.5 * err0
        kept = build_model(cfg, venv)  # bc_fit_std False: the mean is fitted, the log-std kept
        std0 = kept.policy.log_std.detach().clone()
        bc_pretrain(kept, demos, venv, epochs=10, lr=3e-3, batch_size=64, fit_std=False)
        with torch.no_grad():
            err_kept = float(((kept.policy.get_distribution(obs).distribution.mean - act) ** 2).mean())
        assert torch.equal(kept.policy.log_std.detach(), std0) and err_kept < err0
        assert not torch.equal(ppo.policy.log_std.detach(), std0)  # the default fits it
        from mpahrl.apps.train.run import _learn_from_demos

        reset = with_discount(load_train_config(_nav(cache_dir, nav_demos, demos={"bc_epochs": 2, "rl_log_std": -2.3})))
        m = build_model(reset, venv)
        from stable_baselines3.common.logger import configure

        m.set_logger(configure(str(tmp_path / "log"), ["csv"]))
        _learn_from_demos(reset, m, venv)  # BC fits the std, then RL's exploration is set
        assert torch.allclose(m.policy.log_std.detach(), torch.tensor(-2.3))
        with pytest.raises(ConfigurationError, match="rl_log_std"):
            load_train_config(_nav(cache_dir, nav_demos, algo="sac", demos={"rl_log_std": -2.3}))
        # value warm-up: the critic is fitted to the cloned policy's returns, the actor kept
        actor = {n: p.detach().clone() for n, p in ppo.policy.named_parameters() if "value" not in n}
        mean0 = venv.obs_rms.mean.copy()
        mse = value_warmup(ppo, rollouts=1, epochs=6)
        assert mse[-1] < mse[0] and ppo.num_timesteps == 0
        assert np.array_equal(venv.obs_rms.mean, mean0) and venv.training  # statistics kept, then unfrozen
        assert all(torch.equal(p.detach(), actor[n]) for n, p in ppo.policy.named_parameters() if n in actor)
        grouped = with_discount(load_train_config(_nav(cache_dir, ppo={"log_std_init_groups": {"arm": -2.5}})))
        ls = build_model(grouped, venv).policy.log_std.detach()
        assert torch.allclose(ls[0:7], torch.tensor(-2.5)) and torch.allclose(ls[7:], torch.tensor(-0.5))
        sac_cfg = with_discount(load_train_config(_nav(cache_dir, nav_demos, algo="sac")))
        sac = build_model(sac_cfg, venv)
        assert add_to_replay(sac, demos, venv) == len(demos) == sac.replay_buffer.size()
        assert np.abs(sac.replay_buffer.actions[: len(demos)]).max() <= 1.0
    finally:
        venv.close()
    # algo bc: a run of BC alone ends in a checkpoint at step 0 that evaluates
    summary = train(
        load_train_config(_nav(cache_dir, nav_demos, algo="bc", demos={"bc_epochs": 5})),
        tmp_path / "bc",
        progress=False,
    )
    assert summary["steps"] == 0 and (tmp_path / "bc" / "best" / "model.zip").is_file()
    # PPO from BC with the critic warmed up: the budget counts only the steps after the warm-up
    warm = load_train_config(_nav(cache_dir, nav_demos, demos={"bc_epochs": 3, "value_warmup_rollouts": 1}))
    assert train(warm, tmp_path / "warm", progress=False)["steps"] == warm.total_timesteps


def test_the_demo_regularizer_pulls_the_mean_back_to_the_demos_and_decays(nav_demos, cache_dir, tmp_path):
    """demos.reg_steps: after each PPO update (not before the first) the actor's mean takes
    steps on the demos' NLL at a learning rate that decays per update; the log-std and the
    value head are PPO's alone; the option needs PPO with demos."""
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from mpahrl.apps.train.config import with_discount
    from mpahrl.apps.train.demo_regularizer import DemoRegularizer
    from mpahrl.apps.train.demos import demo_nll, demo_tensors, fit_obs_normalizer, load_demos
    from mpahrl.apps.train.envs import make_worker_env
    from mpahrl.apps.train.run import build_model

    cfg = with_discount(load_train_config(_nav(cache_dir, nav_demos, demos={"reg_steps": 20, "reg_lr": 3e-3})))
    demos = load_demos(nav_demos, cfg.env, rewards=False)
    venv = VecNormalize(DummyVecEnv([lambda: make_worker_env(cfg.env, 0, build_caches=False)]), norm_reward=False)
    try:
        fit_obs_normalizer(venv, demos)
        ppo = build_model(cfg, venv)
        ppo.set_logger(configure(str(tmp_path / "log"), ["csv"]))
        reg = DemoRegularizer(demos, venv, cfg.demos.reg_steps, cfg.demos.reg_lr, 0.5, 64, 0)
        reg.init_callback(ppo)
        reg.on_training_start({}, {})
        obs, act = demo_tensors(ppo, demos, venv)
        kept = {n: p.detach().clone() for n, p in ppo.policy.named_parameters() if "value" in n or n == "log_std"}

        def nll():
            with torch.no_grad():
                return float(demo_nll(ppo, obs, act))

        before = nll()
        reg.on_rollout_start()  # the first rollout: no update yet, nothing to pull back
        assert nll() == before and reg.history == []
        per = ppo.n_steps * ppo.n_envs
        for k in (1, 2, 3):
            ppo.num_timesteps = k * per
            reg.on_rollout_start()
        assert [h[0] for h in reg.history] == [1, 2, 3]
        assert [h[1] for h in reg.history] == pytest.approx([3e-3, 1.5e-3, 7.5e-4])
        assert nll() < before - 0.1
        assert all(torch.equal(p.detach(), kept[n]) for n, p in ppo.policy.named_parameters() if n in kept)
    finally:
        venv.close()
    with pytest.raises(ConfigurationError, match="reg_steps"):
        load_train_config(_nav(cache_dir, None, demos={"reg_steps": 5}))
    with pytest.raises(ConfigurationError, match="reg_steps"):
        load_train_config(_nav(cache_dir, nav_demos, algo="sac", demos={"reg_steps": 5}))


def test_dagger_relabels_the_clones_states_aggregates_the_rounds_and_resumes(nav_demos, cache_dir, tmp_path):
    """Round 1 runs round 0's clone with the expert in the loop: its folder holds the expert's
    labels for the executed (partly the learner's) actions, BC is fitted on both rounds'
    data; a finished run is not redone, a fit killed before its summary is redone, and
    another plan in the same folder is refused."""
    from mpahrl.apps.train.config import with_discount
    from mpahrl.apps.train.dagger import dagger
    from mpahrl.apps.train.demos import load_demo_sets, load_demos

    cfg = load_train_config(_nav(cache_dir, demos={"bc_epochs": 2}))
    out = tmp_path / "dagger"
    res = dagger(cfg, out, rounds=1, episodes=1, beta=0.5, first_demos=nav_demos)
    r0, r1 = res["rounds"]
    assert r0["beta"] is None and r1["beta"] == 0.5 and r1["episodes"] == 1 and r1["learner_steps"] > 0
    env = with_discount(cfg).env
    got = load_demos(out / "round_01" / "demos", env)
    assert len(got) > 0 and not np.array_equal(got.actions, got.expert_actions)  # the learner acted
    fit = load_train_config(out / "round_01" / "bc" / "config.yaml")
    assert fit.algo == "bc" and fit.demos.folders == (str(nav_demos), str(out / "round_01" / "demos"))
    assert len(load_demo_sets(fit.demos.folders, env)) == len(load_demos(nav_demos, env)) + len(got)
    (out / "round_01" / "bc" / "summary.json").unlink()  # as if killed after the fit's config
    stamp = (out / "round_01" / "demos" / "layout00" / "trajectory.h5").stat().st_mtime_ns
    again = dagger(cfg, out, rounds=1, episodes=1, beta=0.5, first_demos=nav_demos)
    assert (out / "round_01" / "bc" / "summary.json").is_file() and len(again["rounds"]) == 2
    assert (out / "round_01" / "demos" / "layout00" / "trajectory.h5").stat().st_mtime_ns == stamp
    with pytest.raises(ConfigurationError, match="beta"):
        dagger(cfg, out, rounds=1, episodes=1, beta=0.25, first_demos=nav_demos)


# --- ablation grid -------------------------------------------------------------------------------
def test_ablate_runs_cells_in_parallel_resumes_cell_by_cell_and_summarises(cache_dir, tmp_path):
    """(The Ray path of the shared job driver is tested with the region builds.)"""
    from mpahrl.apps.train.ablate import AblateConfig, ablate, cells

    base = tmp_path / "base.yaml"
    base.write_text(
        json.dumps(
            _tiny(
                cache_dir,
                n_envs=1,
                vec_env="dummy",
                total_timesteps=256,
                eval={"every_steps": 128, "episodes": 1},
                checkpoint={"every_steps": 128},
            )
        )
    )
    cfg = AblateConfig(
        name="tiny",
        base=str(base),
        arms={"mp": ["env.reward.enabled=true"], "base": ["env.reward.enabled=false"]},
        seeds=(0,),
        runs_dir=str(tmp_path / "runs"),
        results_dir=str(tmp_path / "results"),
    )
    res = ablate(cfg, jobs=2, progress=False, command="mpahrl ablate --config x")
    out = tmp_path / "results" / "tiny"
    for f in ("summary.json", "curves.png", "table.md", "command.txt"):
        assert (out / f).is_file(), f
    g = res["groups"]["challenging/scratch"]
    assert set(g) == {"mp", "base"} and g["mp"]["steps"] == [128, 256]
    assert "| challenging/scratch | base | 1 |" in (out / "table.md").read_text()
    mp_run, base_run = (Path(c.run) for c in cells(cfg))
    assert load_train_config(mp_run / "config.yaml").env.reward["enabled"] is True
    assert load_train_config(base_run / "config.yaml").env.reward["enabled"] is False
    # a lost cell is redone alone; a finished one is not touched
    (mp_run / "summary.json").unlink()
    base_log = base_run.parent / f"{base_run.name}.log"
    before = base_log.stat().st_size
    ablate(cfg, jobs=1, progress=False)
    assert (mp_run / "summary.json").is_file() and base_log.stat().st_size == before


def test_ablate_orders_cells_so_a_stopped_grid_holds_whole_arm_pairs():
    from mpahrl.apps.train.ablate import AblateConfig, cells

    cfg = AblateConfig(warm_starts={"scratch": [], "bc": ["demos.path=d"]}, seeds=(0, 1))
    names = [Path(c.run).name for c in cells(cfg)]
    assert names[:4] == [
        "mp-challenging-scratch-s0",
        "base-challenging-scratch-s0",
        "mp-challenging-bc-s0",
        "base-challenging-bc-s0",
    ]
    assert len(names) == len(set(names)) == 8 and names[-1] == "base-challenging-bc-s1"
    assert all("seed=1" in c.overrides for c in cells(cfg)[4:])


def test_ablate_summarises_a_grid_part_way(tmp_path):
    """A grid stopped part-way (a warm start with no evaluation yet) is summarised from the
    cells that have run, without warnings, the empty group drawn as such."""
    import warnings

    from mpahrl.apps.train.ablate import AblateConfig, cells, summarize

    cfg = AblateConfig(
        name="part",
        warm_starts={"scratch": [], "bc": ["demos.path=d"]},
        seeds=(0,),
        runs_dir=str(tmp_path / "runs"),
        results_dir=str(tmp_path / "results"),
    )
    for c in cells(cfg):
        if c.warm == "scratch":
            Path(c.run).mkdir(parents=True)
            rows = [{"step": s, "success_once": v, "success_at_end": v} for s, v in ((25, 0.0), (50, 0.5))]
            (Path(c.run) / "evals.json").write_text(json.dumps(rows))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = summarize(cfg)
    assert res["groups"]["challenging/bc"] == {} and res["groups"]["challenging/scratch"]["mp"]["steps_to_50"] == 50
    table = (tmp_path / "results" / "part" / "table.md").read_text()
    assert "| challenging/scratch | base | 1 |" in table and "challenging/bc" not in table


def test_a_damaged_cache_file_is_reported_and_rebuilt(cache_dir, tmp_path):
    """A region map or spawn set cut short (a killed copy, a full disk) is a typed error naming
    the build command where building is not allowed, and is rebuilt where it is."""
    import shutil

    from mpahrl.apps.train.envs import prepare_caches
    from mpahrl.errors import CacheMissingError

    prepare_caches(load_train_config(_tiny(cache_dir)))
    mine = tmp_path / "cache"
    shutil.copytree(cache_dir, mine)
    files = [p for p in mine.rglob("*.npz") if "layout00" in str(p) and "tidy_house" in str(p)]
    assert any("region_maps" in str(p) for p in files) and any("spawns" in str(p) for p in files)
    for p in files:
        p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    strict = load_train_config(_tiny(mine, env={"build_caches": False}))
    with pytest.raises(CacheMissingError, match="not a readable"):
        prepare_caches(strict)
    prepare_caches(load_train_config(_tiny(mine)))  # rebuilt
    from sims.envs.subtask_env import DEFAULT_PLACEMENT_VARIANTS

    # a Pick: 4 spawns at each of its object placements
    assert prepare_caches(strict)["0/train"]["n_spawns"] == 4 * DEFAULT_PLACEMENT_VARIANTS


class _Fixed:
    def __init__(self, v: float):
        self.v, self.resets = v, 0

    def reset(self, env):
        self.resets += 1

    def act(self, obs, env):
        return torch.full((13,), self.v)


class _BoxEnv:
    action_space = gym.spaces.Box(-1.0, 1.0, (13,))


def test_noisy_expert_executes_noise_and_keeps_the_clean_labels():
    """RelabelledActions without a learner (DART) executes the expert's action plus noise of
    the asked std (clipped to the action space) and records the clean action as the label."""
    import torch

    from sims.policies.base import RelabelledActions

    p = RelabelledActions(_Fixed(0.2), 0.1, seed=0)
    p.reset(_BoxEnv())
    acts = torch.stack([p.act(None, _BoxEnv()) for _ in range(400)])
    assert len(p.labels) == 400 and all(torch.equal(a, torch.full((13,), 0.2)) for a in p.labels)
    assert abs(float((acts - 0.2).std()) - 0.1) < 0.01 and abs(float((acts - 0.2).mean())) < 0.01
    assert float(acts.max()) <= 1.0 and float(acts.min()) >= -1.0


def test_dagger_mixture_executes_the_learner_at_rate_one_minus_beta_and_labels_with_the_expert():
    """With a learner, each step runs the learner's action with probability 1 - beta (no
    noise: exactly its action), the expert's otherwise, and every label is the expert's; both
    policies see every reset; beta outside [0, 1] is refused."""
    import torch

    from sims.policies.base import RelabelledActions

    expert, learner = _Fixed(0.5), _Fixed(-0.5)
    p = RelabelledActions(expert, learner=learner, beta=0.25, seed=3)
    p.reset(_BoxEnv())
    acts = torch.stack([p.act(None, _BoxEnv()) for _ in range(2000)])
    ran_learner = acts[:, 0] == -0.5
    assert torch.all(ran_learner | (acts[:, 0] == 0.5))
    assert abs(float(ran_learner.float().mean()) - 0.75) < 0.03 and p.learner_steps == int(ran_learner.sum())
    assert all(torch.equal(a, torch.full((13,), 0.5)) for a in p.labels)
    assert expert.resets == learner.resets == 1
    only_learner = RelabelledActions(_Fixed(0.5), learner=_Fixed(-0.5), beta=0.0)
    assert float(only_learner.act(None, _BoxEnv())[0]) == -0.5
    with pytest.raises(ValueError, match="beta"):
        RelabelledActions(expert, learner=learner, beta=1.5)


def test_demo_labels_beside_the_trajectories_are_what_bc_fits(nav_demos, cache_dir, tmp_path):
    """A demo folder with expert_actions.npz (noisy collection) gives BC those labels and keeps
    the executed actions for the replay buffer."""
    import shutil

    import h5py

    from mpahrl.apps.train.config import with_discount
    from mpahrl.apps.train.demos import LABELS, load_demos

    d = tmp_path / "noisy"
    shutil.copytree(nav_demos, d)
    with h5py.File(d / "layout00" / "trajectory.h5", "r") as f:
        labels = {k: np.asarray(f[k]["actions"]) * 0.5 for k in f.keys()}
    np.savez(d / "layout00" / LABELS, **labels)
    env = with_discount(load_train_config(_nav(cache_dir))).env
    plain, noisy = load_demos(nav_demos, env), load_demos(d, env)
    np.testing.assert_array_equal(plain.expert_actions, plain.actions)
    np.testing.assert_array_equal(noisy.actions, plain.actions)
    np.testing.assert_allclose(noisy.expert_actions, plain.actions * 0.5)
