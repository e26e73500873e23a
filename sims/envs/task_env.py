"""Whole tasks in one continuous simulation: ``mpahrl/SetTable-v0`` and ``mpahrl/TidyHouse-v0``.

Task: the task's chain of subtasks (TidyHouse: [Navigate, Pick, Navigate, Place] x 5; SetTable:
[Navigate, Open, Navigate, Pick, Navigate, Place, Navigate, Close] x 2), executed in order in one
scene. Each subtask starts from the exact physical end state of the one before: nothing is
teleported. At every hand-off the Drake twin is synced from SAPIEN, the subtask's target is
read from the live scene (the object where it lies, the handle where its link is), G_r of the
coming manipulation is built for that state (in memory; reused while the state is unchanged,
as from a Navigate to its manipulation), and zeta is planned from the robot's actual
configuration with the grasp the simulation holds, to the members of G_r that set a held
object down upright with that grasp (success is still judged on all of G_r).

Randomization: the first Navigate's stored spawn set (``init`` as in the subtask envs) and
MS-HAB's arm noise; everything after is what the policies make of it.

Per step (MS-HAB's SequentialTask): the current subtask's observation, reward, success and
fail come from the same rule classes as the subtask envs; success of the current subtask
advances the pointer (the cumulative force is reset and the subtask's own horizon starts);
the progressive check fails the episode when an object already placed leaves its goal
(``progressive_thresh``). The episode ends (terminated) at task success, at a fail (force
limit, the subtask's horizon, the progressive check) or with ``env.stop(reason)``.

Info adds ``subtask`` (the pointer), ``subtask_type_id`` (MS-HAB's ids, 100 when done),
``subtask_success``, ``task_success``, ``progressive_ok``, ``handoff_in_region`` (the current
manipulation began with the base inside its live G_r) and ``end_reason`` (an index into
``END_REASONS``, -1 while running); ``success`` / ``fail`` are the task's. ``env.current``
names the current subtask and ``env.end_reason`` why the episode ended.

A carried object that falls (not grasped and ``drop_distance`` from the gripper during a
Navigate, or during a Place before it lies on its goal) ends the subtask at once with
``object_dropped``, rather than at its horizon.

Recovery (``max_retries`` > 0, the paper's future work): a subtask that fails (timeout, force
limit, object dropped, no reference path) is interrupted and retried from the live state: back
to the Navigate before it (or before the Pick of an object that fell), which re-navigates to
the G_r of the live scene and re-plans zeta, to members unlike the goals of the failed
attempts (another approach, or another base pose); at most ``max_retries`` times per subtask.
``env.first_failure`` keeps where the episode would have ended without recovery.

``teleport=True`` reproduces the HAB protocol for comparison: no Navigate is executed; at its
hand-off the robot is put at a standard spawn of the next subtask (the subtask envs' spawn
distribution, drawn for the live scene), arm and torso kept, a held object carried along at the
grasp it has, and the pointer moves past the Navigate.

One env per process (``num_envs=1``): live hand-offs build a map per state; evaluation runs
episodes in parallel processes instead.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch

from mani_skill.utils.registration import register_env
from mpahrl.config_io import from_dict
from mpahrl.errors import ConfigurationError
from mpahrl.geometry import wrap_angle
from sims.envs.subtask_env import SubtaskEnv
from sims.envs.subtasks import RULES

MSHAB_TYPE_ID = {"pick": 0, "place": 1, "navigate": 2, "open": 3, "close": 4}
DONE_TYPE_ID = 100
RECOVERABLE = ("timeout", "force_limit", "object_dropped", "planning_failure")
"""End reasons a retry may follow (a broken progressive check needs the placed object put back: not one)."""
FREED_START_STEPS = (0.03, 0.06, 0.1, 0.15)
"""m the base is moved back or aside to free a retry's start that touches the furniture."""
HANDOFF_KEEP = (0.10, 0.25)
"""An Open or a Close plans to the members whose base lies within this distance (m) and heading
(rad) of where the Navigate before it stopped, when there are any (see _planning_region)."""
HANDOFF_SIDEWAYS = 0.02
"""m: of those members, an Open or a Close of a drawer prefers the ones this close to the line
along the base's heading (reached by driving straight; see _planning_region)."""
RETRY_AVOID = (0.3, 0.6)
"""A retry plans to members unlike the failed attempts' goals: not the same approach with the
base within this distance (m) and heading (rad) of theirs (when any such member is left)."""
END_REASONS = (
    "success",
    "timeout",
    "force_limit",
    "object_dropped",
    "progressive_check",
    "planning_failure",
    "unreachable",
    "stopped",
)
"""Why an episode ended; ``info["end_reason"]`` indexes this tuple."""


@dataclasses.dataclass(frozen=True)
class SubtaskStart:
    """One start of a subtask in an episode: its chain ``index``, the episode's retries so far,
    and the failure cause of the attempt a retry started it after (None: the one before
    succeeded)."""

    index: int
    retries: int
    after: str | None


class SequentialTaskEnv(SubtaskEnv):
    """A task's whole chain in one scene; subclasses fix ``task_name_default``.

    ``rules`` maps a subtask type to its rules config or fields (e.g. ``{"navigate":
    {"goal_mode": "point"}}``: the point hand-off); ``reward`` and ``planner`` apply to every
    subtask; ``progressive_thresh`` (m) is how far a placed object may leave its goal;
    ``drop_distance`` (m) how far from the gripper a carried object that is not grasped is
    dropped."""

    task_name_default = ""

    def __init__(
        self,
        *args,
        rules=None,
        goal_mode=None,
        progressive_thresh: float = 0.15,
        drop_distance: float = 0.15,
        max_retries: int = 0,
        teleport: bool = False,
        **kwargs,
    ):
        rules = dict(rules or {})
        unknown = set(rules) - set(RULES)
        if unknown:
            raise ConfigurationError(
                f"rules has unknown subtask type(s) {sorted(unknown)}; keys are subtask types: {', '.join(RULES)}"
            )
        if goal_mode is not None:
            rules["navigate"] = {**dict(rules.get("navigate") or {}), "goal_mode": goal_mode}
        self.rule_configs = {t: from_dict(cls.Config, rules.get(t), f"rules.{t}") for t, cls in RULES.items()}
        if kwargs.get("num_envs", 1) != 1:
            raise ConfigurationError(
                "the sequential task envs run one env per process (num_envs=1): every hand-off builds G_r for "
                "its own live state; run episodes in parallel processes (mpahrl evaluate --workers N)"
            )
        if not progressive_thresh > 0:
            raise ConfigurationError(f"progressive_thresh must be a positive distance (m), got {progressive_thresh!r}")
        self.progressive_thresh = float(progressive_thresh)
        if not drop_distance > 0:
            raise ConfigurationError(f"drop_distance must be a positive distance (m), got {drop_distance!r}")
        self.drop_distance = float(drop_distance)
        if not (isinstance(max_retries, int) and max_retries >= 0):
            raise ConfigurationError(f"max_retries must be an integer >= 0, got {max_retries!r}")
        self.max_retries = max_retries
        self.teleport = bool(teleport)
        self.subtask_type = "navigate"  # every chain begins with a Navigate
        task = kwargs.setdefault("task", self.task_name_default)
        if task != self.task_name_default:
            raise ConfigurationError(f"this env runs {self.task_name_default}, not {task!r}: use its own env id")
        super().__init__(*args, rules=self.rule_configs["navigate"], target=0, **kwargs)

    # --- the chain ------------------------------------------------------------------------------
    def _load_scene(self, options: dict):
        super()._load_scene(options)
        self.chain = self.ctx.task.subtasks
        self.step_cap = (1 + self.max_retries) * sum(self.rule_configs[s.type].horizon for s in self.chain)
        """The most control steps an episode may take: every subtask's horizon, summed (times
        1 + max_retries)."""
        self.pointer = 0
        self.end_reason: str | None = None
        self._placed: list[tuple[str, object, torch.Tensor]] = []
        self._handoff_in_region = torch.ones(1, dtype=torch.bool, device=self.device)
        self._live_q: np.ndarray | None = None
        self._live_X_GO = None
        from mpahrl.ik.arm_kinematics import ArmChain
        from mpahrl.robot.fetch_spec import ARM_JOINTS, TORSO_JOINT

        self._arm_chain = ArmChain(self.fetch_spec)
        self._torso_arm = np.r_[self.fetch_spec.index(TORSO_JOINT), self.fetch_spec.indices(ARM_JOINTS)]

    @property
    def current(self) -> str:
        """The current subtask, e.g. ``"3:pick(chef_can)"``; ``"done"`` after the last."""
        return self.subtask_name(self.pointer) if self.pointer < len(self.chain) else "done"

    @property
    def handoff_in_region(self) -> bool:
        """The current manipulation began with the base inside its live G_r (Navigate: True)."""
        return bool(self._handoff_in_region[0])

    @property
    def attempt(self) -> int:
        """Retries of the current subtask so far (recovery)."""
        return self._retries.get(self.pointer, 0)

    @property
    def placed(self) -> list[str]:
        """Objects placed so far, which the progressive check holds at their goals."""
        return [name for name, _, _ in self._placed]

    @property
    def held_grasp(self):
        """X_GO (gripper_link frame) of the held object as read at the hand-off; None when none."""
        return self._live_X_GO

    def subtask_name(self, index: int) -> str:
        """``"index:type(object or articulation)"`` of subtask ``index`` of the chain."""
        s = self.chain[index]
        what = getattr(s, "object", None) or s.articulation
        return f"{index}:{s.type}" + (f"({what})" if what else "")

    def _prepare(self) -> None:
        super()._prepare()
        self._first = (self.sub, self.region, self.spawn_poses, self.rules)

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        if getattr(self, "_first", None) is not None:  # back to the first Navigate, as prepared
            self.sub, self.region, self.spawn_poses, self.rules = self._first
            self.subtask_type, self.rules_config = "navigate", self.rule_configs["navigate"]
            self.horizon = self.rules_config.horizon
            self._path_cache = self._first_paths
        self.pointer, self.end_reason, self._placed = 0, None, []
        self.planning_failure = None
        self.teleports = 0
        self.ideal_grasp_paths = 0
        """Hand-offs whose zeta had to assume the ideal (upright) grasp: none was found with the real one."""
        self._retries: dict[int, int] = {}
        self._failed_goals: dict[int, list[np.ndarray]] = {}
        """Target index -> the goal configurations (zeta's ends) of its failed attempts."""
        self.retries_used = 0
        self.last_retry: tuple[int, str] | None = None
        """(pointer, cause) of the failure the last retry followed."""
        self.first_failure: tuple[int, str] | None = None
        """(pointer, cause) of the episode's first failure: where it would have ended without recovery."""
        self._live_q, self._live_X_GO = None, None
        self._handoff_in_region[:] = True
        super()._initialize_episode(env_idx, options)
        self._first_paths = self._path_cache
        self.starts: list[SubtaskStart] = []
        """Every subtask start of the episode in order, retries included (one step may hold
        several: a retry whose Navigate is done at once hands on within the step)."""
        if self.teleport:  # the first Navigate too
            self._hand_off(0)
        else:
            self.starts.append(SubtaskStart(0, 0, None))

    def _set_subtask_rules(self, typ: str) -> None:
        self.subtask_type = typ
        self.rules_config = self.rule_configs[typ]
        self.horizon = self.rules_config.horizon
        self.rules = RULES[typ](self, self.sub, self.rules_config)

    def advance(self) -> None:
        """Hand over to the next subtask from the live state (see the module docstring): what a
        success of the current subtask does; tools and tests may call it to skip ahead."""
        if self.sub.type == "place":
            self._placed.append((self.sub.held_object, self.rules.obj, self.rules.goal_position()[0].clone()))
        if self.pointer + 1 >= len(self.chain):
            self.pointer += 1
            return
        self._hand_off(self.pointer + 1)

    def retry(self, cause: str) -> bool:
        """Recovery: after the current subtask failed with ``cause``, start over from the live
        state at the Navigate before it (re-navigate to its G_r of the live scene, re-plan
        zeta), or before the Pick of an object that was dropped on the way; False (nothing
        done) when the subtask has used its ``max_retries`` or ``cause`` is not recoverable."""
        if cause not in RECOVERABLE or self._retries.get(self.pointer, 0) >= self.max_retries:
            return False
        self._retries[self.pointer] = self._retries.get(self.pointer, 0) + 1
        self.last_retry = (self.pointer, cause)
        zeta = self.reference_path(0)
        if zeta is not None and self.sub.type != "navigate":  # remember the grasp that failed
            self._failed_goals.setdefault(self.sub.target.index, []).append(np.asarray(zeta.waypoints[-1]))
        back = self.pointer
        held = self.sub.held_object
        if held is not None and not bool(self.grasped()[0]):  # dropped: pick it up again
            back = max(i for i in range(self.pointer) if self.chain[i].type == "pick" and self.chain[i].object == held)
        if self.chain[back].type != "navigate":
            back -= 1  # every manipulation follows a Navigate
        self.retries_used += 1
        self._hand_off(back, after=cause)
        return True

    def _hand_off(self, index: int, after: str | None = None) -> None:
        """Make subtask ``index`` current, from the live state of the simulation (``after``:
        the failure a retry follows)."""
        if self.teleport and self.chain[index].type == "navigate" and index + 1 < len(self.chain):
            index += 1  # the HAB protocol: no Navigate; the robot is put at a spawn of the next subtask
            self._teleport_for(index)
        self.pointer = index
        self.starts.append(SubtaskStart(index, self.retries_used, after))
        self.sub, state, self.region = self._live_subtask(index)
        if self.region.empty:  # e.g. the object fell where the arm cannot reach it from any base pose
            self.end_reason = "unreachable"
            self._note_failure(index, "unreachable")
            return
        self._live_q = state.robot_q
        self._live_X_GO = self._held_grasp(state) if self.sub.held_object else None
        self._plan_region = self._planning_region()
        self.spawn_poses = state.robot_q[None, :3].copy()
        self._set_subtask_rules(self.sub.type)
        all_envs = torch.arange(self.num_envs, device=self.device)
        self._path_cache = {}
        self.planning_failure = None  # the planner's reason when this subtask's zeta could not be planned
        self._spawn_index[:] = 0
        if self.sub.type != "navigate":
            self._handoff_in_region = self.region.contains(self._base_pose()).to(self.device)
        self._begin_subtask(all_envs, self._spawn_index)

    def _live_subtask(self, index: int):
        """(subtask ``index`` with its target read from the live scene, the SimState read, its
        live G_r); the state is recorded as the subtask's start state."""
        from sims.scenes.subtask_targets import live_target
        from sims.scenes.twin_sync import read_sim_state

        sb = self.scene_builder
        state = read_sim_state(sb.movable_objects, sb.articulations, self.agent.robot)
        sub = self.ctx.resolve(index)
        sub = dataclasses.replace(sub, target=live_target(self.ctx.twin, self.ctx.layout, sub.target, state))
        self.ctx.record_start_state(sub, state)
        return sub, state, self.ctx.live_region(sub, self.region_config)

    def _planning_region(self):
        """The members of G_r that zeta may go to: those that set a held object down upright with
        the real grasp, and, on a retry, those unlike the failed attempts (each when any is left)."""
        from mpahrl.region_goal.held_grasp import placing_members, upright_members
        from mpahrl.robot.fetch_spec import BASE_JOINTS

        region = self.region
        if self._live_X_GO is not None:
            keep = upright_members(region, self._live_X_GO, self._arm_chain, self._torso_arm)
            at_goal = self.sub.target.object_at_goal
            if at_goal is not None:
                base = self.fetch_spec.indices(BASE_JOINTS)
                on = placing_members(region, self._live_X_GO, self._arm_chain, self._torso_arm, base, at_goal[1])
                keep = on if on.any() else keep
            if keep.any():
                region = region.subset(keep, "members that set the held object down upright on its goal")
        failed = self._failed_goals.get(self.sub.target.index)
        if failed and not region.empty:
            keep = ~self._like_failed(region, failed)
            if keep.any():
                region = region.subset(keep, "members unlike the failed attempts")
        if self.sub.type in ("open", "close") and self._live_q is not None and not region.empty:
            # the Navigate chose its goal by the member's own arm (SubtaskContext._scores_goal_arm);
            # the manipulation's target score (the paper's, from the base where it stands) may
            # prefer another member: layout 8's drawer Open drove 0.3 m and turned 4.2 rad to one
            # first, and timed out. Scored the Navigate's way instead, the isolated Open and
            # Close lost 0.1-0.65 of their successes (bench/expert.py).
            keep = _near(region.q[:, :3].astype(np.float64), self._live_q, HANDOFF_KEEP)
            if keep.any():
                region = region.subset(keep, "members at the base the Navigate went to")
                # of those, for a drawer, the ones the base drives to without turning aside: a
                # differential base shifts 5 cm sideways by turning a quarter turn, driving and
                # turning back (measured: layout 9's drawer Close spent 39 steps at it, stopped
                # 3.5 cm off and the hand hit the drawer on the way to its handle). Drawers only:
                # that is where it was measured; a door's Open and Close were not
                joint = self.ctx.layout.fixture(self.sub.articulation).links[0].joint.type
                ahead = _ahead(region.q[:, :3].astype(np.float64), self._live_q, HANDOFF_SIDEWAYS)
                if joint == "prismatic" and ahead.any():
                    region = region.subset(ahead, "members straight ahead of or behind the base")
        return region

    def _note_failure(self, index: int, cause: str) -> None:
        if self.first_failure is None:
            self.first_failure = (index, cause)

    def _teleport_for(self, index: int) -> None:
        """Put the robot at a standard spawn of subtask ``index`` (drawn as the subtask envs draw
        theirs, for the live scene), arm and torso kept, a held object carried along at the grasp
        it has: HAB's teleporting Navigate, for comparison."""
        from mani_skill.utils.structs.pose import Pose
        from sims.scenes.start_state import put

        sub, _, region = self._live_subtask(index)
        rng = np.random.default_rng([int(self._episode_seed[0]) if self._episode_seed is not None else 0, index])
        pose = self.ctx.spawns(sub, "standard", 1, rng, region)[0]
        held = sub.held_object and bool(self.grasped()[0])  # what the hand really holds goes along
        obj = self.scene_builder.movable_objects[sub.held_object] if held else None
        X_GO = self.agent.tcp.pose.inv() * obj.pose if obj is not None else None
        q = self.agent.robot.get_qpos().clone()
        q[:, :3] = torch.as_tensor(pose, dtype=q.dtype, device=q.device)
        self.agent.robot.set_qpos(q)
        self.agent.robot.set_qvel(torch.zeros_like(q))
        self._refresh_kinematics()
        if obj is not None:
            X_WO: Pose = self.agent.tcp.pose * X_GO
            put(obj, torch.arange(1, device=self.device), X_WO.p, X_WO.q)
        self.teleports += 1

    def _like_failed(self, region, failed: list[np.ndarray]) -> np.ndarray:
        """(M,) bool: members of ``region`` like a failed goal: the same approach (from above or
        from the side) with the base within RETRY_AVOID (m, rad) of the failed goal's."""
        _, R = self._arm_chain.forward(region.q[:, self._torso_arm].astype(np.float64))
        down = R[:, 2, 0] < -0.7  # gripper x (the approach) pointing down
        pose = region.member_poses()
        like = np.zeros(region.n_poses, dtype=bool)
        for q in failed:
            _, Rf = self._arm_chain.forward(q[self._torso_arm][None].astype(np.float64))
            like |= (down == (Rf[0, 2, 0] < -0.7)) & _near(pose, q, RETRY_AVOID)
        return like

    def _held_grasp(self, state):
        """X_GO of the object in the hand as the simulation has it (gripper_link frame)."""
        from sims.scenes.twin_sync import sync_twin

        twin = self.ctx.twin
        sync_twin(twin, state, self.sub.held_object)
        X_GO = twin.attached[1]
        twin.detach()
        return X_GO

    def _reference_path(self, k: int):
        """zeta from the robot's live configuration and grasp (the first Navigate: its spawn)."""
        if self._live_q is None:
            return super()._reference_path(k)
        from mpahrl.planning.config import PlannerConfig

        if k not in self._path_cache:
            cfg = (self.planner_config or PlannerConfig()).for_retry(self.attempt)
            q0 = self._live_q
            if (
                self.sub.type == "navigate"
            ):  # the base moves with the arm at rest (a retry may hand over an arm that is out)
                q0 = q0.copy()
                q0[self._torso_arm] = self.fetch_spec.rest_qpos[self._torso_arm]
            res, _ = self.ctx.plan(self.sub, self.spawn_poses[k], self._plan_region, cfg, q0, self._live_X_GO)
            if not res.ok and res.reason == "invalid_start":
                # Navigate: the arm at rest would be in the furniture (an arm left in a fridge by
                # a failed Pick): drive with the arm as it is, and stow it on arrival; a hand
                # resting on the furniture, or a base that stopped a few centimetres off its goal
                # with the arm touching it (layout 8: the upper arm on the fridge's side before
                # the apple's Pick), starts from a base a few centimetres back or aside
                for q1 in self._freed_starts(self._live_q):
                    res, _ = self.ctx.plan(self.sub, q1[:3], self._plan_region, cfg, q1, self._live_X_GO)
                    if res.ok or res.reason != "invalid_start":
                        break
            if not res.ok and self._live_X_GO is not None:  # the real grasp: nothing found; the ideal one
                res, _ = self.ctx.plan(self.sub, self.spawn_poses[k], self.region, cfg, q0, None)
                self.ideal_grasp_paths += res.ok
            if not res.ok:
                self.planning_failure = f"{res.reason}: {getattr(res, 'message', '')}"
            self._path_cache[k] = res if res.ok else None
        return self._path_cache[k]

    @staticmethod
    def _freed_starts(q: np.ndarray):
        """``q``, then ``q`` with the base moved back, left, right, back-left or back-right by
        up to 15 cm: starts for a robot that touches the furniture (zeta then begins a few
        centimetres from the robot, which drives on to zeta's next waypoint)."""
        yield q
        c, s = math.cos(q[2]), math.sin(q[2])
        h = math.sqrt(0.5)
        back, left, right = (-c, -s), (-s, c), (s, -c)
        diagonals = (
            (h * (back[0] + left[0]), h * (back[1] + left[1])),
            (h * (back[0] + right[0]), h * (back[1] + right[1])),
        )
        for d in FREED_START_STEPS:
            for dx, dy in (back, left, right, *diagonals):
                q1 = q.copy()
                q1[0] += d * dx
                q1[1] += d * dy
                yield q1

    def stop(self, reason: str = "stopped") -> bool:
        """The current subtask cannot go on with ``reason`` (one of END_REASONS), e.g. its policy
        cannot act (no reference path for a path-tracking expert): a retry when recovery allows
        one (True), else the episode ends (False)."""
        if reason not in END_REASONS:
            raise ConfigurationError(f"unknown end reason {reason!r}; choose one of {', '.join(END_REASONS)}")
        if self.end_reason is not None:  # already over
            return False
        self._note_failure(self.pointer, reason)
        if self.retry(reason):
            return True
        self.end_reason = reason
        return False

    # --- evaluation -------------------------------------------------------------------------------
    def _progressive_ok(self) -> torch.Tensor:
        ok = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
        for _, obj, goal in self._placed:
            ok &= torch.linalg.norm(obj.pose.p - goal, dim=1) <= self.progressive_thresh
        return ok

    def evaluate(self):
        info = super().evaluate()
        info["subtask_success"], info["subtask_fail"] = info["success"], info["fail"]
        prog = self._progressive_ok()
        info["progressive_ok"] = prog
        info["subtask"] = torch.full((self.num_envs,), self.pointer, dtype=torch.int32, device=self.device)
        typ = MSHAB_TYPE_ID[self.sub.type] if self.pointer < len(self.chain) else DONE_TYPE_ID
        info["subtask_type_id"] = torch.full_like(info["subtask"], typ)
        info["handoff_in_region"] = self._handoff_in_region.clone()
        info["retries"] = torch.full_like(info["subtask"], getattr(self, "retries_used", 0))
        return info

    def _end_cause(self, info: dict) -> str | None:
        if not bool(info["progressive_ok"][0]):
            return "progressive_check"
        if not bool(info["force_ok"][0]):
            return "force_limit"
        if self._dropped(info):
            return "object_dropped"
        if bool(info["horizon_fail"][0]):
            released_on_goal = self.sub.type == "place" and bool(info["obj_at_goal"][0])
            if self.rules.carrying and not bool(info["grasped"][0]) and not released_on_goal:
                return "object_dropped"  # fell or was let go of away from its goal
            return "timeout"
        return None

    def _dropped(self, info: dict) -> bool:
        """The carried object fell or was let go of away from its goal: not grasped, and
        ``drop_distance`` from the TCP (a grasp that reads lost while the object is still in the
        hand does not count), during a Navigate or a Place before the object lies on its goal."""
        if not self.rules.carrying or bool(info["grasped"][0]):  # carrying: a Navigate or a Place
            return False
        if self.sub.type == "place" and bool(info["obj_at_goal"][0]):
            return False
        return bool(torch.linalg.norm(self.rules.obj.pose.p[0] - info["tcp"][0]) > self.drop_distance)

    def step(self, action):
        obs, reward, _, _, info = super().step(action)
        if self.end_reason is None:
            cause = self._end_cause(info)
            if cause is not None:
                self._note_failure(self.pointer, cause)
            if cause is not None and self.retry(cause):
                info = self.get_info()
                obs = self.get_obs(info)
            else:
                self.end_reason = cause
        if self.end_reason is None and bool(info["subtask_success"][0]):
            self.advance()
            if self.pointer >= len(self.chain):
                self.end_reason = "success"
            info = self.get_info()  # the new subtask's view of the same physical state
            obs = self.get_obs(info)
        done = self.end_reason is not None
        success = self.end_reason == "success"
        info["task_success"] = info["success"] = torch.full((1,), success, device=self.device)
        info["fail"] = torch.full((1,), done and not success, device=self.device)
        info["end_reason"] = torch.full((1,), END_REASONS.index(self.end_reason) if done else -1, device=self.device)
        terminated = torch.full((1,), done, device=self.device)
        return obs, reward, terminated, torch.zeros_like(terminated), info

    def get_info(self):
        info = super().get_info()
        info.setdefault("task_success", torch.full((1,), self.end_reason == "success", device=self.device))
        return info

    # --- state ------------------------------------------------------------------------------------
    def get_state_dict(self):
        d = super().get_state_dict()
        d["task"]["pointer"] = self.pointer
        return d

    def set_state_dict(self, state: dict, env_idx: torch.Tensor | None = None):
        """Restore a state of the current subtask (a later or earlier subtask's state would need
        its live hand-off rebuilt: replay the episode's actions from its reset seed instead)."""
        task = state.get("task")
        if task is not None and task.get("pointer", self.pointer) != self.pointer:
            raise NotImplementedError(
                f"the state is of subtask {task['pointer']}, the episode is at {self.pointer}; "
                "replay the episode's actions from its reset seed to reach it"
            )
        super().set_state_dict(state, env_idx)


def _chain_cap(task: str) -> int:
    """Default step cap: each subtask's default horizon summed over the chain (MS-HAB's HEAD
    protocol caps: TidyHouse 7000, SetTable 5600)."""
    from sims.scenes.task_gen import load_embedded_task

    return sum(RULES[s.type].Config().horizon for s in load_embedded_task(0, task).subtasks)


@register_env("mpahrl/SetTable-v0", max_episode_steps=_chain_cap("set_table"))
class SetTableEnv(SequentialTaskEnv):
    task_name_default = "set_table"


@register_env("mpahrl/TidyHouse-v0", max_episode_steps=_chain_cap("tidy_house"))
class TidyHouseEnv(SequentialTaskEnv):
    task_name_default = "tidy_house"


def _ahead(poses: np.ndarray, q: np.ndarray, sideways: float) -> np.ndarray:
    """(M,) bool: base poses (M, 3) within ``sideways`` (m) of the line along the heading of
    the base of ``q``."""
    c, s = np.cos(q[2]), np.sin(q[2])
    return np.abs(-s * (poses[:, 0] - q[0]) + c * (poses[:, 1] - q[1])) <= sideways


def _near(poses: np.ndarray, q: np.ndarray, tol: tuple[float, float]) -> np.ndarray:
    """(M,) bool: base poses (M, 3) within ``tol`` (m, rad) of the base of ``q``."""
    d = np.hypot(poses[:, 0] - q[0], poses[:, 1] - q[1])
    return (d <= tol[0]) & (np.abs(wrap_angle(poses[:, 2] - q[2])) <= tol[1])
