"""Subtask environments of the Fetch in the embedded apartments, with MS-HAB's rules and the
paper's additions (region goals, challenging initialization, the MP-guided reward R_MP):

    mpahrl/PickSubtask-v0  PlaceSubtask-v0  OpenSubtask-v0  CloseSubtask-v0  NavigateSubtask-v0

Keyword arguments (all validated, errors name the bad value):

* ``layout`` (0..9), ``task`` ("set_table" | "tidy_house"), ``target`` (which occurrence of the
  subtask type in the task's chain, default 0; e.g. Open with target 1 is the fridge in SetTable);
* ``init``: "standard" | "challenging" | "door_compartment" (Close of the fridge);
* ``mp_reward`` (default True): add R_MP; False gives the same env without it (the baseline);
* ``goal_mode`` (Navigate): "region" (success inside G_r of the next subtask) or "point";
* ``n_spawns``, ``spawn_seed``: the stored spawn set used at reset (sims/scenes/spawn_sets.py);
* ``path_dir``: offline reference paths (``mpahrl build-paths``); missing or stale ones are
  planned online at reset; ``planner``: a PlannerConfig for online planning;
* ``region_dir`` / ``region_config`` / ``spawn_dir``: where region maps and spawn sets are
  cached and how missing maps are built (defaults: outputs/, the default RegionBuildConfig).

Control: ``pd_joint_delta_pos``, 13-D action (arm and torso deltas, gripper target, base
forward velocity and yaw rate); the head dims are zeroed (MS-HAB's stationary head). Sim 100 Hz,
control 20 Hz. Observation ``state``: 42-D (qpos[3:], qvel[3:], tcp pose, object pose and
goal position in the base frame, is_grasped). Info: success, fail, the condition flags, the
cumulative contact force, ``mp_has_path`` and the count of episodes that ran without R_MP.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.pose import Pose
from mani_skill.utils.structs.types import SimConfig
from mpahrl.errors import ConfigurationError
from mpahrl.reward.mp_reward import R_MP_MAX, PathTracker
from mpahrl.reward.subtask_rewards import REWARDS, SubtaskState
from mpahrl.robot.fetch_spec import ACTION_LAYOUT, FINGER_JOINTS, PLANNING_JOINTS, TORSO_JOINT, load_fetch_spec
from mpahrl.tasks.schema import CLOSE_FRACTION
from sims.envs.apartment_env import ApartmentSceneEnv
from sims.scenes.spawns import INIT_MODES

FORCE_LIMIT = {"pick": 5000.0, "place": 7500.0, "open": 10000.0, "close": 10000.0, "navigate": math.inf}
HORIZON = {"pick": 200, "place": 200, "open": 200, "close": 200, "navigate": 500}
EE_REST_BASE = (0.5, 0.0, 1.25)
EE_REST_THRESH = 0.05
IDEAL_SPEED = {"fridge": 2.0, "kitchen_counter": 1.0}
PLACE_GOAL_THRESH = 0.15
POINT_TOL = (0.15, 0.25)
"""Navigate point mode: position (m) and heading (rad) tolerances."""
TASKS = ("set_table", "tidy_house")


def _put(obj, env_idx: torch.Tensor, p: torch.Tensor, q: torch.Tensor) -> None:
    """Set a rigid object's pose (position (3,) or (b, 3), quaternion wxyz) at rest in envs ``env_idx``."""
    b = len(env_idx)
    obj.set_pose(Pose.create_from_pq(p=p.expand(b, 3), q=q.expand(b, 4)))
    obj.set_linear_velocity(torch.zeros((b, 3)))
    obj.set_angular_velocity(torch.zeros((b, 3)))


class SubtaskEnv(ApartmentSceneEnv):
    """One subtask of an embedded task; subclasses fix ``subtask_type``."""

    SUPPORTED_REWARD_MODES = ["normalized_dense", "dense", "sparse", "none"]
    subtask_type = ""

    def __init__(self, *args, layout: int = 0, task: str = "set_table", target: int = 0, init: str = "standard",
                 mp_reward: bool = True, goal_mode: str = "region", n_spawns: int = 8, spawn_seed: int = 0,
                 path_dir: str | None = None, region_dir: str | None = None, spawn_dir: str | None = None,
                 planner=None, region_config=None, robot_uids: str = "fetch", **kwargs):
        from sims.scenes.layout import N_LAYOUTS
        from sims.scenes.spawns import check_init_mode
        from sims.scenes.task_gen import load_embedded_task

        if not isinstance(layout, (int, np.integer)) or not 0 <= int(layout) < N_LAYOUTS:
            raise ConfigurationError(f"unknown layout {layout!r}: the embedded apartments are 0..{N_LAYOUTS - 1}")
        if task not in TASKS:
            raise ConfigurationError(f"unknown task {task!r}; choose one of {', '.join(TASKS)}")
        if goal_mode not in ("region", "point"):
            raise ConfigurationError(f"unknown goal_mode {goal_mode!r}; choose 'region' or 'point'")
        if init not in INIT_MODES:
            raise ConfigurationError(f"unknown init mode {init!r}; choose one of {', '.join(INIT_MODES)}")
        spec = load_embedded_task(int(layout), task)
        hits = [i for i, s in enumerate(spec.subtasks) if s.type == self.subtask_type]
        if not 0 <= int(target) < len(hits):
            raise ConfigurationError(f"{task} on layout {layout} has {len(hits)} {self.subtask_type} subtask(s); "
                                     f"target must be in 0..{len(hits) - 1}, got {target!r}")
        s = spec.subtasks[hits[int(target)]]
        check_init_mode(init, self.subtask_type, s.articulation or (s.target or {}).get("articulation"))
        if n_spawns < 1:
            raise ConfigurationError(f"n_spawns must be >= 1, got {n_spawns}")
        self.layout_index, self.task_name, self.chain_index = int(layout), task, hits[int(target)]
        self.init_mode, self.mp_reward, self.goal_mode = init, bool(mp_reward), goal_mode
        self.n_spawns, self.spawn_seed = int(n_spawns), int(spawn_seed)
        self.path_dir, self.region_dir, self.spawn_dir = path_dir, region_dir, spawn_dir
        self.planner_config, self.region_config = planner, region_config
        self.fetch_spec = load_fetch_spec()
        self.episodes_without_mp = 0
        self.episodes = 0
        kwargs.setdefault("control_mode", "pd_joint_delta_pos")
        super().__init__(*args, robot_uids=robot_uids, layout=int(layout), **kwargs)

    @property
    def _default_sim_config(self):
        return SimConfig(sim_freq=100, control_freq=20)

    # --- scene ----------------------------------------------------------------------------------
    def _load_scene(self, options: dict):
        from sims.scenes.subtask_context import SubtaskContext

        super()._load_scene(options)
        sub0 = self.scene.sub_scenes[0]
        self.ctx = SubtaskContext.from_scene(sub0, self.agent.robot._objs[0], self.layout_index, self.task_name)
        self.sub = self.ctx.resolve(self.chain_index)
        self.region = self.ctx.region(self.sub, self.region_dir, cfg=self.region_config)
        if self.region.empty:
            raise ConfigurationError(f"the region goal of {self.sub.type} #{self.sub.index} is empty ({self.region.reason}); "
                                     "this subtask cannot be solved on this layout")
        from sims.scenes.spawn_sets import load_or_build_spawns

        self.spawn_poses = load_or_build_spawns(self.ctx, self.sub, self.init_mode, self.n_spawns, self.region,
                                                self.spawn_dir, self.spawn_seed)
        tgt = self.sub.target
        # the subtask's object: the one carried (Place, Navigate to a Place) or the one picked
        self.obj_name = self.sub.held_object or (tgt.target.ignore_bodies[0] if self.sub.type == "pick" else None)
        self.obj = self.scene_builder.movable_objects.get(self.obj_name) if self.obj_name else None
        self.art_name = self.sub.articulation if self.sub.type in ("open", "close") else None
        self.art = self.scene_builder.articulations.get(self.art_name) if self.art_name else None
        self.handle_link = None
        if self.art is not None:
            fixture = self.ctx.layout.fixture(self.art_name)
            self.handle_link = next(l for l in self.art.get_links() if l.name.endswith(fixture.links[0].name))
            # the link is built in the fixture frame at q = 0: the handle's fixture point is its link point
            self._handle_offset = torch.as_tensor(fixture.handle.center, dtype=torch.float32, device=self.device)
        self._finger_i = torch.as_tensor(self.fetch_spec.indices(FINGER_JOINTS), device=self.device)
        self._path_cache: dict = {}
        self._hashes: tuple[str, str] | None = None
        self._pgoal: np.ndarray | None = None
        self._rest = torch.as_tensor(self.fetch_spec.rest_qpos, dtype=torch.float32, device=self.device)
        self._planning_idx = torch.as_tensor(self.fetch_spec.indices(PLANNING_JOINTS), device=self.device)
        self.tracker = PathTracker(self.num_envs, self.device)
        self._cum_force = torch.zeros(self.num_envs, device=self.device)
        self._step_force = torch.zeros(self.num_envs, device=self.device)
        self._closed_near = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        self._spawn_index = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
        self._force_links = [l for l in self.agent.robot.get_links() if "finger" not in l.name]
        self._robot_entities = {b.entity for l in self.agent.robot.get_links() for b in l._bodies}
        fix = self.ctx.layout.fixture(self.art_name) if self.art_name else None
        if fix is not None:
            j = fix.links[0].joint
            self.art_range = (float(j.lower), float(j.upper))
            rng = j.upper - j.lower
            frac = self.ctx.task.articulation(self.art_name).open_fraction if self.sub.type == "open" else CLOSE_FRACTION
            self.art_target = j.lower + frac * rng

    # --- episodes -------------------------------------------------------------------------------
    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            self.scene_builder.initialize(env_idx)
            b = len(env_idx)
            tgt = self.sub.target
            for name, q in tgt.articulation_qpos.items():
                art = self.scene_builder.articulations[name]
                art.set_qpos(torch.full((b, 1), float(q)))
                art.set_qvel(torch.zeros((b, 1)))
            self._place_done_objects(env_idx)
            if self.sub.type == "pick":  # at its pick position (carried out with an opened drawer)
                _put(self.obj, env_idx, torch.as_tensor(tgt.target.position, dtype=torch.float32), self.obj.pose.q[env_idx])
            k = torch.as_tensor(self._batched_episode_rng[env_idx].randint(0, len(self.spawn_poses)), device=self.device)
            self._spawn_index[env_idx] = k
            q = torch.as_tensor(self.fetch_spec.rest_qpos, dtype=torch.float32).repeat(b, 1)
            q[:, :3] = torch.as_tensor(self.spawn_poses, dtype=torch.float32)[k.cpu()]
            if self.sub.held_object:  # fingers closed on the held object, which is placed after the reset
                from sims.scenes.layout import OBJECTS

                half = next(o for o in OBJECTS if o.name == self.sub.held_object).radius_xy
                q[:, self._finger_i] = float(np.clip(half, 0.0, self.fetch_spec.upper[self._finger_i.cpu()].min()))
            self.agent.reset(q)
            if self.sub.held_object:
                # upright with its origin at the TCP: the grasp the planner assumed
                _put(self.obj, env_idx, self.agent.tcp.pose.p[env_idx], torch.tensor([1.0, 0.0, 0.0, 0.0]))
            self._cum_force[env_idx] = 0.0
            self._closed_near[env_idx] = False
            self._install_paths(env_idx, k)

    def _place_done_objects(self, env_idx: torch.Tensor) -> None:
        """Objects that the chain has already placed stand on their goals (the bowl is out of the
        drawer when the drawer is closed), as the previous subtasks left them."""
        for s in self.ctx.task.subtasks[: self.chain_index]:
            if s.type == "place" and s.object != self.sub.held_object:
                obj = self.scene_builder.movable_objects[s.object]
                _put(obj, env_idx, torch.as_tensor(self.ctx.task.object(s.object).goal_position, dtype=torch.float32),
                     obj.pose.q[env_idx])

    def _install_paths(self, env_idx: torch.Tensor, spawn_idx: torch.Tensor) -> None:
        self.episodes += len(env_idx)
        if not self.mp_reward:
            self.tracker.set_paths(env_idx, [None] * len(env_idx))
            return
        paths = [self._reference_path(int(k)) for k in spawn_idx.tolist()]
        self.episodes_without_mp += sum(p is None for p in paths)
        self.tracker.set_paths(env_idx, paths)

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
            self._hashes = (robot_model_hash(), self.ctx.twin.scene_fingerprint())
        return load_cached_path(self.path_dir, self.ctx, self.sub, self.init_mode, k, self.spawn_poses[k], *self._hashes)

    # --- state ----------------------------------------------------------------------------------
    def _base_pose(self) -> torch.Tensor:
        return self.agent.robot.get_qpos()[:, :3]

    def _ee_rest_world(self) -> torch.Tensor:
        """(N, 3) MS-HAB's ee-rest point (EE_REST_BASE in the planar base frame, which lies on the floor)."""
        xyyaw = self._base_pose()
        c, s = torch.cos(xyyaw[:, 2]), torch.sin(xyyaw[:, 2])
        bx, by, bz = EE_REST_BASE
        return torch.stack([xyyaw[:, 0] + c * bx - s * by, xyyaw[:, 1] + s * bx + c * by, torch.full_like(c, bz)], dim=1)

    def _grasp_body(self):
        return self.handle_link if self.sub.type in ("open", "close") else self.obj

    def _contacts(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(this step's summed robot-link contact force, is_grasped), batched."""
        body = self._grasp_body()
        if self.gpu_sim_enabled:
            f = torch.zeros(self.num_envs, device=self.device)
            for link in self._force_links:
                f = f + torch.linalg.norm(link.get_net_contact_forces(), dim=1)
            g = self.agent.is_grasping(body, max_angle=30) if body is not None else torch.zeros_like(f, dtype=torch.bool)
            return f, g
        from sims.envs.contacts import cpu_contact_summary, grasp_from_finger_forces

        fingers = (self.agent.finger1_link._bodies[0].entity, self.agent.finger2_link._bodies[0].entity)
        other = body._bodies[0].entity if body is not None else None
        total, ff = cpu_contact_summary(self.scene.px, self._robot_entities, fingers, other, self.scene.timestep)
        g = grasp_from_finger_forces(self.agent, ff) if body is not None else torch.zeros(1, dtype=torch.bool)
        return torch.tensor([total], device=self.device, dtype=torch.float32), g.to(self.device)

    def _robot_rest(self, qpos: torch.Tensor, carrying: bool) -> torch.Tensor:
        """MS-HAB's two forms (its qpos index ranges: 3..12 torso + head + arm, 4..12 without the torso)."""
        rest = self._rest
        if self.sub.type == "pick" or (self.sub.type == "navigate" and carrying):
            return torch.all(torch.abs(qpos[:, 3:13] - rest[3:13]) <= 0.6, dim=1)
        return torch.all(torch.abs(qpos[:, 4:13] - rest[4:13]) <= 0.2, dim=1) & (torch.abs(qpos[:, 3] - rest[3]) <= 0.01)

    def goal_position(self) -> torch.Tensor:
        """(N, 3) the goal point of the observation: the handle (Open/Close), the place goal or
        the next target (Place, Navigate), zeros for Pick."""
        if self.sub.type in ("open", "close"):
            return self.handle_point()
        if self.sub.type in ("place", "navigate"):
            return torch.as_tensor(self.sub.target.target.position, dtype=torch.float32, device=self.device).repeat(self.num_envs, 1)
        return torch.zeros((self.num_envs, 3), device=self.device)

    def handle_point(self) -> torch.Tensor:
        """(N, 3) world position of the handle point."""
        return (self.handle_link.pose * Pose.create_from_pq(p=self._handle_offset.expand(self.num_envs, 3))).p

    # --- evaluation -----------------------------------------------------------------------------
    def evaluate(self):
        qpos = self.agent.robot.get_qpos()
        carrying = self.sub.held_object is not None
        self._step_force, grasped = self._contacts()
        self._cum_force = self._cum_force + self._step_force
        tcp = self.agent.tcp_pos
        ee_rest_pos, goal_pos = self._ee_rest_world(), self.goal_position()  # once per step; obs and rewards reuse them
        ee_rest = torch.linalg.norm(tcp - ee_rest_pos, dim=1) <= EE_REST_THRESH
        robot_rest = self._robot_rest(qpos, carrying)
        static = self.agent.is_static(0.2, 0.05)
        under = self._cum_force < FORCE_LIMIT[self.sub.type]
        info = dict(grasped=grasped, ee_rest=ee_rest, robot_rest=robot_rest, static=static,
                    cumulative_force=self._cum_force.clone(), force_ok=under, ee_rest_pos=ee_rest_pos, goal_pos=goal_pos)
        t = self.sub.type
        if t == "pick":
            success = grasped & ee_rest & robot_rest & static & under
        elif t == "place":
            d = torch.linalg.norm(self.obj.pose.p - goal_pos, dim=1)
            info["obj_at_goal"] = d <= PLACE_GOAL_THRESH
            success = ~grasped & info["obj_at_goal"] & ee_rest & robot_rest & static & under
        elif t in ("open", "close"):
            q = self.art.get_qpos()[:, 0]
            done = q > self.art_target if t == "open" else q < self.art_target
            info["articulation_done"] = done
            if t == "close":
                d_h = torch.linalg.norm(tcp - goal_pos, dim=1)
                self._closed_near = done & (self._closed_near | (d_h <= 0.3))
                info["closed_near"] = self._closed_near.clone()
            success = done & ee_rest & robot_rest & static & under
        else:
            pose = self._base_pose()
            if self.goal_mode == "region":
                at_goal = self.region.contains(pose)
                dist = self.region.distance(pose)
            else:
                goal = torch.as_tensor(self._point_goal(), dtype=pose.dtype, device=pose.device)
                dxy = torch.linalg.norm(pose[:, :2] - goal[:2], dim=1)
                dyaw = torch.abs(torch.remainder(pose[:, 2] - goal[2] + math.pi, 2 * math.pi) - math.pi)
                at_goal = (dxy <= POINT_TOL[0]) & (dyaw <= POINT_TOL[1])
                dist = dxy
            info["at_goal"], info["goal_distance"] = at_goal, dist
            success = at_goal & static & robot_rest & (grasped if carrying else torch.ones_like(at_goal))
        info["success"] = success
        info["fail"] = ~under
        info["mp_has_path"] = self.tracker.has_path.clone()
        info["r_mp"] = self.tracker.step(qpos.index_select(1, self._planning_idx)) if self.mp_reward else torch.zeros_like(self._cum_force)
        return info

    def _point_goal(self) -> np.ndarray:
        """Navigate point mode: the region member whose base is nearest the target."""
        if self._pgoal is None:
            poses = self.region.member_poses()
            t = np.asarray(self.sub.target.target.position[:2])
            self._pgoal = poses[np.argmin(np.hypot(poses[:, 0] - t[0], poses[:, 1] - t[1]))]
        return self._pgoal

    # --- observations ---------------------------------------------------------------------------
    def _get_obs_agent(self):
        return dict(qpos=self.agent.robot.get_qpos()[:, 3:], qvel=self.agent.robot.get_qvel()[:, 3:])

    def _get_obs_extra(self, info: dict):
        base = self.agent.base_link.pose
        inv = base.inv()
        tcp = (inv * self.agent.tcp.pose).raw_pose
        if self.obj is not None:
            obj = (inv * self.obj.pose).raw_pose
        else:
            obj = torch.zeros((self.num_envs, 7), device=self.device)
        g = info["goal_pos"]
        goal = (inv * Pose.create_from_pq(p=g)).p if self.sub.type != "pick" else torch.zeros_like(g)
        grasped = info["grasped"]
        return dict(tcp_pose_wrt_base=tcp, obj_pose_wrt_base=obj, goal_pos_wrt_base=goal, is_grasped=grasped[:, None].float())

    # --- actions --------------------------------------------------------------------------------
    def step(self, action):
        if action is not None:
            action = torch.as_tensor(action, dtype=torch.float32, device=self.device).clone()
            action[..., list(ACTION_LAYOUT.head_dims)] = 0.0  # MS-HAB's stationary head
        return super().step(action)

    # --- rewards --------------------------------------------------------------------------------
    def _reward_state(self, info: dict) -> SubtaskState:
        qpos, qvel = self.agent.robot.get_qpos(), self.agent.robot.get_qvel()
        torso = self.fetch_spec.index(TORSO_JOINT)
        st = SubtaskState(
            qpos=qpos, qvel=qvel, rest=self._rest,
            torso_range=(float(self.fetch_spec.lower[torso]), float(self.fetch_spec.upper[torso])), tcp=self.agent.tcp_pos,
            tcp_vel=self.agent.tcp.linear_velocity, ee_rest=info["ee_rest_pos"], grasped=info["grasped"], success=info["success"], step_force=self._step_force,
            cum_force=self._cum_force, force_limit=FORCE_LIMIT[self.sub.type], ee_at_rest=info["ee_rest"],
            robot_at_rest=info["robot_rest"], carrying=self.sub.held_object is not None)
        if self.obj is not None:
            st.obj = self.obj.pose.p
            st.obj_vel = torch.linalg.norm(self.obj.linear_velocity, dim=1) + torch.linalg.norm(self.obj.angular_velocity, dim=1)
        if self.sub.type == "place":
            st.goal, st.obj_at_goal = info["goal_pos"], info["obj_at_goal"]
        if self.sub.type in ("open", "close"):
            st.goal = info["goal_pos"]
            st.art_q, st.art_qvel = self.art.get_qpos()[:, 0], self.art.get_qvel()[:, 0]
            st.art_range, st.art_target = self.art_range, self.art_target
            st.ideal_speed = IDEAL_SPEED[self.art_name]
            st.closed_near = info.get("closed_near")
        if self.sub.type == "navigate":
            st.nav_distance, st.nav_at_goal = info["goal_distance"], info["at_goal"]
        return st

    def _dense(self, info) -> tuple[torch.Tensor, float]:
        dense, norm = REWARDS[self.sub.type](self._reward_state(info))
        return dense + info["r_mp"], norm + (R_MP_MAX if self.mp_reward else 0.0)

    def compute_dense_reward(self, obs, action, info):
        return self._dense(info)[0]

    def compute_normalized_dense_reward(self, obs, action, info):
        dense, norm = self._dense(info)
        return dense / norm

    def compute_sparse_reward(self, obs, action, info):
        return info["success"].float()


@register_env("mpahrl/PickSubtask-v0", max_episode_steps=HORIZON["pick"])
class PickSubtaskEnv(SubtaskEnv):
    subtask_type = "pick"


@register_env("mpahrl/PlaceSubtask-v0", max_episode_steps=HORIZON["place"])
class PlaceSubtaskEnv(SubtaskEnv):
    subtask_type = "place"


@register_env("mpahrl/OpenSubtask-v0", max_episode_steps=HORIZON["open"])
class OpenSubtaskEnv(SubtaskEnv):
    subtask_type = "open"


@register_env("mpahrl/CloseSubtask-v0", max_episode_steps=HORIZON["close"])
class CloseSubtaskEnv(SubtaskEnv):
    subtask_type = "close"


@register_env("mpahrl/NavigateSubtask-v0", max_episode_steps=HORIZON["navigate"])
class NavigateSubtaskEnv(SubtaskEnv):
    subtask_type = "navigate"
