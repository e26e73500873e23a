"""The schema of ``mpahrl train --config FILE``: one frozen dataclass per section, loaded from
YAML with dotted overrides (``ppo.n_steps=512``); an unknown key is an error naming it.

The shipped files (``mpahrl/apps/train/configs/<subtask>_<algo>.yaml``) start from MS-HAB's
hyperparameters (../shared/reference/mshab_spec.md section 8) with the changes a 2-core CPU
needs, each said next to its field in the file. The resolved config is written to the run
folder as ``config.yaml`` and is what ``--resume`` reads back.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mpahrl.config_io import load_config, to_dict
from mpahrl.errors import ConfigurationError

ALGOS = ("ppo", "sac", "bc")
CONFIG_DIR = Path(__file__).resolve().parent / "configs"
SUBTASK_IDS = {
    "pick": "mpahrl/PickSubtask-v0",
    "place": "mpahrl/PlaceSubtask-v0",
    "open": "mpahrl/OpenSubtask-v0",
    "close": "mpahrl/CloseSubtask-v0",
    "navigate": "mpahrl/NavigateSubtask-v0",
}


@dataclass(frozen=True)
class EnvConfig:
    """Which subtask env is trained, and its keyword arguments (see sims/envs/subtask_env.py)."""

    env_id: str = "mpahrl/PickSubtask-v0"
    layouts: tuple[int, ...] = (0,)
    """Training layouts; worker i runs layouts[i % len(layouts)] (a worker keeps its scene)."""
    task: str = "set_table"
    target: int = 0
    init: str = "challenging"
    reward_mode: str = "normalized_dense"
    goal_mode: str | None = None
    """Navigate only: "region" (default of the env) or "point"."""
    rules: dict[str, Any] = field(default_factory=dict)
    """Fields of the subtask's rules config (horizon, termination, force_limit, ...)."""
    reward: dict[str, Any] = field(default_factory=dict)
    """Fields of MPRewardConfig (enabled, weight, normalization, q_star, ...)."""
    observe_reference: bool = False
    """Add zeta's timed configuration, now and half a second ahead, relative to the robot's to
    the observation (+22 dims; the env's ``observe_reference``). Both arms of an ablation may
    observe it: only R_MP is the reward."""
    n_spawns: int = 64
    spawn_seed: int = 0
    region: dict[str, Any] = field(default_factory=dict)
    """Fields of RegionBuildConfig used when the region maps are built (default: the shipped one)."""
    cache_dir: str = "outputs"
    """Region maps go to <cache_dir>/region_maps, spawn sets to <cache_dir>/spawns."""
    build_caches: bool = True
    """Build missing maps and spawn sets in the main process before the workers start; with
    False a missing cache stops the run naming the command that builds it."""
    sim_backend: str = "cpu"
    """"cpu": one env per worker process; "gpu": one batched env of ``n_envs`` sub-scenes."""

    @property
    def subtask_type(self) -> str:
        for k, v in SUBTASK_IDS.items():
            if v == self.env_id:
                return k
        raise ConfigurationError(f"env.env_id {self.env_id!r} is not a subtask env; choose one of {_ids()}")


@dataclass(frozen=True)
class PPOConfig:
    """Stable-Baselines3 PPO arguments (https://stable-baselines3.readthedocs.io, PPO)."""

    learning_rate: float = 3e-4
    n_steps: int = 1024
    """Steps per worker per rollout (MS-HAB: 100 over 189 envs; 2 workers here need longer rollouts)."""
    batch_size: int = 256
    n_epochs: int = 8
    gamma: float = 0.99
    gae_lambda: float = 0.9
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    target_kl: float | None = 0.2
    net_arch: tuple[int, ...] = (256, 256)
    log_std_init: float = -0.5
    log_std_init_groups: dict[str, float] = field(default_factory=dict)
    """Per action group (arm, gripper, body, base of fetch_spec.ACTION_LAYOUT): a log-std
    that replaces ``log_std_init`` for its dims (an exploration prior; the std stays learned)."""
    ortho_init: bool = True


@dataclass(frozen=True)
class SACConfig:
    """Stable-Baselines3 SAC arguments (https://stable-baselines3.readthedocs.io, SAC)."""

    learning_rate: float = 3e-4
    buffer_size: int = 1_000_000
    learning_starts: int = 5000
    batch_size: int = 512
    tau: float = 0.005
    gamma: float = 0.99
    train_freq: int = 1
    gradient_steps: int = 1
    ent_coef: str = "auto_0.1"
    """"auto_<init>": learned temperature starting at <init> (MS-HAB: 0.1)."""
    net_arch: tuple[int, ...] = (256, 256, 256)
    save_replay_buffer: bool = False
    """Store the replay buffer with each checkpoint (large: obs x buffer_size x 8 bytes)."""


@dataclass(frozen=True)
class EvalConfig:
    """Held-out evaluation during training: other spawns (``spawn_seed``) on the val layouts."""

    every_steps: int = 25_000
    episodes: int = 10
    """Episodes per layout (deterministic actions, seeds 0..episodes-1)."""
    layouts: tuple[int, ...] = (8, 9)
    spawn_seed: int = 1
    init: str | None = None
    """Default: the training init."""
    at_start: bool = False
    """Also evaluate before the first step (e.g. the BC policy a warm-started run starts from)."""


@dataclass(frozen=True)
class CheckpointConfig:
    every_steps: int = 25_000
    keep: int = 3
    """Periodic checkpoints kept (the best-by-eval one is kept apart)."""


@dataclass(frozen=True)
class DemoConfig:
    """Learning from the scripted expert's demonstrations (``mpahrl collect-demos``)."""

    path: str | None = None
    """A collect-demos folder; None: no demonstrations."""
    extra_paths: tuple[str, ...] = ()
    """Further collect-demos folders learned from together with ``path`` (DAgger's rounds)."""
    bc_epochs: int = 0
    """Behaviour-cloning epochs of the actor before RL (PPO started from the BC policy; SAC's
    actor likewise); algo "bc" trains only this (and needs > 0)."""
    bc_lr: float = 1e-3
    bc_batch_size: int = 256
    bc_fit_std: bool = True
    """PPO: behaviour cloning fits the Gaussian's log-std too (it collapses onto near-deterministic
    demos); False keeps ``ppo.log_std_init``, so RL starts from the cloned mean with its own
    exploration (the fit is then a weighted least squares on the mean). SAC fits both."""
    rl_log_std: float | None = None
    """PPO after BC: every action's log-std is set to this before RL (None: as BC left it).
    A std fitted to near-deterministic demos makes each PPO step a large change of the policy;
    the DART noise of the demos (-2.3, std 0.1) is exploration the expert still succeeds under."""
    value_warmup_rollouts: int = 0
    """PPO after BC: rollouts of the cloned policy whose returns the value function is fitted to
    before the first policy update (0: none); their env steps do not count in the budget."""
    replay: bool = True
    """SAC: the demo transitions go into the replay buffer before learning."""
    reg_steps: int = 0
    """PPO: minibatch steps of the actor's mean on the demos' negative log-likelihood after every
    policy update, DAPG's demo term alternated with PPO's (``demo_regularizer``); 0: off."""
    reg_lr: float = 1e-4
    """Learning rate of those steps after the first update, ``reg_decay`` times itself after
    each further one (0.97: a tenth after ~75 updates, 150 k steps with 2 x 1024 a rollout)."""
    reg_decay: float = 0.97

    @property
    def folders(self) -> tuple[str, ...]:
        return () if self.path is None else (self.path, *self.extra_paths)


@dataclass(frozen=True)
class TrainConfig:
    """A training run: algorithm, budget, workers, env and the algorithm's arguments."""

    algo: str = "ppo"
    total_timesteps: int = 1_000_000
    seed: int = 0
    n_envs: int = 2
    """Worker processes on cpu (one env each), or sub-scenes of the batched gpu env."""
    vec_env: str = "subproc"
    """cpu only: "subproc" (one process per env) or "dummy" (all in this process)."""
    device: str = "cpu"
    """Torch device of the policy networks ("cpu", "cuda", "auto")."""
    torch_threads: int = 1
    normalize_obs: bool = True
    """VecNormalize observation statistics (saved with every checkpoint)."""
    env: EnvConfig = field(default_factory=EnvConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    sac: SACConfig = field(default_factory=SACConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    demos: DemoConfig = field(default_factory=DemoConfig)

    def __post_init__(self):
        if self.algo not in ALGOS:
            raise ConfigurationError(f"algo {self.algo!r} is unknown; choose one of {', '.join(ALGOS)}")
        if self.vec_env not in ("subproc", "dummy"):
            raise ConfigurationError(f"vec_env {self.vec_env!r} is unknown; choose subproc or dummy")
        if self.env.sim_backend not in ("cpu", "gpu"):
            raise ConfigurationError(f"env.sim_backend {self.env.sim_backend!r} is unknown; choose cpu or gpu")
        for name in ("total_timesteps", "n_envs", "torch_threads"):
            if int(getattr(self, name)) < 1:
                raise ConfigurationError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if self.checkpoint.every_steps < 1 or self.eval.every_steps < 1:
            raise ConfigurationError("checkpoint.every_steps and eval.every_steps must be >= 1")
        if not self.env.layouts:
            raise ConfigurationError("env.layouts must name at least one layout")
        if self.env.sim_backend == "cpu" and len(self.env.layouts) > self.n_envs:
            raise ConfigurationError(
                f"env.layouts names {len(self.env.layouts)} layouts but n_envs={self.n_envs}: each worker keeps one "
                "scene, so the extra layouts would never be trained; raise n_envs or drop layouts"
            )
        self.env.subtask_type  # noqa: B018  (validates env_id)
        unknown = sorted(set(self.ppo.log_std_init_groups) - {"arm", "gripper", "body", "base"})
        if unknown:
            raise ConfigurationError(
                f"ppo.log_std_init_groups: unknown action group {unknown[0]!r}; the groups are arm, gripper, body, base"
            )
        if self.demos.rl_log_std is not None and self.model_algo != "ppo":
            raise ConfigurationError("demos.rl_log_std sets PPO's log-std after BC; SAC learns its own (leave it out)")
        if self.demos.extra_paths and self.demos.path is None:
            raise ConfigurationError("demos.extra_paths needs demos.path (the first demo folder)")
        if self.demos.reg_steps < 0:
            raise ConfigurationError(f"demos.reg_steps must be >= 0, got {self.demos.reg_steps}")
        if self.demos.reg_steps > 0 and (self.algo != "ppo" or self.demos.path is None):
            raise ConfigurationError(
                "demos.reg_steps keeps the demos in PPO's updates: it needs algo ppo and demos.path "
                "(SAC keeps them in its replay buffer: demos.replay)"
            )
        if self.demos.reg_steps > 0 and not (self.demos.reg_lr > 0 and 0 < self.demos.reg_decay <= 1):
            raise ConfigurationError(
                f"demos.reg_lr must be > 0 and demos.reg_decay in (0, 1], got {self.demos.reg_lr}, {self.demos.reg_decay}"
            )
        if self.demos.value_warmup_rollouts < 0:
            raise ConfigurationError(
                f"demos.value_warmup_rollouts must be >= 0, got {self.demos.value_warmup_rollouts}"
            )
        if self.algo == "bc" and (self.demos.path is None or self.demos.bc_epochs < 1):
            raise ConfigurationError("algo bc needs demos.path (mpahrl collect-demos) and demos.bc_epochs >= 1")

    @property
    def gamma(self) -> float:
        return self.sac.gamma if self.algo == "sac" else self.ppo.gamma

    @property
    def model_algo(self) -> str:
        """The SB3 class of the policy: BC trains PPO's actor-critic network (so PPO can start from it)."""
        return "sac" if self.algo == "sac" else "ppo"


def _ids() -> str:
    return ", ".join(SUBTASK_IDS.values())


def shipped_configs() -> list[str]:
    """Names of the YAML files shipped with the package (``pick_ppo``, ...)."""
    return sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))


def resolve_config_path(name: str | Path) -> Path:
    """A file path, or the name of a shipped config (``pick_ppo`` or ``pick_ppo.yaml``)."""
    p = Path(name)
    if p.is_file():
        return p
    shipped = CONFIG_DIR / (p.name if p.suffix else f"{p.name}.yaml")
    if shipped.is_file() and p.parent == Path("."):
        return shipped
    raise ConfigurationError(
        f"no config file {str(name)!r}; give a YAML path or one of: {', '.join(shipped_configs())}"
    )


def load_train_config(source: str | Path | dict | None, overrides=()) -> TrainConfig:
    """The config of a YAML file (or shipped name) or mapping, with dotted ``overrides``; the
    env's rules / reward / region mappings are checked against their dataclasses here, so a
    typo stops the run before any worker starts."""
    if isinstance(source, (str, Path)):
        source = resolve_config_path(source)
    cfg = load_config(TrainConfig, source, overrides)
    check_env_sections(cfg.env)
    return cfg


def check_env_sections(env: EnvConfig) -> None:
    from mpahrl.config_io import from_dict
    from mpahrl.region_goal.builder import RegionBuildConfig
    from mpahrl.reward.mp_reward import MPRewardConfig
    from sims.envs.subtasks import RULES

    from_dict(RULES[env.subtask_type].Config, dict(env.rules), "env.rules")
    from_dict(MPRewardConfig, dict(env.reward), "env.reward")
    from_dict(RegionBuildConfig, dict(env.region), "env.region")


def config_to_yaml(cfg: TrainConfig) -> str:
    import yaml

    return yaml.safe_dump(to_dict(cfg), sort_keys=False)


def with_discount(cfg: TrainConfig) -> TrainConfig:
    """``cfg`` with env.rules.discount = the algorithm's gamma: the env's absorbing-success bonus
    discounts as training does (one gamma; a different explicit value is an error)."""
    import dataclasses

    rules = dict(cfg.env.rules)
    if "discount" in rules and abs(float(rules["discount"]) - cfg.gamma) > 1e-12:
        raise ConfigurationError(
            f"env.rules.discount={rules['discount']} differs from the algorithm's gamma {cfg.gamma}; "
            "leave env.rules.discount out (it follows gamma)"
        )
    rules["discount"] = cfg.gamma
    return dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, rules=rules))
