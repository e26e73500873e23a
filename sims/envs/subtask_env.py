"""Subtask environments of the Fetch in the embedded apartments, with MS-HAB's rules and the
paper's additions (region goals, challenging initialization, the MP-guided reward R_MP):

    mpahrl/PickSubtask-v0  PlaceSubtask-v0  OpenSubtask-v0  CloseSubtask-v0  NavigateSubtask-v0

Keyword arguments (all validated, errors name the bad value):

* ``layout`` (0..9), ``task`` ("set_table" | "tidy_house"), ``target`` (which occurrence of the
  subtask type in the task's chain, default 0; e.g. Open with target 1 is the fridge in SetTable);
* ``init``: "standard" | "challenging" | "door_compartment" (Close of the fridge);
* ``rules``: the subtask's limits and thresholds, a config of sims.envs.subtasks (``PickConfig``
  ...) or a mapping of its fields (horizon, termination "continuous" | "episodic", force limit,
  static check, ...); unknown keys are rejected naming the key;
* ``reward``: an ``MPRewardConfig`` or mapping (R_MP on/off, weight, normalisation, q* reading,
  the way back to rest); ``mp_reward`` (default True) is short for ``reward={"enabled": ...}``;
* ``goal_mode`` (Navigate): "region" (success inside G_r of the next subtask) or "point", short
  for ``rules={"goal_mode": ...}``;
* ``n_spawns`` (default 64), ``spawn_seed``: the stored spawn set used at reset
  (sims/scenes/spawn_sets.py); ``arm_noise`` = (std, clip): MS-HAB's per-episode noise on the
  seven arm joints (default N(0, 0.1) clipped to +-0.2 rad); ``articulation_levels`` (Close,
  default 4): the articulation starts opened to one of this many levels spread evenly over
  [f, 1] of its range (MS-HAB draws it uniformly there; f is the task's Open fraction), each a
  start-state variant with its own G_r, spawns and paths, one level per reset (per reset that
  includes env 0 on batched envs); 1: the chain's value f; ``placement_variants`` (Pick,
  default 4) and ``placement_noise`` (m, default 0.1): the object starts at one of this many
  spots on its receptacle, the layout's own and draws within +-noise of it in x and y with a
  random yaw (MS-HAB's ``target_randomization``), start-state variants as the levels are;
* ``path_dir``: offline reference paths (``mpahrl build-paths``); missing or stale ones are
  planned online at reset; ``planner``: a PlannerConfig for online planning;
* ``region_dir`` / ``region_config`` / ``spawn_dir``: where region maps and spawn sets are
  cached and how missing maps are built (defaults: outputs/, the default RegionBuildConfig;
  ``region_config`` may be a RegionBuildConfig or a mapping of its fields);
  ``build_caches`` (default True): with False a missing or stale map or spawn set is a
  ``CacheMissingError`` naming the command that builds it (training workers never build);
* ``observe_reference`` (default False): the observation also holds zeta's timed configuration
  now and half a second ahead relative to the robot's (``reference_wrt_robot``, 22-D), tracked
  with or without R_MP in the reward;

Control: ``pd_joint_delta_pos``, 13-D action (arm and torso deltas, gripper target, base
forward velocity and yaw rate); the head dims are zeroed (MS-HAB's stationary head). Sim 100 Hz,
control 20 Hz. Observation ``state``: 42-D (qpos[3:], qvel[3:], tcp pose, object pose and
goal position in the base frame, is_grasped; 64-D with ``observe_reference``). Info: success, fail, the condition flags, the
cumulative contact force, ``mp_has_path``, ``r_mp`` (R_MP) and ``reward_mp`` (its part of the
step's reward), and the count of episodes that ran without R_MP.

The episode is truncated at the rules' horizon (the env's own, not a TimeLimit wrapper's);
``fail`` is a force overrun or (``fail_on_horizon``) the horizon reached without success. With
``termination="continuous"`` (manipulation's default, MS-HAB's ``continuous_task``) nothing
terminates early; with "episodic" (Navigate's) success or fail terminates and a success step
pays the value of an absorbing success state, r_max * gamma / (1 - gamma). The first
evaluation of an episode (at reset, before any physics step) ignores the contacts PhysX still
holds from the previous episode.
"""

from __future__ import annotations

import contextlib
import dataclasses

import numpy as np
import torch

from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.types import GPUMemoryConfig, SimConfig
from mpahrl.config_io import from_dict
from mpahrl.errors import ConfigurationError, MpahrlError
from mpahrl.reward.mp_reward import R_MP_MAX, MPRewardConfig, PathTracker, return_path
from mpahrl.reward.subtask_rewards import SubtaskState
from mpahrl.robot.fetch_spec import (
    ACTION_LAYOUT,
    ARM_JOINTS,
    FINGER_JOINTS,
    PLANNING_JOINTS,
    TORSO_JOINT,
    load_fetch_spec,
)
from sims.envs.apartment_env import ApartmentSceneEnv
from sims.envs.subtasks import RULES
from sims.scenes.placement_noise import PLACEMENT_NOISE
from sims.scenes.start_state import place_start_state, put
from sims.scenes.spawns import INIT_MODES

TASKS = ("set_table", "tidy_house")
ARM_NOISE_JOINTS = ARM_JOINTS
"""MS-HAB's spawn noise joints: qpos[5] and qpos[7:13], the seven arm joints (torso and head get none)."""
DEFAULT_ARTICULATION_LEVELS = 4
"""Close's default ``articulation_levels``."""
DEFAULT_PLACEMENT_VARIANTS = 4
"""Pick's default ``placement_variants``."""


REFERENCE_AHEAD = (0, 10)
"""Control steps ahead (20 Hz) at which ``observe_reference`` shows zeta's timed configuration:
the one the next step's R_MP reads, and half a second later (where the path is heading)."""
REFERENCE_DIMS = 11 * len(REFERENCE_AHEAD)
"""Width of that block; it comes last in the flat observation."""


class SubtaskEnv(ApartmentSceneEnv):
    """One subtask of an embedded task; subclasses fix ``subtask_type``."""

    SUPPORTED_REWARD_MODES = ["normalized_dense", "dense", "sparse", "none"]
    subtask_type = ""

    def __init__(
        self,
        *args,
        layout: int = 0,
        task: str = "set_table",
        target: int = 0,
        init: str = "standard",
        mp_reward: bool | None = None,
        goal_mode: str | None = None,
        n_spawns: int = 64,
        spawn_seed: int = 0,
        path_dir: str | None = None,
        region_dir: str | None = None,
        spawn_dir: str | None = None,
        planner=None,
        region_config=None,
        rules=None,
        reward=None,
        arm_noise: tuple[float, float] = (0.1, 0.2),
        articulation_levels: int | None = None,
        placement_variants: int | None = None,
        placement_noise: float = PLACEMENT_NOISE,
        build_caches: bool = True,
        observe_reference: bool = False,
        robot_uids: str = "fetch",
        **kwargs,
    ):
        from sims.scenes.layout import N_LAYOUTS
        from sims.scenes.spawns import check_init_mode
        from sims.scenes.task_gen import load_embedded_task

        if not isinstance(layout, (int, np.integer)) or not 0 <= int(layout) < N_LAYOUTS:
            raise ConfigurationError(f"unknown layout {layout!r}: the embedded apartments are 0..{N_LAYOUTS - 1}")
        if task not in TASKS:
            raise ConfigurationError(f"unknown task {task!r}; choose one of {', '.join(TASKS)}")
        rules_cls = RULES[self.subtask_type]
        rules = dict(rules) if isinstance(rules, dict) else rules
        if goal_mode is not None:
            if self.subtask_type != "navigate":
                raise ConfigurationError(f"goal_mode is a Navigate option; {self.subtask_type} has no goal mode")
            rules = (
                {**(rules or {}), "goal_mode": goal_mode}
                if not hasattr(rules, "goal_mode")
                else dataclasses.replace(rules, goal_mode=goal_mode)
            )
        self.rules_config = from_dict(rules_cls.Config, rules, "rules")
        reward = dict(reward) if isinstance(reward, dict) else reward
        if mp_reward is not None:
            reward = (
                {**(reward or {}), "enabled": bool(mp_reward)}
                if not isinstance(reward, MPRewardConfig)
                else dataclasses.replace(reward, enabled=bool(mp_reward))
            )
        self.reward_config = from_dict(MPRewardConfig, reward, "reward")
        if init not in INIT_MODES:
            raise ConfigurationError(f"unknown init mode {init!r}; choose one of {', '.join(INIT_MODES)}")
        spec = load_embedded_task(int(layout), task)
        hits = [i for i, s in enumerate(spec.subtasks) if s.type == self.subtask_type]
        if not 0 <= int(target) < len(hits):
            raise ConfigurationError(
                f"{task} on layout {layout} has {len(hits)} {self.subtask_type} subtask(s); "
                f"target must be in 0..{len(hits) - 1}, got {target!r}"
            )
        s = spec.subtasks[hits[int(target)]]
        check_init_mode(init, self.subtask_type, s.articulation or (s.target or {}).get("articulation"))
        if n_spawns < 1:
            raise ConfigurationError(f"n_spawns must be >= 1, got {n_spawns}")
        if len(arm_noise) != 2 or not 0.0 <= arm_noise[0] and 0.0 <= arm_noise[1]:
            raise ConfigurationError(f"arm_noise is (std, clip) in rad, both >= 0; got {arm_noise!r}")
        self.arm_noise = (float(arm_noise[0]), float(arm_noise[1]))
        if articulation_levels is None:
            articulation_levels = DEFAULT_ARTICULATION_LEVELS if self.subtask_type == "close" else 1
        if isinstance(articulation_levels, bool) or not isinstance(articulation_levels, (int, np.integer)):
            raise ConfigurationError(f"articulation_levels must be a whole number >= 1, got {articulation_levels!r}")
        if articulation_levels < 1 or (articulation_levels > 1 and self.subtask_type != "close"):
            raise ConfigurationError(
                f"articulation_levels is a Close option (a whole number >= 1); got {articulation_levels!r} "
                f"for {self.subtask_type}"
            )
        self.articulation_levels = int(articulation_levels)
        if placement_variants is None:
            placement_variants = DEFAULT_PLACEMENT_VARIANTS if self.subtask_type == "pick" else 1
        if (
            isinstance(placement_variants, bool)
            or not isinstance(placement_variants, (int, np.integer))
            or placement_variants < 1
            or (placement_variants > 1 and self.subtask_type != "pick")
        ):
            raise ConfigurationError(
                f"placement_variants is a Pick option (a whole number >= 1); got {placement_variants!r} "
                f"for {self.subtask_type}"
            )
        if not 0.0 <= float(placement_noise) <= 0.5:
            raise ConfigurationError(f"placement_noise is in m, in [0, 0.5]; got {placement_noise!r}")
        self.placement_variants, self.placement_noise = int(placement_variants), float(placement_noise)
        self.layout_index, self.task_name, self.chain_index = int(layout), task, hits[int(target)]
        self.init_mode, self.mp_reward = init, self.reward_config.enabled
        if not isinstance(observe_reference, (bool, np.bool_)):
            raise ConfigurationError(f"observe_reference is true or false; got {observe_reference!r}")
        self.observe_reference = bool(observe_reference)
        self.horizon = self.rules_config.horizon
        self.n_spawns, self.spawn_seed = int(n_spawns), int(spawn_seed)
        self.path_dir, self.region_dir, self.spawn_dir = path_dir, region_dir, spawn_dir
        if isinstance(region_config, dict):  # a mapping keeps the env's kwargs JSON (recorded demos)
            from mpahrl.region_goal.builder import RegionBuildConfig

            region_config = from_dict(RegionBuildConfig, region_config, "region_config")
        if isinstance(planner, dict):  # e.g. from `mpahrl evaluate --env '{"planner": {...}}'`
            from mpahrl.planning.config import PlannerConfig

            planner = PlannerConfig.from_dict(planner, "planner")
        self.planner_config, self.region_config = planner, region_config
        self.build_caches = bool(build_caches)
        self.fetch_spec = load_fetch_spec()
        self.episodes_without_mp = 0
        self.episodes = 0
        kwargs.setdefault("control_mode", "pd_joint_delta_pos")
        super().__init__(*args, robot_uids=robot_uids, layout=int(layout), **kwargs)

    @property
    def _default_sim_config(self):
        """100 / 20 Hz; sub-scenes 50 m apart (an apartment is 9 x 6 m: ManiSkill's default 5 m
        spacing would overlap parallel envs on the gpu backend) and MS-HAB's enlarged gpu
        contact buffers."""
        return SimConfig(
            sim_freq=100,
            control_freq=20,
            spacing=50,
            gpu_memory_config=GPUMemoryConfig(
                temp_buffer_capacity=2**24,
                max_rigid_contact_count=2**23,
                found_lost_pairs_capacity=2**25,
                max_rigid_patch_count=2**21,
            ),
        )

    # --- scene ----------------------------------------------------------------------------------
    def _load_scene(self, options: dict):
        from sims.scenes.subtask_context import SubtaskContext

        super()._load_scene(options)
        sub0 = self.scene.sub_scenes[0]
        self.ctx = SubtaskContext.from_scene(sub0, self.agent.robot._objs[0], self.layout_index, self.task_name)
        self.sub = self.ctx.resolve(self.chain_index)
        self._variant_subs = self._start_variants()
        self._variant = -1
        self._prepared = False  # region, spawns and rules: at the first reset, for the start state the sim holds
        self._finger_i = torch.as_tensor(self.fetch_spec.indices(FINGER_JOINTS), device=self.device)
        self._noise_i = self.fetch_spec.indices(ARM_NOISE_JOINTS)
        self._rest = torch.as_tensor(self.fetch_spec.rest_qpos, dtype=torch.float32, device=self.device)
        self._planning_idx = torch.as_tensor(self.fetch_spec.indices(PLANNING_JOINTS), device=self.device)
        self._identity_q = torch.tensor([[1.0, 0.0, 0.0, 0.0]], device=self.device)
        torso = self.fetch_spec.index(TORSO_JOINT)
        self._torso_range = (float(self.fetch_spec.lower[torso]), float(self.fetch_spec.upper[torso]))
        self.tracker = PathTracker.from_config(
            self.num_envs, self.device, self.reward_config, time_steps=self.horizon + 1
        )
        self._cum_force = torch.zeros(self.num_envs, device=self.device)
        self._step_force = torch.zeros(self.num_envs, device=self.device)
        self._spawn_index = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
        self._sub_start = torch.zeros(self.num_envs, dtype=torch.int32, device=self.device)
        """The episode step at which the current subtask began (0 here; a chain advances it)."""
        self._force_links = [l for l in self.agent.robot.get_links() if "finger" not in l.name]
        self._robot_entities = {b.entity for l in self.agent.robot.get_links() for b in l._bodies}

    def _prepare(self) -> None:
        """G_r, the spawn set and the rules for the start state recorded from the simulation
        (loaded when cached for that state, else built), and a fresh path cache."""
        from sims.scenes.spawn_sets import load_or_build_spawns

        variant = self.sub.target.variant if self.sub.target is not None else ""
        if variant:  # mpahrl build-regions / build-spawns build the chain's own states only
            build = (
                f"this is start-state variant {variant}: make the env once with build_caches=True and call "
                "env.unwrapped.cache_fingerprint(), which builds every variant's caches (mpahrl train does so first)"
            )
        else:
            build = f"e.g. `mpahrl build-regions --layout {self.layout_index}`, or run once with build_caches=True"
        with self._cache_error(build):
            self.region = self.ctx.region(self.sub, self.region_dir, build=self.build_caches, cfg=self.region_config)
        if self.region.empty:
            raise ConfigurationError(
                f"the region goal of {self.sub.type} #{self.sub.index} is empty ({self.region.reason}); "
                "this subtask cannot be solved on this layout"
            )
        if not variant:
            build = (
                f"e.g. `mpahrl build-spawns --layout {self.layout_index} --n {self.n_spawns} --seed {self.spawn_seed}`, "
                "or run once with build_caches=True"
            )
        with self._cache_error(build):
            self.spawn_poses = load_or_build_spawns(
                self.ctx,
                self.sub,
                self.init_mode,
                self.n_spawns,
                self.region,
                self.spawn_dir,
                self.spawn_seed,
                build=self.build_caches,
            )
        self.rules = RULES[self.subtask_type](self, self.sub, self.rules_config)
        self._path_cache: dict = {}
        self._hashes: tuple[str, str] | None = None
        self._prepared = True

    @contextlib.contextmanager
    def _cache_error(self, how: str):
        """With ``build_caches=False``, a missing or stale cache file is a CacheMissingError saying ``how`` to build it."""
        from mpahrl.errors import CacheMissingError

        try:
            yield
        except (FileNotFoundError, MpahrlError) as e:
            if self.build_caches or isinstance(e, ConfigurationError):
                raise
            why = getattr(e, "reason", e)  # without the cache's own build command: ``how`` is the one for this env
            raise CacheMissingError(f"{why}. Workers do not build caches: build them first ({how})") from None

    # the subtask's bodies and fixture facts, as the rules hold them (policies read them through view())
    obj = property(lambda self: getattr(self.rules, "obj", None))
    art = property(lambda self: getattr(self.rules, "art", None))
    art_name = property(lambda self: getattr(self.rules, "art_name", None))
    handle_link = property(lambda self: getattr(self.rules, "handle_link", None))
    art_range = property(lambda self: getattr(self.rules, "art_range", None))
    art_target = property(lambda self: getattr(self.rules, "art_target", None))

    def _start_variants(self) -> list | None:
        """The subtask's start-state variants, one drawn per reset: Close with
        ``articulation_levels`` > 1, the subtask at each level (its start state's articulation
        at f + (1 - f) (k + 1/2) / K of the range); Pick with ``placement_variants`` > 1, at each
        placement of its object (sims.scenes.placement_noise); else None."""
        import dataclasses

        from sims.scenes.subtask_targets import with_articulation

        if self.placement_variants > 1:
            return self._placement_variants()
        if self.articulation_levels <= 1:
            return None
        f = self.ctx.task.articulation(self.sub.articulation).open_fraction
        K = self.articulation_levels
        out = []
        for k in range(K):
            t = with_articulation(self.ctx.twin, self.ctx.layout, self.sub.target, f + (1.0 - f) * (k + 0.5) / K)
            out.append(dataclasses.replace(self.sub, target=t))
        return out

    def _placement_variants(self) -> list:
        """Pick: the subtask with its object at each of ``placement_variants`` starts on its
        receptacle (the layout's own first), the other objects where this subtask finds them."""
        from sims.scenes.placement_noise import placement_variants
        from sims.scenes.subtask_targets import with_object_placement

        ctx, sub = self.ctx, self.sub
        obj = sub.target.target.ignore_bodies[0]
        carried, placed = ctx.task.object_progress(sub.index)
        others = [
            (o.name, np.asarray(o.goal_position if o.name in placed else ctx.layout.placement(o.name).position))
            for o in ctx.task.objects
            if o.name != obj and o.name not in carried
        ]
        key = f"{self.task_name}/{sub.index}"
        starts = placement_variants(ctx.layout, obj, others, self.placement_variants, self.placement_noise, key)
        return [dataclasses.replace(sub, target=with_object_placement(ctx.layout, sub.target, pl)) for pl in starts]

    @property
    def articulation_level(self) -> int:
        """Index of the current episode's articulation level (Close with ``articulation_levels``
        > 1), else -1."""
        return self._variant if self._variant_subs is not None and self.subtask_type == "close" else -1

    @property
    def start_variant(self) -> int:
        """Index of the current episode's start-state variant (an articulation level or an
        object placement), else -1."""
        return self._variant if self._variant_subs is not None else -1

    @property
    def placement_variant(self) -> int:
        """Index of the current episode's object placement (Pick with ``placement_variants`` >
        1; 0 is the layout's own), else -1."""
        return self._variant if self._variant_subs is not None and self.subtask_type == "pick" else -1

    def _use_variant(self, k: int) -> None:
        """Make start-state variant ``k`` (see ``_start_variants``) the subtask of the next start state."""
        self._variant = int(k)
        self.sub = self._variant_subs[self._variant]

    # --- episodes -------------------------------------------------------------------------------
    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            self.scene_builder.initialize(env_idx)
            b = len(env_idx)
            if self._variant_subs is not None and 0 in env_idx.tolist():
                self._use_variant(self._batched_episode_rng[0].randint(0, len(self._variant_subs)))
            if place_start_state(self, self.ctx, self.sub, env_idx) or not self._prepared:
                self._prepare()
            k = torch.as_tensor(
                self._batched_episode_rng[env_idx].randint(0, len(self.spawn_poses)), device=self.device
            )
            self._spawn_index[env_idx] = k
            q = torch.as_tensor(self.fetch_spec.rest_qpos, dtype=torch.float32).repeat(b, 1)
            q[:, :3] = torch.as_tensor(self.spawn_poses, dtype=torch.float32)[k.cpu()]
            std, clip = self.arm_noise
            if std > 0:
                noise = np.stack([r.normal(0.0, std, len(self._noise_i)) for r in self._batched_episode_rng[env_idx]])
                q[:, self._noise_i] += torch.as_tensor(np.clip(noise, -clip, clip), dtype=torch.float32)
            held = None
            if self.sub.held_object:  # fingers closed on the held object, which is placed after the reset
                from sims.scenes.grasp_points import held_finger_qpos, ideal_X_GO
                from sims.scenes.layout import object_spec

                held = object_spec(self.sub.held_object)
                upper = float(self.fetch_spec.upper[self._finger_i.cpu()].min())
                q[:, self._finger_i] = held_finger_qpos(held, upper)
            self.agent.reset(q)
            self._refresh_kinematics()  # the gripper pose below must be the reset one, not last step's
            if held is not None:  # upright at the point its grasp family holds (see _Carry), or the fixed ideal grasp
                X_GO = ideal_X_GO(held)
                if X_GO is None:
                    T = self.agent.tcp.pose.to_transformation_matrix()[env_idx]
                    s = [self.sub.target.target.standoff_at(R) for R in T[:, :3, :3].cpu().numpy()]
                    p = T[:, :3, 3] + torch.as_tensor(s, dtype=T.dtype, device=T.device)[:, None] * T[:, :3, 0]
                    put(self.obj, env_idx, p, torch.tensor([1.0, 0.0, 0.0, 0.0]))
                else:
                    import sapien
                    from mani_skill.utils.structs.pose import Pose

                    X_WO = self.agent.tcp.pose * Pose.create(sapien.Pose(X_GO.astype(np.float32)))
                    put(self.obj, env_idx, X_WO.p[env_idx], X_WO.q[env_idx])
            self._begin_subtask(env_idx, k)

    def _begin_subtask(self, env_idx: torch.Tensor, spawn_idx: torch.Tensor) -> None:
        """Start the current subtask in envs ``env_idx`` from their present state: its step
        count and cumulative force from zero, its rules' latches cleared, its reference paths
        (those of ``spawn_idx``) installed. An episode reset and a chain's hand-off both end here."""
        self._cum_force[env_idx] = 0.0
        self._step_force[env_idx] = 0.0
        self._sub_start[env_idx] = self._elapsed_steps[env_idx].to(self._sub_start)
        self.rules.reset(env_idx)
        self._install_paths(env_idx, spawn_idx)

    def _refresh_kinematics(self) -> None:
        """Link poses for joint positions just set (the gpu backend updates them only on request)."""
        if self.gpu_sim_enabled:
            self.scene._gpu_apply_all()
            self.scene.px.gpu_update_articulation_kinematics()
            self.scene._gpu_fetch_all()

    def _install_paths(self, env_idx: torch.Tensor, spawn_idx: torch.Tensor) -> None:
        self.episodes += len(env_idx)
        if not (self.mp_reward or self.observe_reference):
            self.tracker.set_paths(env_idx, [None] * len(env_idx))
            return
        paths = [self._reference_path(int(k)) for k in spawn_idx.tolist()]
        self.episodes_without_mp += sum(p is None for p in paths)
        self.tracker.set_paths(env_idx, paths, [self._return_path(p) for p in paths])

    def _return_path(self, zeta):
        """The way back to rest tracked after the hand-off (None: Navigate, or switched off)."""
        if zeta is None or self.sub.type == "navigate" or not self.reward_config.return_to_rest:
            return None
        key = ("return", id(zeta))
        if key not in self._path_cache:
            self._path_cache[key] = (zeta, return_path(zeta, zeta.planning_q[-1, :3]))
        return self._path_cache[key][1]

    def view(self):
        """The read-only view of env 0 that scripted policies act on (sims.envs.subtask_view)."""
        from sims.envs.subtask_view import SubtaskView

        return SubtaskView(self)

    def reference_path(self, env_idx: int = 0):
        """The reference path zeta of env ``env_idx``'s current episode: from its spawn, cached
        or planned now (also with ``mp_reward=False``); None when planning failed."""
        return self._reference_path(int(self._spawn_index[env_idx]))

    def grasped(self) -> torch.Tensor:
        """(N,) bool: the robot grasps the subtask's object (Open/Close: the handle) now."""
        return self._contacts()[1]

    def _reference_path(self, k: int):
        """The cached path of spawn k when current, else planned now (None when planning fails)."""
        from mpahrl.planning.config import PlannerConfig

        cache = self._path_cache
        if k in cache:
            return cache[k]
        path = None
        if self.path_dir:
            path = self._load_cached_path(k)
        if path is None:
            res, _ = self.ctx.plan(self.sub, self.spawn_poses[k], self.region, self.planner_config or PlannerConfig())
            path = res if res.ok else None
        cache[k] = path
        return path

    def _load_cached_path(self, k: int):
        from mpahrl.region_goal.storage import robot_model_hash
        from sims.scenes.path_cache import load_cached_path

        if self._hashes is None:  # once per env: the robot model and the subtask's start state
            self.ctx.set_state(self.sub)
            self._hashes = (robot_model_hash(), self.ctx.twin.scene_fingerprint(), self.region.digest())
        return load_cached_path(
            self.path_dir, self.ctx, self.sub, self.init_mode, k, self.spawn_poses[k], *self._hashes
        )

    def cache_fingerprint(self) -> dict:
        """What the episode distribution stands on (stored with training checkpoints): the
        robot model's and the start state's hashes, the spawn set's, and the size of G_r; with
        start-state variants (articulation levels, object placements), over all of them (each is
        placed in turn, so call this between episodes: prepare_caches does, and it builds every
        variant's caches so)."""
        import hashlib

        from mpahrl.region_goal.storage import robot_model_hash

        if not self._prepared:
            raise RuntimeError("cache_fingerprint() needs a reset first")
        variants = [self._variant] if self._variant_subs is None else range(len(self._variant_subs))
        current, parts = self._variant, []
        for k in variants:  # every variant's caches are built (or checked) here
            if self._variant_subs is not None:
                self._place_variant(k)
            self.ctx.set_state(self.sub)
            parts.append((self.ctx.twin.scene_fingerprint(), self.spawn_poses.copy(), int(self.region.n_poses)))
        if self._variant_subs is not None and current >= 0:
            self._place_variant(current)

        def digest(items) -> str:
            h = hashlib.sha256()
            for x in items:
                h.update(x.encode() if isinstance(x, str) else np.ascontiguousarray(x, dtype=np.float64).tobytes())
            return h.hexdigest()[:16]

        return dict(
            layout=self.layout_index,
            robot_hash=robot_model_hash(),
            scene_hash=parts[0][0] if len(parts) == 1 else digest(p[0] for p in parts),
            spawn_hash=digest(p[1] for p in parts),
            n_spawns=sum(len(p[1]) for p in parts),
            region_members=sum(p[2] for p in parts),
        )

    def _place_variant(self, k: int) -> None:
        """Start-state variant ``k`` placed as the start state of every env (its G_r, spawns
        and rules loaded or built); the robot is left where it is."""
        self._use_variant(k)
        all_envs = torch.arange(self.num_envs, device=self.device)
        if place_start_state(self, self.ctx, self.sub, all_envs) or not self._prepared:
            self._prepare()

    # --- state ----------------------------------------------------------------------------------
    def get_state_dict(self):
        """ManiSkill's sim state plus everything the episode depends on beyond physics (the
        cumulative force, the rules' latches, R_MP's progress, the spawn index, the step count)."""
        d = super().get_state_dict()
        d["task"] = {
            "cum_force": self._cum_force.clone(),
            "spawn_index": self._spawn_index.clone(),
            "elapsed_steps": self._elapsed_steps.clone(),
            "sub_start": self._sub_start.clone(),
            "rules": self.rules.state_dict(),
            "tracker": self.tracker.state_dict(),
            "start_variant": self._variant,
        }
        return d

    def set_state_dict(self, state: dict, env_idx: torch.Tensor | None = None):
        """Restore a ``get_state_dict``; the episode then continues exactly as from the saved step
        (a start-state variant other than the current one is first placed as the start state:
        its G_r, spawns and paths are the saved episode's)."""
        task = state.get("task")
        variant = task.get("start_variant", task.get("articulation_level", -1)) if task is not None else -1
        if self._variant_subs is not None and variant >= 0 and variant != self._variant:
            self._place_variant(variant)
        super().set_state_dict(state, env_idx)
        if task is None:
            return
        self._cum_force = task["cum_force"].clone().to(self.device)
        self._elapsed_steps = task["elapsed_steps"].clone().to(self._elapsed_steps.device)
        self._sub_start = task.get("sub_start", torch.zeros_like(self._sub_start)).clone().to(self.device)
        k = task["spawn_index"].to(self.device)
        self._spawn_index = k.clone()
        all_envs = torch.arange(self.num_envs, device=self.device)
        episodes, without = self.episodes, self.episodes_without_mp
        self._install_paths(all_envs, k)  # the spawns' paths, then the saved progress on them
        self.episodes, self.episodes_without_mp = episodes, without
        self.tracker.load_state_dict(task["tracker"])
        self.rules.load_state_dict(task["rules"])

    def subtask_steps(self) -> torch.Tensor:
        """(N,) control steps since the current subtask began."""
        return self._elapsed_steps.to(self._sub_start.device) - self._sub_start

    def _base_pose(self) -> torch.Tensor:
        return self.agent.robot.get_qpos()[:, :3]

    def _ee_rest_world(self) -> torch.Tensor:
        """(N, 3) MS-HAB's ee-rest point (the rules' ee_rest_base in the planar base frame, which lies on the floor)."""
        xyyaw = self._base_pose()
        c, s = torch.cos(xyyaw[:, 2]), torch.sin(xyyaw[:, 2])
        bx, by, bz = self.rules_config.ee_rest_base
        return torch.stack(
            [xyyaw[:, 0] + c * bx - s * by, xyyaw[:, 1] + s * bx + c * by, torch.full_like(c, bz)], dim=1
        )

    def _contacts(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(this step's summed robot-link contact force, is_grasped), batched."""
        body = self.rules.grasp_body()
        if self.gpu_sim_enabled:
            f = torch.zeros(self.num_envs, device=self.device)
            for link in self._force_links:
                f = f + torch.linalg.norm(link.get_net_contact_forces(), dim=1)
            g = (
                self.agent.is_grasping(body, max_angle=30)
                if body is not None
                else torch.zeros_like(f, dtype=torch.bool)
            )
            return f, g
        from sims.envs.contacts import cpu_contact_summary, grasp_from_finger_forces

        fingers = (self.agent.finger1_link._bodies[0].entity, self.agent.finger2_link._bodies[0].entity)
        other = body._bodies[0].entity if body is not None else None
        total, ff = cpu_contact_summary(self.scene.px, self._robot_entities, fingers, other, self.scene.timestep)
        g = grasp_from_finger_forces(self.agent, ff) if body is not None else torch.zeros(1, dtype=torch.bool)
        return torch.tensor([total], device=self.device, dtype=torch.float32), g.to(self.device)

    def goal_position(self) -> torch.Tensor:
        """(N, 3) the goal point of the observation: the handle (Open/Close), the place goal or
        the next target (Place, Navigate), zeros for Pick."""
        return self.rules.goal_position()

    def handle_point(self) -> torch.Tensor:
        """(N, 3) world position of the handle point."""
        return self.rules.handle_point()

    # --- evaluation -----------------------------------------------------------------------------
    def evaluate(self):
        qpos, qvel = self.agent.robot.get_qpos(), self.agent.robot.get_qvel()
        cfg = self.rules_config
        force, grasped = self._contacts()
        steps = self.subtask_steps()
        fresh = steps == 0  # at reset: PhysX still holds the previous episode's contacts
        self._step_force = torch.where(fresh, torch.zeros_like(force), force)
        grasped = torch.where(fresh, torch.full_like(grasped, self.rules.carrying), grasped)
        self._cum_force = self._cum_force + self._step_force
        tcp = self.agent.tcp_pos
        ee_rest_pos, goal_pos = self._ee_rest_world(), self.goal_position()  # once per step; obs and rewards reuse them
        under = self._cum_force < cfg.force_limit
        info = dict(
            grasped=grasped,
            ee_rest=torch.linalg.norm(tcp - ee_rest_pos, dim=1) <= cfg.ee_rest_thresh,
            robot_rest=self.rules.robot_rest(qpos, self._rest),
            static=self.rules.is_static(qvel),
            cumulative_force=self._cum_force.clone(),
            force_ok=under,
            ee_rest_pos=ee_rest_pos,
            goal_pos=goal_pos,
            tcp=tcp,
            base_pose=qpos[:, :3],
        )
        success = self.rules.evaluate(info)
        horizon_out = (steps >= self.horizon) & ~success if cfg.fail_on_horizon else torch.zeros_like(success)
        info["success"], info["fail"], info["horizon_fail"] = success, ~under | horizon_out, horizon_out
        info["mp_has_path"] = self.tracker.has_path.clone()
        if self.mp_reward or self.observe_reference:  # the reference is tracked for the observation too
            if self.reward_config.return_to_rest:
                self.tracker.handoff(self.rules.handoff(info), qpos[:, :3])
            r_mp = self.tracker.step(qpos.index_select(1, self._planning_idx))
            info["r_mp"] = r_mp if self.mp_reward else torch.zeros_like(r_mp)
        else:
            info["r_mp"] = torch.zeros_like(self._cum_force)
        info["mp_returning"] = self.tracker.returning.clone()
        return info

    # --- observations ---------------------------------------------------------------------------
    def _get_obs_agent(self):
        return dict(qpos=self.agent.robot.get_qpos()[:, 3:], qvel=self.agent.robot.get_qvel()[:, 3:])

    def _get_obs_extra(self, info: dict):
        from mpahrl.geometry import poses_in_frame

        body = self.rules.observed_object()
        world = [self.agent.tcp.pose.raw_pose]
        if body is not None:
            world.append(body.pose.raw_pose)
        g = info["goal_pos"]
        world.append(torch.cat((g, self._identity_q.expand(len(g), 4)), 1))  # the goal point as a pose
        in_base = poses_in_frame(self.agent.base_link.pose.raw_pose, torch.stack(world, 1))  # one batched pass
        obj = in_base[:, 1] if body is not None else torch.zeros((self.num_envs, 7), device=self.device)
        goal = in_base[:, -1, :3] if self.sub.type != "pick" else torch.zeros_like(g)
        out = dict(
            tcp_pose_wrt_base=in_base[:, 0],
            obj_pose_wrt_base=obj,
            goal_pos_wrt_base=goal,
            is_grasped=info["grasped"][:, None].float(),
        )
        if self.observe_reference:
            out["reference_wrt_robot"] = self._reference_obs()
        return out

    def _reference_obs(self) -> torch.Tensor:
        """(N, 11 * len(REFERENCE_AHEAD)): for each look-ahead, zeta's timed configuration minus
        the robot's (base x, y in the base frame, yaw wrapped, torso, arm); zeros without a path.
        The policy cannot see the scene; the reference is what tells it where the planner found
        room (what R_MP rewards tracking)."""
        from mpahrl.geometry import wrap_angle

        q = self.agent.robot.get_qpos().index_select(1, self._planning_idx)
        c, s = torch.cos(q[:, 2]), torch.sin(q[:, 2])
        parts = []
        for ahead in REFERENCE_AHEAD:
            d = self.tracker.due(ahead) - q
            dx, dy = d[:, 0].clone(), d[:, 1].clone()
            d[:, 0], d[:, 1] = c * dx + s * dy, -s * dx + c * dy
            d[:, 2] = wrap_angle(d[:, 2])
            parts.append(d)
        return torch.cat(parts, 1) * self.tracker.has_path[:, None]

    # --- actions --------------------------------------------------------------------------------
    def step(self, action):
        if action is not None:
            action = torch.as_tensor(action, dtype=torch.float32, device=self.device).clone()
            action[..., list(ACTION_LAYOUT.head_dims)] = 0.0  # MS-HAB's stationary head
            action = self.rules.command(action.reshape(self.num_envs, -1))
        obs, reward, terminated, _, info = super().step(action)
        if self.rules_config.termination == "continuous":
            terminated = torch.zeros_like(terminated)
        truncated = self.subtask_steps() >= self.horizon
        return obs, reward, terminated, truncated, info

    # --- rewards --------------------------------------------------------------------------------
    def _reward_state(self, info: dict) -> SubtaskState:
        st = SubtaskState(
            qpos=self.agent.robot.get_qpos(),
            qvel=self.agent.robot.get_qvel(),
            rest=self._rest,
            torso_range=self._torso_range,
            tcp=info["tcp"],
            tcp_vel=self.agent.tcp.linear_velocity,
            ee_rest=info["ee_rest_pos"],
            grasped=info["grasped"],
            success=info["success"],
            step_force=self._step_force,
            cum_force=self._cum_force,
            force_limit=self.rules_config.force_limit,
            ee_at_rest=info["ee_rest"],
            robot_at_rest=info["robot_rest"],
            carrying=self.rules.carrying,
        )
        self.rules.fill_reward_state(st, info)
        return st

    def _success_bonus(self, info: dict, r_max: float) -> torch.Tensor:
        """Episodic termination: a success step pays the discounted value of staying in an
        absorbing success state at the reward's maximum, so that finishing never pays less than
        loitering; continuous episodes need none (success is held to the horizon)."""
        cfg = self.rules_config
        if cfg.termination != "episodic":
            return torch.zeros_like(self._cum_force)
        return info["success"].float() * (r_max * cfg.discount / (1.0 - cfg.discount))

    def compute_dense_reward(self, obs, action, info):
        dense, norm = self.rules.reward(self._reward_state(info))
        w = self.reward_config.weight if self.mp_reward else 0.0
        info["reward_mp"] = w * info["r_mp"]
        return dense + w * info["r_mp"] + self._success_bonus(info, norm + w * R_MP_MAX)

    def compute_normalized_dense_reward(self, obs, action, info):
        dense, norm = self.rules.reward(self._reward_state(info))
        w = self.reward_config.weight if self.mp_reward else 0.0
        if self.reward_config.normalization == "inside":
            scale = 1.0 / (norm + w * R_MP_MAX)
            r, r_max, info["reward_mp"] = (dense + w * info["r_mp"]) * scale, 1.0, w * info["r_mp"] * scale
        else:
            r, r_max, info["reward_mp"] = dense / norm + w * info["r_mp"], 1.0 + w * R_MP_MAX, w * info["r_mp"]
        return r + self._success_bonus(info, r_max)

    def compute_sparse_reward(self, obs, action, info):
        return info["success"].float() + self._success_bonus(info, 1.0)


@register_env("mpahrl/PickSubtask-v0", max_episode_steps=RULES["pick"].Config().horizon)
class PickSubtaskEnv(SubtaskEnv):
    subtask_type = "pick"


@register_env("mpahrl/PlaceSubtask-v0", max_episode_steps=RULES["place"].Config().horizon)
class PlaceSubtaskEnv(SubtaskEnv):
    subtask_type = "place"


@register_env("mpahrl/OpenSubtask-v0", max_episode_steps=RULES["open"].Config().horizon)
class OpenSubtaskEnv(SubtaskEnv):
    subtask_type = "open"


@register_env("mpahrl/CloseSubtask-v0", max_episode_steps=RULES["close"].Config().horizon)
class CloseSubtaskEnv(SubtaskEnv):
    subtask_type = "close"


@register_env("mpahrl/NavigateSubtask-v0", max_episode_steps=RULES["navigate"].Config().horizon)
class NavigateSubtaskEnv(SubtaskEnv):
    subtask_type = "navigate"
