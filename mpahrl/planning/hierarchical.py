"""Hierarchical planning of the reference path zeta (paper Sec. 3.4 / 4.3, App. B):

1. **target selection**: among goal configurations (the confirmed members of the region goal
   G_r, or the paper's ring candidates) take the best score s = d + w * ||dq_arm||^2 whose goal
   configuration and stage-2 start (goal base, start arm) are both collision-free;
2. **stage 1**, base in SE(2): (x, y, yaw) from the start to the selected base pose, torso and
   arm held at the start configuration (a 2-D clearance field proves most states free): the
   straight edge, else (Navigate) OMPL along the clearance grid's cheapest path, else OMPL; the
   path is then rewritten as turn-in-place / straight-drive edges a differential drive can
   execute; for a Navigate an edge whose rewrite collides is re-planned locally with those
   motions as the search's edges; where that fails (or in a manipulation's short base move) the
   path is kept holonomic (and flagged);
3. **stage 2**, torso + arm: from the start arm to the goal arm with the base at the goal;
4. the concatenated path is **verified** by Drake at fine resolution (1 cm / 1 deg by
   default); the edge that fails it is re-planned alone at the verification resolution
   (``PlannerConfig.segment_repairs`` times), else the whole plan once, and a path that still
   fails is never returned.

Where the hand may touch a scene body (the object to pick, a handle's link: a door's handle
link is the whole panel) that holds only within ``PlannerConfig.contact_radius`` of the goal's
TCP: the stages and the verification treat it as an obstacle elsewhere, so zeta closes on the
handle without sweeping the fingers across the door on the way.

Yaw is planned unwrapped (the goal yaw is moved to within pi of the start), so the base turns
the short way. The search (target selection, both stages, shortcutting) runs inside one budget
of Drake queries (``PlannerConfig.check_budget``), so a seeded plan is the same on any machine
under any load; the fine verification runs to its end. A wall-clock limit
(``time_budget``) is a safety net. Any failure is a
:class:`~mpahrl.planning.reference_path.PlanningFailure` with its reason.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from mpahrl.planning.budget import Budget
from mpahrl.planning.config import PlannerConfig
from mpahrl.planning.grid_path import grid_base_path
from mpahrl.planning.base_motion import split_long_turns, steer, turn_drive_turn
from mpahrl.planning.ompl_stage import ANYTIME, edge_valid, plan_stage
from mpahrl.planning.reference_path import PlannerStats, PlanningFailure, ReferencePath, planning_distance
from mpahrl.planning.validity import ConfigValidity
from mpahrl.planning.verify import verify_path
from mpahrl.robot.fetch_spec import ARM_JOINTS, BASE_JOINTS, PLANNING_JOINTS, TORSO_JOINT
from mpahrl.geometry import wrap_angle


@dataclass
class PlanningProblem:
    """What to plan: from ``start_q`` to one of ``goal_q`` (rows, best first after scoring)."""

    start_q: np.ndarray  # (15,) SAPIEN order
    goal_q: np.ndarray  # (M, 15) candidate goal configurations (e.g. G_r members)
    base_only: bool = False
    """Navigate: only the base moves; the arm stays at its start configuration."""
    score_goal_arm: bool = False
    """Base only: score the goals by their own torso and arm (see _select_goal), not by the
    start arm they all keep."""
    handle: bool = False
    """Open / Close: the goals grasp a handle; scored with ``PlannerConfig.handle_score_weight``."""
    prefer_arm_way: bool = False
    """Base only (a Navigate to an Open's handle): prefer goals whose own arm is reached from the
    start arm in a straight joint-space line (``PlannerConfig.arm_way_candidates``)."""
    allowed_contact: tuple[str, ...] = ()
    """Scene bodies the gripper and fingers may touch (the grasped object, the handle link)."""
    held_object: str | None = None
    X_GO: object | None = None
    """Pose of the held object in gripper_link (a RigidTransform). None: the grasp that leaves
    the object upright with its origin at the grasped point in the selected goal configuration
    (Place: the object stands on its goal), chosen per goal candidate."""
    held_families: tuple = ()
    """With ``X_GO`` None: the grasp families (:class:`mpahrl.ik.targets.ApproachFamily`) of
    the held object; the one nearest a goal's approach puts the object's origin its standoff
    ahead of the TCP (none: at the TCP)."""
    name: str = ""
    meta: dict = field(default_factory=dict)


def plan(
    twin, problem: PlanningProblem, cfg: PlannerConfig = PlannerConfig(), clearance=None
) -> ReferencePath | PlanningFailure:
    """Plan zeta for ``problem`` in ``twin`` (which must be at the subtask's scene state)."""
    from mpahrl.scene.footprint import BASE_INSCRIBED_RADIUS, BASE_SLICE_Z
    from mpahrl.scene.footprint import robot_discs, scene_footprints

    t_start = time.perf_counter()
    budget = Budget.start(cfg.check_budget, cfg.time_budget)
    spec = twin.spec
    stats = PlannerStats(planner=cfg.planner)
    pidx = spec.indices(PLANNING_JOINTS)
    base_i, arm_i = spec.indices(BASE_JOINTS), spec.indices((TORSO_JOINT,) + ARM_JOINTS)

    def fail(reason: str, msg: str) -> PlanningFailure:
        stats.total_s = time.perf_counter() - t_start
        stats.search_work = budget.counter.work
        return PlanningFailure(reason, msg, stats)

    def spent(what: str) -> PlanningFailure:
        if budget.out_of_time():
            return fail("timeout", f"{what} within the {cfg.time_budget:g} s safety net (time_budget)")
        return fail("timeout", f"{what} within the budget of {cfg.check_budget} Drake queries (check_budget)")

    start = np.asarray(problem.start_q, dtype=np.float64)
    goals = np.atleast_2d(np.asarray(problem.goal_q, dtype=np.float64))
    if start.shape != (spec.nq,) or goals.shape[1:] != (spec.nq,) or len(goals) == 0:
        return fail(
            "infeasible_goal",
            f"need a ({spec.nq},) start and (M, {spec.nq}) goals, got {start.shape} and {goals.shape}",
        )
    if not (np.isfinite(start).all() and np.isfinite(goals).all()):
        return fail("invalid_start", "the start or goal configuration holds NaN or inf")

    held = problem.held_object
    if held is not None and problem.X_GO is not None:
        twin.attach(held, problem.X_GO)
    try:
        with twin.allow_gripper_contact(problem.allowed_contact), contextlib.ExitStack() as near_goal:
            if clearance is None:
                from mpahrl.planning.clearance import ClearanceField

                clearance = ClearanceField(scene_footprints(twin, exclude=(held,) if held else ()))
            drake = ConfigValidity(twin, start, np.arange(spec.nq), counter=budget.counter)
            if problem.X_GO is not None or held is None:
                if not drake(start):
                    return fail("invalid_start", "the start configuration is in collision (robot-scene or self)")

            # --- target selection -----------------------------------------------------------------
            t0 = time.perf_counter()
            goal, start_ok = _select_goal(twin, problem, cfg, start, goals, drake, budget, clearance)
            stats.select_s = time.perf_counter() - t0
            if goal is None:
                if start_ok == 0:
                    return fail(
                        "invalid_start",
                        "the start configuration is in collision with the held object in every "
                        "grasp tried (robot-scene or self)",
                    )
                return fail(
                    "infeasible_goal",
                    f"none of the {min(len(goals), cfg.goal_candidates)} best goal configurations "
                    "is collision-free with the start arm and at the goal (empty or blocked region goal)",
                )
            stats.straight_length = float(planning_distance(start[pidx], goal[pidx]))
            zone = _contact_zone(twin, problem, cfg, start, goal, base_i, drake)
            if zone is not None:  # the stages and the verification: the gripper touches only near the goal
                near_goal.enter_context(zone)
                stats.contact_zone = True

            twin.set_robot_q(start, validate=False)
            discs = robot_discs(twin)
            blocked = twin.upright_box_slices(BASE_SLICE_Z)
            fine = min(cfg.verify_step, cfg.verify_step_angle)
            c_fine = dataclasses.replace(cfg, resolution=fine)  # the local repairs' config
            res = cfg.resolution
            for _ in range(2):  # plan; where a repair fails, re-plan once at the verification resolution
                counted: list = []  # this attempt's stage validities, their checks added to stats once
                try:
                    c = dataclasses.replace(cfg, resolution=res)
                    # --- stage 1: base ------------------------------------------------------------------
                    v1 = ConfigValidity(
                        twin, start, base_i, clearance, discs, blocked, BASE_INSCRIBED_RADIUS, counter=budget.counter
                    )
                    counted.append(v1)
                    lo_xy, hi_xy = clearance.box_connecting(~v1.blocked, start, goal, cfg.base_margin)
                    lo = np.r_[lo_xy, min(start[2], goal[2]) - math.pi]
                    hi = np.r_[hi_xy, max(start[2], goal[2]) + math.pi]
                    two_stages = not (problem.base_only or np.allclose(start[arm_i], goal[arm_i]))
                    # anytime planners spend their whole share: leave some for the arm stage
                    share = (0.6 if two_stages else 0.85) if cfg.planner in ANYTIME else 0.9
                    guide = None
                    if cfg.base_grid and problem.base_only:  # Navigate: the clearance grid's path first
                        guide = lambda: grid_base_path(  # noqa: E731
                            clearance, discs, v1.blocked, start[base_i], goal[base_i], lo, hi
                        )
                    s1 = plan_stage(
                        v1,
                        lo,
                        hi,
                        start[base_i],
                        goal[base_i],
                        c,
                        budget.share(share),
                        cfg.seed,
                        budget,
                        guide,
                    )
                    stats.base_s += s1.seconds
                    stats.base_direct = s1.direct
                    stats.base_grid = s1.proposed
                    if s1.path is not None and not budget.out_of_time():
                        fix = _differential_repair(v1, lo, hi, c, budget, cfg.seed + 3) if problem.base_only else None
                        s1.path, stats.base_executable = _executable(s1.path, v1, c.resolution, fix)
                    if s1.path is None or budget.out_of_time():
                        return spent("base stage found no path")
                    # --- stage 2: torso + arm -----------------------------------------------------------
                    mid = start.copy()
                    mid[base_i] = goal[base_i]
                    v2 = ConfigValidity(twin, mid, arm_i, counter=budget.counter)
                    counted.append(v2)
                    lo2, hi2 = _arm_bounds(spec, arm_i, start, goal)
                    if not two_stages:
                        s2p = np.stack([start[arm_i], goal[arm_i]])
                        stats.arm_direct = True
                    else:
                        s2 = plan_stage(
                            v2, lo2, hi2, start[arm_i], goal[arm_i], c, budget.share(0.8), cfg.seed + 1, budget
                        )
                        s2 = _fewer_detours(s2, v2, lo2, hi2, start[arm_i], goal[arm_i], c, budget)
                        stats.arm_s += s2.seconds
                        stats.arm_direct = s2.direct
                        if s2.path is None:
                            return spent("arm stage found no path")
                        s2p = s2.path
                        stats.simplify_s += s2.simplify_s
                        stats.raw_length += s2.raw_length
                    stats.simplify_s += s1.simplify_s
                    stats.raw_length += s1.raw_length

                    # --- verification, and a local repair of the segment that fails it ------------------
                    stages = {"base": (s1.path, v1, lo, hi), "arm": (s2p, v2, lo2, hi2)}
                    for _repair in range(cfg.segment_repairs + 1):
                        wp = _concatenate(start, goal, base_i, arm_i, stages["base"][0], stages["arm"][0])
                        t0 = time.perf_counter()
                        vr = verify_path(
                            twin,
                            wp,
                            cfg.verify_step,
                            cfg.verify_step_angle,
                            budget.deadline,
                            cfg.verify_tolerance,
                            cfg.verify_clearance_skip,
                        )
                        stats.verify_s += time.perf_counter() - t0
                        stats.verify_checks += vr.checks
                        if vr.ok:
                            stats.total_s = time.perf_counter() - t_start
                            stats.search_work = budget.counter.work
                            return ReferencePath(
                                wp, pidx, stats, {"problem": problem.name, "planner_config": cfg.to_dict()}
                            )
                        if vr.first_bad is None:
                            return spent("verification did not finish")
                        stats.repairs += 1
                        name, j = _segment_stage(vr.first_bad, len(stages["base"][0]))
                        path, valid, slo, shi = stages[name]
                        post = None
                        if name == "base":  # the detour is rewritten for the differential drive too

                            def post(sub, valid=valid, slo=slo, shi=shi):
                                fix = (
                                    _differential_repair(valid, slo, shi, c_fine, budget, cfg.seed + 4)
                                    if problem.base_only
                                    else None
                                )
                                sub, ok = _executable(sub, valid, fine, fix)
                                stats.base_executable &= ok
                                return sub

                        repaired = _repair_segment(path, j, valid, slo, shi, c_fine, budget, cfg.seed + 2, post)
                        if repaired is None:
                            break  # the whole plan again, at the verification resolution
                        stages[name] = (repaired, valid, slo, shi)
                    res = fine
                finally:
                    _count(stats, *counted)
            return fail(
                "verification_failed",
                "the path collides between its planning-resolution checks even when "
                "re-planned at the verification resolution",
            )
    finally:
        if held is not None:
            twin.detach()


def joint_travel(path: np.ndarray) -> float:
    """Sum over the path's edges of the largest joint change (a joint-space path's duration at
    a common joint speed)."""
    return float(np.abs(np.diff(path, axis=0)).max(axis=1).sum()) if len(path) > 1 else 0.0


def _fewer_detours(s2, valid, lo, hi, start, goal, cfg: PlannerConfig, budget: Budget):
    """The arm stage ``s2``, or a search with another seed whose path has less joint travel,
    while the best exceeds ``cfg.arm_detour_ratio`` times the straight line's (at most
    ``cfg.arm_retries`` more searches, each within a share of what is left of the budget); the
    seconds of every search are summed."""
    straight = float(np.abs(goal - start).max())
    best, seconds = s2, s2.seconds
    for k in range(cfg.arm_retries):
        if best.path is None or joint_travel(best.path) <= cfg.arm_detour_ratio * straight + 1e-9:
            break
        if budget.exhausted() or budget.out_of_time():
            break
        alt = plan_stage(valid, lo, hi, start, goal, cfg, budget.share(0.3), cfg.seed + 11 + 10 * k, budget)
        seconds += alt.seconds
        if alt.path is not None and joint_travel(alt.path) < joint_travel(best.path):
            best = alt
    best.seconds = seconds
    return best


def _count(stats: PlannerStats, *validities) -> None:
    """Add the checks of a plan attempt's stage validities to ``stats``."""
    for v in validities:
        stats.checks += v.n_drake
        stats.prefilter_free += v.n_prefilter
        stats.prefilter_blocked += v.n_blocked


def _executable(path: np.ndarray, valid, resolution: float, repair=None) -> tuple[np.ndarray, bool]:
    """A base path rewritten as turn-in-place / straight-drive edges (every new edge and corner
    checked at ``resolution``); an edge whose rewrite collides is re-planned by ``repair`` (see
    _differential_repair); where that fails too the holonomic path is kept, still collision-free
    and reward-only, and False returned. Long turns are split."""
    dd, ok = turn_drive_turn(path, edge_ok=lambda a, b: edge_valid(valid, a, b, resolution, end=True), repair=repair)
    return split_long_turns(dd if ok else path), ok


def _differential_repair(valid, lo, hi, cfg: PlannerConfig, budget: Budget, seed: int):
    """``repair(a, b)`` for turn_drive_turn: where no turn-drive-turn of a base edge a -> b is
    collision-free (turning in place onto its line sweeps the arm into the furniture beside a
    pocketed pose), a local search from a to b whose every edge is the differential drive's own
    motion (``base_motion.steer``: turn, drive, turn), checked at ``cfg.resolution``, within
    ``cfg.differential_repair_share`` of the budget left; its motions' states, or None. Planning
    the whole base stage with that motion fails far more often (turning in place is blocked in
    most pocketed states), so it is kept to the edges that need it, and to Navigate (base-only
    problems): a manipulation's short base move repaired that way can take most of its 200
    steps (the expert's Pick from the fridge fell from 0.95 to 0.75), while a Navigate has 500
    and ends where the manipulation must begin."""

    def edge_ok(p: np.ndarray, q: np.ndarray) -> bool:
        return edge_valid(valid, p, q, cfg.resolution, end=True)

    def motion(p: np.ndarray, q: np.ndarray) -> bool:
        return steer(p, q, edge_ok) is not None

    def repair(a: np.ndarray, b: np.ndarray) -> list[np.ndarray] | None:
        if cfg.differential_repair_share <= 0 or budget.exhausted() or not (valid(a) and valid(b)):
            return None
        share = budget.share(cfg.differential_repair_share)  # the search and its shortcuts
        sub = plan_stage(valid, lo, hi, a, b, cfg, share, seed, share, None, motion)
        if sub.path is None:
            return None
        out, cur = [], a
        for q in sub.path[1:]:
            seq = steer(cur, q, edge_ok)
            if seq is None:
                return None
            out += seq
            cur = seq[-1]
        return out

    return repair


def _segment_stage(segment: int, n_base: int) -> tuple[str, int]:
    """The stage (``"base"`` or ``"arm"``) and its edge index of the concatenated path's
    ``segment`` (see _concatenate: the base path's ``n_base`` states, then the arm path's
    after its first)."""
    return ("base", segment) if segment < n_base - 1 else ("arm", segment - (n_base - 1))


def _repair_segment(
    path: np.ndarray, j: int, valid, lo, hi, cfg: PlannerConfig, budget: Budget, seed: int, post=None
) -> np.ndarray | None:
    """``path`` with its edge j -> j+1 (which fails verification between its planning-resolution
    checks) replaced by a path planned at ``cfg.resolution`` (the verification's), or None
    where an end of that edge is itself invalid or no path is found in half the budget left.
    ``post`` (base paths): rewrites the detour (turn-drive-turn); where that ends the detour
    whole turns away from the edge's end yaw, the rest of the path is moved by them too, so
    the unwrapped yaw stays continuous."""
    a, b = path[j], path[j + 1]
    if not (valid(a) and valid(b)):
        return None
    sub = plan_stage(valid, lo, hi, a, b, cfg, budget.share(0.5), seed, budget)
    if sub.path is None:
        return None
    detour, rest = sub.path, path[j + 1 :].copy()
    if post is not None:
        detour = post(detour)
        rest[:, 2] += detour[-1, 2] - b[2]  # 0 or whole turns
    return np.concatenate([path[: j + 1], detour[1:-1], rest])


def _contact_zone(twin, problem: PlanningProblem, cfg: PlannerConfig, start, goal, base_i, drake):
    """The twin's contact zone (``gripper_contact_near``) around the goal's TCP, or None where
    the problem allows no contact (but with the held object), the radius is 0, or the start or
    the stage-2 start (goal base, start arm) touches an allowed body outside it (the old rule
    then holds everywhere)."""
    if cfg.contact_radius <= 0 or not set(problem.allowed_contact) - {problem.held_object}:
        return None  # nothing to touch but what the hand holds
    twin.set_robot_q(goal, validate=False)
    zone = twin.gripper_contact_near(twin.tcp_pose().translation(), cfg.contact_radius)
    mid = start.copy()
    mid[base_i] = goal[base_i]
    with zone:
        return zone if drake(start) and drake(mid) else None


def _select_goal(
    twin,
    problem: PlanningProblem,
    cfg: PlannerConfig,
    start: np.ndarray,
    goals: np.ndarray,
    drake,
    budget: Budget,
    clearance=None,
) -> tuple[np.ndarray | None, int | None]:
    """The best-scoring goal (s = d + w * ||dq_arm||^2, dq_arm from rest; for a base-only
    problem with ``score_goal_arm`` the goal member's own torso and arm, though the goal keeps
    the start arm, and its largest joint travel for ||dq_arm||: the members of a handle's G_r,
    the manipulation after the Navigate moving the arm to the member's configuration and back
    at ~0.04 rad per control step, its slowest joint setting the time) whose
    configuration and stage-2 start
    (goal base, start arm) are collision-free, with the arm at least ``cfg.goal_clearance`` from
    the scene when one of the candidates is (else the best collision-free one); head and
    fingers keep their start values, the
    goal yaw is moved to within pi of the start. Also returns, when the grasp is chosen per
    candidate (held object, X_GO None), how many candidates had a collision-free start."""
    spec = twin.spec
    pidx = spec.indices(PLANNING_JOINTS)
    arm_i = spec.indices((TORSO_JOINT,) + ARM_JOINTS)
    per_grasp = problem.held_object is not None and problem.X_GO is None
    cand = goals.copy()
    keep = np.setdiff1d(np.arange(spec.nq), pidx)
    cand[:, keep] = start[keep]
    if problem.base_only:
        cand[:, arm_i] = start[arm_i]
    cand[:, 2] = start[2] + wrap_angle(cand[:, 2] - start[2])
    d = _goal_distances(problem, cfg, start, cand, clearance)
    scored = goals if problem.score_goal_arm else cand  # cand's arm is the goal's unless base-only
    dev = wrap_angle(scored[:, arm_i] - spec.rest_qpos[arm_i])
    # a member's own arm: the largest joint travel, which sets how long the arm takes to get there
    dq = np.abs(dev).max(axis=1) if problem.score_goal_arm else np.linalg.norm(dev, axis=1)
    start_ok = 0 if per_grasp else None
    fallback, tried = None, 0
    w = cfg.handle_score_weight if problem.handle else cfg.score_weight
    for k in np.argsort(d + w * dq**2, kind="stable")[: cfg.goal_candidates]:
        mid = cand[k].copy()
        mid[arm_i] = start[arm_i]
        if per_grasp:
            attach_upright_at(twin, problem.held_object, cand[k], problem.held_families)
            if not drake(start):
                continue
            start_ok += 1
        if drake(cand[k]) and drake(mid):
            if problem.prefer_arm_way and tried < cfg.arm_way_candidates:
                # a handle's member: prefer one the arm reaches from the start arm in a straight
                # joint-space line (one whose way round the fridge's door the score does not see)
                tried += 1
                if fallback is None:
                    fallback = cand[k]
                if _arm_way_clear(twin, drake, cand[k], goals[k], arm_i, cfg.contact_radius):
                    return cand[k], start_ok
                continue
            if cfg.goal_clearance <= 0 or arm_clearance(twin, cand[k], cfg.goal_clearance) >= cfg.goal_clearance:
                return (fallback if problem.prefer_arm_way and fallback is not None else cand[k]), start_ok
            if fallback is None:  # collision-free but tight: taken when no roomier goal is found
                fallback = cand[k]
        if budget.exhausted():
            break
    if fallback is not None and per_grasp:
        attach_upright_at(twin, problem.held_object, fallback, problem.held_families)
    return fallback, start_ok


ARM_WAY_STEP = 0.05
"""rad: the largest joint step between the states _arm_way_clear checks."""


def _arm_way_clear(twin, drake, q_base: np.ndarray, q_member: np.ndarray, arm_i, radius: float) -> bool:
    """Whether the straight joint-space line from ``q_base``'s torso and arm to the member's
    (at ``q_base``'s base) is collision-free until the TCP comes within ``radius`` of the
    member's TCP (where the hand closes on the handle, as the planner's contact zone allows)."""
    q = q_base.copy()
    q[arm_i] = q_member[arm_i]
    twin.set_robot_q(q, validate=False)
    tcp_goal = twin.tcp_pose().translation()
    a, b = q_base[arm_i], q_member[arm_i]
    n = max(1, math.ceil(float(np.max(np.abs(b - a))) / ARM_WAY_STEP))
    for t in np.arange(1, n + 1) / n:
        q[arm_i] = a + t * (b - a)
        twin.set_robot_q(q, validate=False)
        if np.linalg.norm(twin.tcp_pose().translation() - tcp_goal) <= radius:
            return True
        if not drake(q):
            return False
    return True


CLEARANCE_EXEMPT_LINKS = ("gripper_link", "l_gripper_finger_link", "r_gripper_finger_link")
"""Links whose distance to the scene a goal's clearance does not count: the hand goes right up
to what it grasps (an apple's fingers pass 1 cm over the fridge shelf)."""


def _goal_distances(problem: PlanningProblem, cfg: PlannerConfig, start, cand, clearance) -> np.ndarray:
    """(M,) the score's d from ``start`` to the candidate bases: the straight line, or for a
    base-only problem with ``cfg.goal_distance == "geodesic"`` the way over free floor (cells
    where the base's inscribed disc fits, planning.geodesic.floor_distances) where it exceeds
    the line by more than ``cfg.geodesic_slack``; candidates no such way reaches come after
    every reachable one (straight line + 100 m). A start off free floor keeps the line."""
    d = np.hypot(cand[:, 0] - start[0], cand[:, 1] - start[1])
    if not problem.base_only or cfg.goal_distance != "geodesic" or clearance is None or len(cand) < 2:
        return d
    from mpahrl.planning.geodesic import floor_distances
    from mpahrl.scene.footprint import BASE_INSCRIBED_RADIUS

    geo = floor_distances(clearance, BASE_INSCRIBED_RADIUS - clearance.margin, start[:2], cand[:, :2])
    if np.isnan(geo).all():
        return d
    geo = np.where(np.isfinite(geo), geo, d + 100.0)
    return np.where(geo > d + cfg.geodesic_slack, geo, d)


def arm_clearance(twin, q: np.ndarray, cap: float) -> float:
    """Smallest distance (m, at most ``cap``) from the robot's links, the hand excepted, to the
    scene at configuration ``q`` (collision filters of the twin's current context apply)."""
    twin.set_robot_q(q, validate=False)
    d = [v for (a, _), v in twin.robot_scene_distances(cap).items() if a not in CLEARANCE_EXEMPT_LINKS]
    return min(d, default=cap)


def _concatenate(start, goal, base_i, arm_i, base_path: np.ndarray, arm_path: np.ndarray) -> np.ndarray:
    """Full waypoints: the base path with the start arm, then the arm path at the goal base,
    the base's yaw there as the base path ends it (the goal's, up to whole turns: a base path
    that turned the long way round ends 2 pi from the goal's yaw, and a jump there would read
    as one more full turn to whoever follows zeta's yaw unwrapped)."""
    wp = np.repeat(start[None], len(base_path) + len(arm_path) - 1, axis=0)
    wp[: len(base_path), base_i] = base_path
    wp[len(base_path) :, base_i] = base_path[-1]
    wp[len(base_path) :, arm_i] = arm_path[1:]
    return wp


def attach_upright_at(twin, name: str, q_goal: np.ndarray, families=()) -> None:
    """Attach ``name`` so that at ``q_goal`` it stands upright with its origin at the point the
    grasp family of that approach holds (of ``families``; none: the TCP); the robot is left at
    ``q_goal``."""
    from mpahrl.ik.targets import standoff_at

    twin.detach()
    twin.set_robot_q(q_goal, validate=False)
    twin.attach_upright(name, standoff_at(families, twin.tcp_pose().rotation().matrix()))


def _arm_bounds(spec, arm_i, start, goal) -> tuple[np.ndarray, np.ndarray]:
    """Joint limits of torso + arm; unlimited roll joints get +-pi around start and goal."""
    lo, hi = spec.lower[arm_i].copy(), spec.upper[arm_i].copy()
    cont = ~np.isfinite(lo) | ~np.isfinite(hi)
    lo[cont] = np.minimum(start[arm_i], goal[arm_i])[cont] - math.pi
    hi[cont] = np.maximum(start[arm_i], goal[arm_i])[cont] + math.pi
    return lo, hi
