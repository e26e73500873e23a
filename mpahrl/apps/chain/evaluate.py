"""``mpahrl evaluate``: whole tasks executed teleport-free, as the main measurement.

Each episode is one job (a spawned worker process each, ``workers``), written atomically to
``<out>/episodes/layoutNN_seedS.json`` as it finishes, so that a killed evaluation resumes
where it stopped (with the same config and code: ``<out>/config.json`` holds both);
``<out>/metrics.json`` and ``<out>/progressive.png`` are written from all the stored episodes
at the end (see mpahrl.apps.chain.metrics).

Policies (``policies``): comma-separated items, each ``expert``, ``TYPE=expert``,
``TYPE=PATH`` (a checkpoint or run folder of ``mpahrl train``) or ``PATH`` (its type read from
the run's config); a bare ``expert`` covers every type not named otherwise.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from mpahrl.apps.source_hash import source_hash
from mpahrl.errors import ConfigurationError
from mpahrl.tasks.schema import SUBTASK_TYPES

TASK_ENVS = {"set_table": "mpahrl/SetTable-v0", "tidy_house": "mpahrl/TidyHouse-v0"}
HANDOFFS = ("region", "point")


@dataclass(frozen=True)
class TaskEvalConfig:
    task: str = "set_table"
    """set_table | tidy_house."""
    layouts: tuple[int, ...] = (8, 9)
    """Embedded layouts to run on (8 and 9 are the held-out val layouts)."""
    episodes: int = 4
    """Episodes per layout (seeds ``seed`` .. ``seed + episodes - 1``)."""
    seed: int = 0
    policies: str = "expert"
    """See the module docstring."""
    handoff: str = "region"
    """Navigate's goal: G_r of the next subtask ("region") or one pose of it ("point")."""
    init: str = "standard"
    """The first Navigate's spawn set (standard | challenging)."""
    teleport: bool = False
    """HAB's protocol for comparison: Navigate is not run; the robot is put at a spawn of the
    next subtask (see SequentialTaskEnv)."""
    recovery: int = 0
    """Retries per subtask after a failure (0: none; see SequentialTaskEnv.retry)."""
    isolated: int = 0
    """Also run each subtask of the chain alone in its subtask env (standard spawns) for this
    many episodes per layout: the product of those success rates stands next to the chained
    rate (0: not measured)."""
    videos: int = 1
    """Episodes per layout (the first seeds) recorded as MP4s under ``<out>/videos``."""
    max_steps: int | None = None
    """Cap on an episode's control steps (default: the task's, every subtask's horizon summed)."""
    workers: int = 1
    """Parallel worker processes (one episode each at a time)."""
    out: str = "outputs/evaluate"
    env: dict = field(default_factory=dict)
    """More keyword arguments of the task env (``rules``, ``reward``, ``region_config``,
    ``region_dir``, ``spawn_dir``, ``n_spawns``, ...)."""

    def __post_init__(self) -> None:
        if self.task not in TASK_ENVS:
            raise ConfigurationError(f"unknown task {self.task!r}; choose one of {', '.join(TASK_ENVS)}")
        if self.handoff not in HANDOFFS:
            raise ConfigurationError(f"unknown hand-off {self.handoff!r}; choose one of {', '.join(HANDOFFS)}")
        if self.episodes < 1 or self.workers < 1:
            raise ConfigurationError("episodes and workers must be >= 1")
        parse_policies(self.policies)


@dataclass(frozen=True)
class EpisodeJob:
    cfg: TaskEvalConfig
    layout: int
    seed: int

    @property
    def name(self) -> str:
        return f"layout{self.layout:02d}_seed{self.seed}"

    @property
    def path(self) -> Path:
        return Path(self.cfg.out) / "episodes" / f"{self.name}.json"


def parse_policies(spec: str) -> dict[str, str]:
    """``{type: "expert" | checkpoint path}`` for every subtask type, from ``spec``."""
    out: dict[str, str] = {}
    default = None
    for item in (s.strip() for s in spec.split(",")):
        if not item:
            continue
        if item == "expert":
            default = "expert"
            continue
        typ, eq, what = item.partition("=")
        if eq:
            if typ not in SUBTASK_TYPES:
                raise ConfigurationError(
                    f"policies: unknown subtask type {typ!r} in {item!r}; types: {', '.join(SUBTASK_TYPES)}"
                )
            out[typ] = what
        else:
            out[_checkpoint_type(item)] = item
    for t in SUBTASK_TYPES:
        if t not in out:
            if default is None:
                raise ConfigurationError(
                    f"policies {spec!r} names no policy for {t}; add {t}=expert|PATH or a bare 'expert' for the rest"
                )
            out[t] = default
    for t, what in out.items():
        if what != "expert" and not Path(what).exists():
            raise ConfigurationError(f"policies: the {t} checkpoint {what!r} does not exist")
    return out


def _checkpoint_type(path: str) -> str:
    from mpahrl.apps.train import checkpoints as ckpt
    from mpahrl.apps.train.policy_eval import config_of

    if not Path(path).exists():
        raise ConfigurationError(f"policies: {path!r} is neither 'expert', TYPE=..., nor an existing checkpoint")
    env_id = config_of(ckpt.read_checkpoint(path)).env.env_id
    for t in SUBTASK_TYPES:
        if t in env_id.lower():
            return t
    raise ConfigurationError(f"policies: cannot tell the subtask type of {path!r} from its env id {env_id!r}")


ACTION_RULES = ("arm_control",)
"""Rules fields that change what a policy's action drives: they travel with a checkpoint."""


def env_rules(cfg: TaskEvalConfig) -> dict[str, dict]:
    """The task env's ``rules`` per subtask type: each checkpoint's action-defining fields
    (a Navigate trained with the arm stowed is run with it stowed), then ``--env``'s rules."""
    from mpahrl.apps.train import checkpoints as ckpt
    from mpahrl.apps.train.policy_eval import config_of

    out: dict[str, dict] = {}
    for typ, what in parse_policies(cfg.policies).items():
        if what != "expert":
            trained = dict(config_of(ckpt.read_checkpoint(what)).env.rules)
            out[typ] = {k: trained[k] for k in ACTION_RULES if k in trained}
    for typ, rules in (cfg.env.get("rules") or {}).items():
        out[typ] = {**out.get(typ, {}), **rules}
    return {t: r for t, r in out.items() if r}


def observe_reference(cfg: TaskEvalConfig) -> dict:
    """``{"observe_reference": True}`` when a checkpoint among the policies was trained with
    zeta in its observation (the env then gives it to every policy; the others drop it, see
    ``SB3Policy``), else {}; an ``--env`` that switches it off for such a policy is refused."""
    from mpahrl.apps.train import checkpoints as ckpt
    from mpahrl.apps.train.policy_eval import config_of

    needs = [
        what
        for what in parse_policies(cfg.policies).values()
        if what != "expert" and config_of(ckpt.read_checkpoint(what)).env.observe_reference
    ]
    if not needs:
        return {}
    if cfg.env.get("observe_reference") is False:
        raise ConfigurationError(
            f"--env observe_reference=false, but {needs[0]} was trained with zeta in its observation; "
            "leave observe_reference out"
        )
    return {"observe_reference": True}


def make_policies(env, spec: dict[str, str]) -> dict:
    from mpahrl.apps.chain.runner import expert_policies
    from mpahrl.apps.train import checkpoints as ckpt
    from mpahrl.apps.train.evaluation import SB3Policy

    experts = expert_policies(env)
    return {
        t: experts[t] if what == "expert" else SB3Policy.from_checkpoint(ckpt.read_checkpoint(what))
        for t, what in spec.items()
    }


VIDEO_SIZE = (640, 480)
"""Pixels of the recorded frames (the overview camera of the apartment)."""


def make_task_env(cfg: TaskEvalConfig, layout: int, render: bool = False):
    import gymnasium as gym

    import sims.envs  # noqa: F401  (registers the env ids)

    kw = dict(render_mode="rgb_array", human_render_camera_configs=dict(width=VIDEO_SIZE[0], height=VIDEO_SIZE[1]))
    cap = (1 + cfg.recovery) * gym.spec(TASK_ENVS[cfg.task]).max_episode_steps  # retries take steps too
    try:
        return gym.make(
            TASK_ENVS[cfg.task],
            layout=layout,
            num_envs=1,
            init=cfg.init,
            goal_mode=cfg.handoff,
            max_retries=cfg.recovery,
            teleport=cfg.teleport,
            max_episode_steps=cap,
            **(kw if render else {}),
            **{**cfg.env, **observe_reference(cfg), "rules": env_rules(cfg)},
        )
    except TypeError as e:
        if "keyword argument" not in str(e):
            raise
        # an unknown or repeated key in cfg.env: the message names it
        raise ConfigurationError(f"--env {sorted(cfg.env)}: {e}") from None


def run_episode_job(job: EpisodeJob) -> dict:
    """One episode, stored at ``job.path`` (atomically) with its top-down picture (and MP4
    for the first ``videos`` seeds); returns its record."""
    import torch

    from mpahrl.apps.chain.metrics import plot_episode
    from mpahrl.apps.chain.runner import VideoRecorder, run_task_episode
    from mpahrl.atomic_io import write_json
    from sims.scenes.layout import make_layout

    torch.set_num_threads(1)
    out = Path(job.cfg.out)
    video = VideoRecorder(out / "videos" / f"{job.name}.mp4") if job.seed - job.cfg.seed < job.cfg.videos else None
    env = make_task_env(job.cfg, job.layout, video is not None)
    try:
        policies = make_policies(env, parse_policies(job.cfg.policies))
        ep = run_task_episode(env, policies, job.seed, job.cfg.max_steps, on_step=video)
        if video is not None:
            video.close()
    finally:
        env.close()
    rec = ep.to_json()
    plot_episode(rec, make_layout(job.layout), out / "plots" / f"{job.name}.png")
    write_json(job.path, rec)  # last: a stored episode is a finished one
    return rec


@dataclass(frozen=True)
class IsolatedJob:
    """``cfg.isolated`` episodes of subtask ``index`` of the chain alone, in its subtask env."""

    cfg: TaskEvalConfig
    layout: int
    index: int

    @property
    def path(self) -> Path:
        return (
            Path(self.cfg.out) / "isolated" / f"n{self.cfg.isolated}" / f"layout{self.layout:02d}_{self.index:02d}.json"
        )


SUBTASK_ENV_KEYS = (
    "region_dir",
    "spawn_dir",
    "region_config",
    "n_spawns",
    "reward",
    "planner",
    "path_dir",
    "observe_reference",
)
"""Task env kwargs that the subtask envs take as they are (``rules`` is per type in the task env)."""


def run_isolated_job(job: IsolatedJob) -> dict:
    import gymnasium as gym
    import torch

    import sims.envs  # noqa: F401
    from mpahrl.atomic_io import write_json
    from sims.policies import run_episode
    from sims.scenes.task_gen import load_embedded_task

    torch.set_num_threads(1)
    chain = load_embedded_task(job.layout, job.cfg.task).subtasks
    typ = chain[job.index].type
    target = sum(s.type == typ for s in chain[: job.index])
    kw = {k: v for k, v in job.cfg.env.items() if k in SUBTASK_ENV_KEYS}
    kw.update(observe_reference(job.cfg))
    rules = env_rules(job.cfg)
    if typ in rules:
        kw["rules"] = rules[typ]
    if typ == "navigate":
        kw["goal_mode"] = job.cfg.handoff
    env = gym.make(
        f"mpahrl/{typ.capitalize()}Subtask-v0", layout=job.layout, task=job.cfg.task, target=target, num_envs=1, **kw
    )
    successes, no_path = [], 0
    try:
        policy = make_policies(env, parse_policies(job.cfg.policies))[typ]
        for k in range(job.cfg.isolated):
            try:
                successes.append(bool(run_episode(env, policy, job.cfg.seed + k).success_once))
            except RuntimeError:  # the policy cannot act (the expert without a reference path): a failure
                successes.append(False)
                no_path += 1
    finally:
        env.close()
    rec = {
        "layout": job.layout,
        "index": job.index,
        "type": typ,
        "episodes": len(successes),
        "success_once": float(np.mean(successes)),
        "no_reference_path": no_path,
    }
    write_json(job.path, rec)
    return rec


def evaluate_task(cfg: TaskEvalConfig, progress: bool = True) -> dict:
    """Run the missing episodes of ``cfg`` and return (and store) the metrics of all of them."""
    from mpahrl.apps.chain.metrics import compact, summarize, write_plots
    from mpahrl.apps.jobs import run_jobs
    from mpahrl.config_io import from_dict
    from mpahrl.atomic_io import write_json

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    stored = out / "config.json"
    code = source_hash()
    if stored.is_file():
        held = json.loads(stored.read_text())
        held_code = held.pop("source_hash", None)
        if _canonical(from_dict(TaskEvalConfig, held, "config")) != _canonical(cfg):
            raise ConfigurationError(
                f"{out} holds an evaluation with another config ({stored}); use another --out or delete it"
            )
        if held_code != code:
            raise ConfigurationError(
                f"{out} holds an evaluation made by other code (source hash {held_code}, now {code}): "
                "resuming would mix its episodes with this code's; use another --out or delete it"
            )
    write_json(stored, {**_jsonable(cfg), "source_hash": code})
    jobs = [EpisodeJob(cfg, L, cfg.seed + k) for L in cfg.layouts for k in range(cfg.episodes)]
    todo = [j for j in jobs if not j.path.is_file()]
    run_jobs(run_episode_job, todo, cfg.workers, f"evaluate {cfg.task}", progress, unit="episode")
    episodes = [json.loads(j.path.read_text()) for j in jobs]
    isolated = []
    if cfg.isolated:
        iso = [IsolatedJob(cfg, L, i) for L in cfg.layouts for i in range(episodes[0]["n_subtasks"])]
        run_jobs(
            run_isolated_job,
            [j for j in iso if not j.path.is_file()],
            cfg.workers,
            "isolated",
            progress,
            unit="subtask",
        )
        isolated = [json.loads(j.path.read_text()) for j in iso]
    metrics = summarize(episodes, isolated)
    metrics["config"] = _jsonable(cfg)
    write_json(out / "metrics.json", metrics)
    write_json(out / "episodes.json", [compact(e) for e in episodes])
    write_plots(episodes, metrics, out)
    return metrics


def _jsonable(cfg: TaskEvalConfig) -> dict:
    d = asdict(cfg)
    d["layouts"] = list(d["layouts"])
    return d


RESULT_NEUTRAL = ("workers", "videos", "isolated", "out")
"""Config fields that do not change an episode's result (a resumed evaluation may change them)."""


def _canonical(cfg: TaskEvalConfig) -> dict:
    """The config as its JSON file holds it (tuples as lists) without RESULT_NEUTRAL, for
    comparing a stored one."""
    return {k: v for k, v in json.loads(json.dumps(_jsonable(cfg))).items() if k not in RESULT_NEUTRAL}
