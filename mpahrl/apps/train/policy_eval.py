"""``mpahrl evaluate-policy``: a stored checkpoint on held-out spawns of the val layouts, with
optional MP4s of its first episodes (ManiSkill's RecordEpisode, rendered with lavapipe here)."""

from __future__ import annotations

from pathlib import Path

from mpahrl.apps.train import checkpoints as ckpt
from mpahrl.apps.train.config import load_train_config


def config_of(cp: ckpt.Checkpoint):
    """The training config stored with checkpoint ``cp``."""
    p = cp.path / ckpt.CONFIG
    if not p.is_file():
        raise ckpt.CheckpointError(f"checkpoint {cp.path} lacks its {ckpt.CONFIG}")
    return load_train_config(p)


def evaluate_checkpoint(
    path,
    episodes: int = 20,
    layouts=(8, 9),
    init: str | None = None,
    spawn_seed: int | None = None,
    video_dir: str | None = None,
    videos: int = 2,
    progress: bool = False,
) -> dict:
    """Success of the checkpoint at ``path`` (a checkpoint folder or a run folder) over
    ``episodes`` episodes per layout; the missing caches of those layouts are built."""
    from mpahrl.apps.train.evaluation import EvalEnvs, SB3Policy, evaluate

    cp = ckpt.read_checkpoint(path)
    cfg = config_of(cp)
    init = init or cfg.eval.init or cfg.env.init
    seed = cfg.eval.spawn_seed if spawn_seed is None else spawn_seed
    policy = SB3Policy.from_checkpoint(cp)
    envs = EvalEnvs(cfg.env, seed, init, build_caches=True)
    try:
        res = evaluate(policy, envs, list(layouts), episodes, progress=progress)
    finally:
        envs.close()
    out = {
        "checkpoint": str(cp.path),
        "step": cp.step,
        "env_id": cfg.env.env_id,
        "init": init,
        "layouts": list(layouts),
        **res.to_dict(),
    }
    if video_dir and videos > 0:
        out["videos"] = _record(policy, cfg, layouts[0], seed, init, Path(video_dir), videos)
    return out


def _record(policy, cfg, layout: int, spawn_seed: int, init: str, out: Path, n: int) -> list[str]:
    from mani_skill.utils.wrappers import RecordEpisode

    from mpahrl.apps.train.envs import make_subtask_env
    from mpahrl.robot.sapien_fetch import default_render_backend
    from sims.policies import run_episode

    env = make_subtask_env(
        cfg.env,
        layout,
        build_caches=True,
        spawn_seed=spawn_seed,
        init=init,
        render_mode="rgb_array",
        render_backend=default_render_backend(),
    )
    env = RecordEpisode(env, str(out), save_trajectory=False, save_video=True, video_fps=20, info_on_video=False)
    try:
        for seed in range(n):
            run_episode(env, policy, seed=seed)
    finally:
        env.close()
    return sorted(str(p) for p in out.glob("*.mp4"))
