"""Everything a subtask episode of an embedded task needs besides physics: the Drake twin at
the subtask's start state, its IK target and region goal G_r, the robot's start
configuration (arm at rest; carrying the object for Place and for Navigate to a Place), spawns
for the three init modes, and the planning problem from a spawn to G_r.

Navigate subtasks take the region goal of the manipulation subtask that follows them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mpahrl.errors import ConfigurationError
from mpahrl.planning.hierarchical import PlanningProblem
from mpahrl.tasks.schema import SUBTASK_TYPES


@dataclass
class ResolvedSubtask:
    index: int  # position in the task's chain
    type: str  # navigate | pick | place | open | close
    target: object  # the SubtaskTarget of the manipulation subtask (the next one for navigate)
    held_object: str | None
    articulation: str | None


@dataclass
class SubtaskContext:
    layout_index: int
    task_name: str
    layout: object
    task: object
    twin: object
    targets: list = field(default_factory=list)
    _clearance: dict = field(default_factory=dict)
    _regions: dict = field(default_factory=dict)
    _live_regions: dict = field(default_factory=dict)
    """(target index, state digest, target) -> G_r built for a live state, oldest first."""
    _goals: dict = field(default_factory=dict)
    _chain: object = field(default=None, repr=False)  # the robot's ArmChain, made on first use
    _sim: object = None
    """An env of this scene (see bind_sim): start states are then placed in it and recorded."""
    _live: dict = field(default_factory=dict)
    """subtask index -> SimState: the start state read from the simulation (see record_start_state)."""

    @classmethod
    def from_scene(
        cls, sapien_scene, robot_articulation, layout_index: int, task: str, meshcat=None
    ) -> "SubtaskContext":
        from mpahrl.scene.drake_twin import DrakeSceneTwin
        from sims.scenes.layout import make_layout
        from sims.scenes.subtask_targets import subtask_targets
        from sims.scenes.task_gen import load_embedded_task

        L = make_layout(layout_index)
        spec = load_embedded_task(layout_index, task)
        twin = DrakeSceneTwin(sapien_scene, robot_articulation, meshcat=meshcat)
        return cls(layout_index, task, L, spec, twin, subtask_targets(twin, L, spec))

    # --- subtasks ---------------------------------------------------------------------------
    def resolve(self, subtask: int | str) -> ResolvedSubtask:
        """A subtask by chain index (``3``) or by type and occurrence (``pick`` = the first
        pick, ``pick:1`` the second)."""
        chain = self.task.subtasks
        if isinstance(subtask, str) and not subtask.lstrip("-").isdigit():
            typ, _, k = subtask.partition(":")
            if typ not in SUBTASK_TYPES:
                raise ConfigurationError(f"unknown subtask type {typ!r}; choose one of {', '.join(SUBTASK_TYPES)}")
            hits = [i for i, s in enumerate(chain) if s.type == typ]
            k = int(k) if k else 0
            if not 0 <= k < len(hits):
                raise ConfigurationError(f"{self.task.name} has {len(hits)} {typ} subtask(s); asked for number {k}")
            idx = hits[k]
        else:
            idx = int(subtask)
            if not 0 <= idx < len(chain):
                raise ConfigurationError(
                    f"subtask index {idx} is out of range: {self.task.name} has subtasks 0..{len(chain) - 1}"
                )
        s = chain[idx]
        nxt = next((t for t in self.targets if t.index >= idx), None)
        if nxt is None:
            raise ConfigurationError(
                f"subtask {idx} ({s.type}) of {self.task.name} has no manipulation subtask after it"
            )
        held = nxt.held_object if s.type in ("navigate", "place") else None
        art = s.articulation or (s.target or {}).get("articulation")
        return ResolvedSubtask(idx, s.type, nxt, held, art)

    # --- state ------------------------------------------------------------------------------
    def set_state(self, sub: ResolvedSubtask) -> None:
        """The twin at the subtask's start: the state recorded from the simulation when there is
        one (objects placed by earlier subtasks, the pick object where the opened drawer holds
        it), else the task's planned state (articulations as the chain left them); for Place,
        the carried object standing at its goal (where the region goal is built; it is carried
        when planning)."""
        from sims.scenes.subtask_targets import apply_start_state, reset_state
        from sims.scenes.twin_sync import apply_to_twin

        self.twin.detach()
        reset_state(self.twin, self.layout)
        if sub.index not in self._live and self._sim is not None:
            import torch

            from sims.scenes.start_state import place_start_state

            place_start_state(self._sim, self, sub, torch.arange(self._sim.num_envs))
        live = self._live.get(sub.index)
        if live is not None:
            apply_to_twin(self.twin, live)
        apply_start_state(self.twin, sub.target)

    def bind_sim(self, env) -> "SubtaskContext":
        """Take start states from ``env`` (the ManiSkill env whose scene the twin mirrors): the
        first ``set_state`` of a subtask places its start state there and records it, so that
        offline tools (build-paths, plan, benches) build for the state the subtask envs hold."""
        self._sim = env.unwrapped
        return self

    def record_start_state(self, sub: ResolvedSubtask, state) -> bool:
        """Record the simulation's start state of ``sub`` (a SimState; the robot and the carried
        object are left out: they are the planning problem's). Region maps, spawns and paths are
        then built for, and hashed by, this state. Returns True when it changed."""
        state = state.without(sub.held_object)
        state.robot_q = None
        old = self._live.get(sub.index)
        if old is not None and old.digest() == state.digest():
            return False
        self._live[sub.index] = state
        self._clearance.clear()
        self._regions.pop(sub.target.index, None)
        self._goals.pop(sub.target.index, None)
        return True

    def clearance(self, sub: ResolvedSubtask):
        from mpahrl.planning.clearance import ClearanceField
        from mpahrl.scene.footprint import BASE_INSCRIBED_RADIUS, BASE_SLICE_Z
        from mpahrl.scene.footprint import scene_footprints

        held = tuple(sub.target.target.ignore_bodies) if sub.target.type == "place" else ()
        live = self._live.get(sub.index)
        key = (tuple(sorted(sub.target.articulation_qpos.items())), held, live.digest() if live is not None else None)
        if key not in self._clearance:
            self.set_state(sub)
            fps = scene_footprints(self.twin, exclude=held)
            field = ClearanceField(fps)
            field.blocked_layer(self.twin.upright_box_slices(BASE_SLICE_Z), BASE_INSCRIBED_RADIUS)  # built once, here
            self._clearance[key] = field
        return self._clearance[key]

    def region(self, sub: ResolvedSubtask, cache_dir=None, build: bool = True, cfg=None):
        from sims.scenes.region_cache import load_or_build_region

        k = sub.target.index
        if k not in self._regions:
            self.set_state(sub)
            self._regions[k] = load_or_build_region(
                self.twin, self.layout_index, self.task_name, sub.target, cache_dir, cfg, build
            )
        return self._regions[k]

    def live_region(self, sub: ResolvedSubtask, cfg=None):
        """G_r of ``sub`` built in memory for its recorded live start state (a chain's hand-off:
        such states are one-off, so their maps are not written to the cache folder); reused
        while the state's digest, the target and the build config are the same (the last
        LIVE_REGIONS_KEPT). A kept map of the same target in a state that differs in at most
        LIVE_UPDATE_MAX_CHANGED bodies (the next episode's Place, with the earlier objects set
        down a little elsewhere) is updated incrementally instead of rebuilt."""
        from dataclasses import asdict

        from mpahrl.region_goal.builder import RegionBuildConfig, build_region

        cfg = cfg or RegionBuildConfig()
        live = self._live.get(sub.index)
        key = (sub.target.index, live.digest() if live is not None else None, sub.target.target, repr(asdict(cfg)))
        if key not in self._live_regions:
            self.set_state(sub)
            region = self._updated_live_region(sub, live, key, cfg) if live is not None else None
            if region is None:
                region = build_region(self.twin, sub.target.target, cfg)
            while len(self._live_regions) >= LIVE_REGIONS_KEPT:  # the oldest goes
                del self._live_regions[next(iter(self._live_regions))]
            self._live_regions[key] = (live, region)
        return self._live_regions[key][1]

    def _updated_live_region(self, sub: ResolvedSubtask, live, key, cfg):
        """A kept map of ``sub``'s target updated to ``live`` (the twin is in it), or None."""
        from mpahrl.region_goal.incremental import body_spheres, update_region
        from sims.scenes.twin_sync import changed_bodies

        for (idx, _, target, cfg_key), (state, region) in reversed(self._live_regions.items()):
            if (idx, target, cfg_key) != (key[0], key[2], key[3]) or state is None:
                continue
            names = changed_bodies(state, live)
            if not names or len(names) > LIVE_UPDATE_MAX_CHANGED or not all(_in_both(n, state, live) for n in names):
                continue
            after = body_spheres(self.twin, names)
            _apply_bodies(self.twin, state, names)  # where they were, for their old spheres
            before = body_spheres(self.twin, names)
            self.set_state(sub)  # back exactly as a full build would see it
            return update_region(region, self.twin, sub.target.target, before, after, cfg)
        return None

    def start_config(self, sub: ResolvedSubtask):
        """(15-D start configuration with the base at 0, X_GO of the held object). X_GO None:
        the planner picks the grasp that sets the object upright on its goal (its origin at the
        grasped point of the goal's family, see PlanningProblem.held_families); an object whose
        ideal grasp is a fixed transform (a bowl by its rim, see sims.scenes.grasp_points) is
        held at that one."""
        from sims.scenes.grasp_points import ideal_X_GO
        from sims.scenes.layout import object_spec

        q = self.twin.spec.rest_qpos.copy()
        X = ideal_X_GO(object_spec(sub.held_object)) if sub.held_object else None
        if X is None:
            return q, None
        from pydrake.math import RigidTransform

        return q, RigidTransform(X)

    def spawns(self, sub: ResolvedSubtask, init: str, n: int, rng: np.random.Generator, region=None) -> np.ndarray:
        from sims.scenes.spawns import HANDOFF_SHARE, FrontBox, check_init_mode, sample_spawns

        check_init_mode(init, sub.type, sub.articulation)
        self.set_state(sub)
        q0, X_GO = self.start_config(sub)
        door = None
        if init == "door_compartment":
            door = (sub.articulation, sub.target.articulation_qpos[sub.articulation])
        target_xy = np.asarray(sub.target.target.position[:2])
        with self.carrying(sub, q0, X_GO):
            return sample_spawns(
                self.twin,
                self.layout,
                target_xy,
                init,
                n,
                rng,
                q0,
                self.clearance(sub),
                region,
                door,
                radius=NAV_SPAWN_RADIUS if sub.type == "navigate" else None,
                handoff_share=0.0 if sub.type == "navigate" else HANDOFF_SHARE,
                box=FrontBox.of(self.layout.fixture(sub.articulation)) if sub.type in ("open", "close") else None,
            )

    def carrying(self, sub: ResolvedSubtask, q0, X_GO):
        return _Carry(self.twin, sub.held_object, q0, X_GO, sub.target.target.families)

    def goal_configurations(self, sub: ResolvedSubtask, region) -> np.ndarray:
        """(M, nq) goals of the planning problem: the region's members; for Close of a door (and
        the Navigate before it), those from which the base can orbit the hinge while the door
        shuts (see sims.scenes.door_orbit), when there are any; for a Navigate, of those the
        members inside G_r (see RegionGoal.interior), when there are any: a base that stops a
        few centimetres off its goal (a sideways offset is not driven out) is still in G_r.

        Open keeps every member: there the base follows the wrist of the grasp instead, and
        orbit goals measured worse (scripted expert, fridge, 10 seeds: 6 against 8 successes)."""
        q = region.q.astype(np.float64)
        keep = np.ones(len(q), dtype=bool)
        if sub.target.type == "close" and self._is_door(sub.articulation):
            keep = self._orbit_goals(sub, region, q)
        if sub.type == "navigate":
            inner = keep & region.interior()
            keep = inner if inner.any() else keep
        return q if keep.all() else q[keep]

    def _orbit_goals(self, sub: ResolvedSubtask, region, q: np.ndarray) -> np.ndarray:
        """(M,) bool: the members from which the base can orbit the door's hinge (all of them
        when none can)."""
        from sims.scenes.door_orbit import orbit_ok
        from sims.scenes.spawns import BASE_DISC

        cached = self._goals.get(sub.target.index)
        if cached is None or cached[0] is not region:
            j = self.layout.fixture(sub.articulation).links[0].joint
            q_start = sub.target.articulation_qpos.get(sub.articulation, j.lower)
            ok = orbit_ok(
                self.layout,
                sub.articulation,
                q[:, :3],
                q_start,
                j.lower,
                self._field_without_door(sub),
                BASE_DISC + ORBIT_MARGIN,
            )
            cached = self._goals[sub.target.index] = (region, ok if ok.any() else np.ones(len(q), dtype=bool))
        return cached[1]

    def _field_without_door(self, sub: ResolvedSubtask):
        """Clearance field of the subtask's start state without the door's link (it moves along)."""
        from mpahrl.planning.clearance import ClearanceField
        from mpahrl.scene.footprint import scene_footprints

        self.set_state(sub)
        return ClearanceField(
            scene_footprints(self.twin, exclude=(self.layout.fixture(sub.articulation).links[0].name,))
        )

    def _is_door(self, name: str | None) -> bool:
        return name is not None and self.layout.fixture(name).links[0].joint.type == "revolute"

    def goal_rules(self, sub: ResolvedSubtask) -> tuple[str, ...]:
        """Names of the goal sets a reference path of ``sub`` may have been planned to (stored in
        its meta): "orbit" then "orbit-fallback" (all members, when no orbit goal could be
        reached) for Close of a door, "region-arm-max" for a Navigate to a handle (the members
        scored by their own arm's largest joint travel, see _scores_goal_arm), else "region"."""
        if sub.target.type == "close" and self._is_door(sub.articulation):
            return ("orbit", "orbit-fallback")
        return ("region-arm-max",) if self._scores_goal_arm(sub) else ("region",)

    @staticmethod
    def _scores_goal_arm(sub: ResolvedSubtask) -> bool:
        """Whether a Navigate scores its goals by the members' own arm: before an Open or a
        Close, whose 200 steps the arm's way to a member's handle grasp and back can use up
        (measured: the first drawer Open of a SetTable chain timed out in 10 of 20 episodes).
        Before a Pick or a Place the nearest base is kept: arm-scored members made the first
        Pick of TidyHouse on layout 8 time out in 3 of 10 episodes."""
        return sub.type == "navigate" and sub.target.type in ("open", "close")

    def plan(self, sub: ResolvedSubtask, base_pose, region, cfg=None, q_start=None, X_GO=None):
        """(zeta or the PlanningFailure, the goal rule it was planned with) from ``base_pose``:
        to the preferred goals first (see goal_configurations), to every member of the region
        when that fails. ``q_start`` (15-D) and ``X_GO`` (the held object in gripper_link):
        the robot's live configuration and grasp, as a chain hands them over (default: the arm
        at rest, the upright grasp)."""
        from mpahrl.planning.config import PlannerConfig
        from mpahrl.planning.hierarchical import plan

        cfg = cfg or PlannerConfig()
        rules = self.goal_rules(sub)
        self.set_state(sub)
        live = dict(q_start=q_start, X_GO=X_GO)
        res = plan(self.twin, self.problem(sub, base_pose, region, **live), cfg, self.clearance(sub))
        if res.ok or len(rules) == 1:
            return res, rules[0]
        self.set_state(sub)
        fallback = self.problem(sub, base_pose, region, preferred=False, **live)
        return plan(self.twin, fallback, cfg, self.clearance(sub)), rules[1]

    def problem(
        self, sub: ResolvedSubtask, base_pose, region, preferred: bool = True, q_start=None, X_GO=None
    ) -> PlanningProblem:
        """The planning problem from ``base_pose`` to the preferred goals (see goal_configurations),
        or with ``preferred=False`` to every member of ``region``; ``q_start`` / ``X_GO`` as in plan."""
        q0, X_GO0 = self.start_config(sub)
        if q_start is not None:
            q0 = np.asarray(q_start, dtype=np.float64).copy()
        X_GO = X_GO if X_GO is not None else X_GO0
        q0[:3] = base_pose
        allowed = tuple(sub.target.target.ignore_bodies) if sub.type != "navigate" else ()
        goals = self.goal_configurations(sub, region) if preferred else region.q.astype(np.float64)
        goals = self._setting_down_on_goal(sub, goals, X_GO)
        if X_GO is None and sub.held_object:
            goals = self._held_the_same_way(sub, goals, q0)
        return PlanningProblem(
            q0,
            goals,
            base_only=sub.type == "navigate",
            score_goal_arm=self._scores_goal_arm(sub),
            handle=sub.type in ("open", "close"),
            # a straight arm way to an Open's handle; before a Close it measured worse (the
            # drawer Close of SetTable layout 9 timed out twice in 2 of 2 seeds)
            prefer_arm_way=sub.type == "navigate" and sub.target.type == "open",
            allowed_contact=allowed,
            held_object=sub.held_object,
            X_GO=X_GO,
            held_families=tuple(sub.target.target.families) if sub.held_object else (),
            name=self.problem_name(sub),
        )

    def _setting_down_on_goal(self, sub: ResolvedSubtask, goals: np.ndarray, X_GO) -> np.ndarray:
        """The goals of a Place (or the Navigate before it) from which the object, held at the
        fixed grasp ``X_GO``, comes down upright on its goal (all of them when none does, or
        when the grasp is left to the planner)."""
        at_goal = sub.target.object_at_goal
        if X_GO is None or at_goal is None or not len(goals):
            return goals
        from mpahrl.region_goal.held_grasp import placing_configs
        from mpahrl.robot.fetch_spec import ARM_JOINTS, BASE_JOINTS, TORSO_JOINT

        spec = self.twin.spec
        cols = np.r_[spec.index(TORSO_JOINT), spec.indices(ARM_JOINTS)]
        keep = placing_configs(goals, X_GO, self.chain(), cols, spec.indices(BASE_JOINTS), at_goal[1])
        return goals[keep] if keep.any() else goals

    def _held_the_same_way(self, sub: ResolvedSubtask, goals: np.ndarray, q0: np.ndarray) -> np.ndarray:
        """The goals whose grasp family is the one the object is held by at ``q0`` (the family
        nearest the gripper's approach there): an object grasped from above and given an
        upright grasp per goal must not be planned onto a side goal, where it would be set
        down on its side (all of them when none is)."""
        from mpahrl.ik.targets import nearest_family
        from mpahrl.robot.fetch_spec import ARM_JOINTS, TORSO_JOINT

        if not len(goals):
            return goals
        fams = sub.target.target.families
        cols = np.r_[self.twin.spec.index(TORSO_JOINT), self.twin.spec.indices(ARM_JOINTS)]
        _, R = self.chain().forward(np.vstack([q0[cols], goals[:, cols]]))  # base frame: the yaw keeps the family
        held = nearest_family(fams, R[0])
        keep = np.array([nearest_family(fams, Rk) is held for Rk in R[1:]])
        return goals[keep] if keep.any() else goals

    def chain(self):
        """The robot's ArmChain (made on first use)."""
        from mpahrl.ik.arm_kinematics import ArmChain

        if self._chain is None:
            self._chain = ArmChain(self.twin.spec)
        return self._chain

    def problem_name(self, sub: ResolvedSubtask) -> str:
        return f"layout{self.layout_index:02d}/{self.task_name}/{sub.index:02d}_{sub.type}"


LIVE_REGIONS_KEPT = 8
"""Live-state maps kept in memory (a retry or the next episode may meet the same state)."""
LIVE_UPDATE_MAX_CHANGED = 3
"""Most bodies (objects, articulations) that may differ for a kept map to be updated rather
than rebuilt: beyond that most of the map is near something that moved."""


def _in_both(name: str, a, b) -> bool:
    return all(name in s.object_poses or name in s.articulation_qpos for s in (a, b))


def _apply_bodies(twin, state, names) -> None:
    """Put the bodies ``names`` of the twin as ``state`` has them."""
    from sims.scenes.twin_sync import SimState, apply_to_twin

    apply_to_twin(
        twin,
        SimState(
            {n: X for n, X in state.object_poses.items() if n in names},
            {n: q for n, q in state.articulation_qpos.items() if n in names},
        ),
    )


NAV_SPAWN_RADIUS = (1.5, 3.5)
ORBIT_MARGIN = 0.04
"""m of clearance beyond the base disc along a door orbit (see goal_configurations)."""


class _Carry:
    """Context: the held object attached at X_GO with the robot at q0 (no-op without one);
    X_GO None: upright at the point that the grasp family (of ``families``) nearest the
    gripper's approach at q0 holds."""

    def __init__(self, twin, name, q0, X_GO, families=()) -> None:
        self.twin, self.name, self.q0, self.X_GO, self.families = twin, name, q0, X_GO, families

    def __enter__(self):
        if self.name:
            if self.X_GO is None:  # upright at the grasped point, as held at the start configuration
                from mpahrl.planning.hierarchical import attach_upright_at

                attach_upright_at(self.twin, self.name, self.q0, self.families)
            else:
                self.twin.set_robot_q(self.q0, validate=False)
                self.twin.attach(self.name, self.X_GO)
        return self

    def __exit__(self, *exc) -> None:
        if self.name:
            self.twin.detach()
