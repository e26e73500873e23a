"""Reference paths: collision-free in Drake (fine re-check) and in SAPIEN (kinematic replay),
start and goal as asked, typed failures within the budget, seeded determinism, sound 2-D
prefilters, the CLI's statistics/PNG/HTML (rendered in headless Chromium), and offline
paths that are resumable and hash-checked."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mpahrl.planning.config import PlannerConfig, PlannerConfigError
from mpahrl.planning.hierarchical import PlanningProblem, plan
from mpahrl.planning.reference_path import PlanningFailure, ReferencePath
from mpahrl.planning.verify import verify_path
from mpahrl.region_goal.builder import RegionBuildConfig

MPAHRL = [sys.executable, "-m", "mpahrl.cli"]
COARSE = RegionBuildConfig(res=0.1, n_yaw=18)
"""Coarse region maps keep the fixture quick; the planner is the same."""


@pytest.fixture(scope="module")
def planning0(tmp_path_factory):
    from mpahrl.apps.scenes import open_apartment_env
    from sims.scenes.subtask_context import SubtaskContext

    env = open_apartment_env(0)
    u = env.unwrapped
    ctx = SubtaskContext.from_scene(u.scene.sub_scenes[0], u.agent.robot._objs[0], 0, "set_table").bind_sim(env)
    cache = tmp_path_factory.mktemp("regions")
    subs = {n: ctx.resolve(n) for n in ("pick", "close:1", "place", "navigate:3")}
    regions = {n: ctx.region(s, cache, cfg=COARSE) for n, s in subs.items()}
    yield env, ctx, subs, regions
    env.close()


def _plan(ctx, sub, region, spawn, **kw):
    return ctx.plan(sub, spawn, region, PlannerConfig(**kw))[0]


def _spawns(ctx, sub, region, init, n=2, seed=0):
    return ctx.spawns(sub, init, n, np.random.default_rng(seed), region)


@pytest.mark.parametrize(
    "name,init",
    [
        ("pick", "standard"),
        ("pick", "challenging"),
        ("close:1", "door_compartment"),
        ("place", "challenging"),
        ("navigate:3", "standard"),
    ],
)
def test_paths_are_collision_free_and_connect_start_to_goal(planning0, name, init):
    env, ctx, subs, regions = planning0
    sub, region = subs[name], regions[name]
    for spawn in _spawns(ctx, sub, region, init):
        r = _plan(ctx, sub, region, spawn)
        assert r.ok, r.message
        assert isinstance(r, ReferencePath)
        np.testing.assert_allclose(r.start[:3], spawn, atol=1e-12)
        q0, _ = ctx.start_config(sub)
        np.testing.assert_allclose(r.start[3:], q0[3:], atol=1e-12)
        # the goal is a member of G_r: its base pose lies in the region
        g = r.goal.copy()
        g[2] = (g[2] + math.pi) % (2 * math.pi) - math.pi
        assert region.contains(g[None, :3])[0]
        if sub.type != "navigate":
            members = region.q.astype(np.float64)
            pidx = r.planning_index
            d = np.abs(members[:, pidx[3:]] - r.goal[pidx[3:]]).max(axis=1)
            assert d.min() < 1e-5, "the goal arm configuration is a confirmed G_r configuration"
        # an independent, finer Drake re-check (0.5 cm / 0.5 deg), held object attached as planned;
        # the hand touches the grasp target (a handle's whole link) only near the goal's TCP
        ctx.set_state(sub)
        assert r.stats.contact_zone == (sub.type in ("pick", "close")), "Pick / Close: contact only near the grasp"
        ctx.twin.set_robot_q(r.goal, validate=False)
        near = ctx.twin.gripper_contact_near(ctx.twin.tcp_pose().translation(), PlannerConfig().contact_radius)
        with ctx.twin.allow_gripper_contact(ctx.problem(sub, spawn, region).allowed_contact), near:
            if sub.held_object:
                from mpahrl.planning.hierarchical import attach_upright_at

                attach_upright_at(ctx.twin, sub.held_object, r.goal)
            try:
                vr = verify_path(ctx.twin, r.waypoints, 0.005, math.radians(0.5))
            finally:
                ctx.twin.detach()
        assert vr.ok, f"state {vr.bad_q} collides"
        assert r.stats.verify_checks > 0 and r.length > 0


def test_paths_replayed_in_sapien_touch_nothing(planning0):
    """Kinematic replay in PhysX: no robot link penetrates anything but the grasp target."""
    from mpahrl.consistency.scene import SapienSceneProbe
    from mpahrl.scene.drake_twin import canonical_name

    env, ctx, subs, regions = planning0
    u = env.unwrapped
    arts = {canonical_name(a.name): a for a in u.scene.sub_scenes[0].get_all_articulations()}
    grip = ("gripper_link", "l_gripper_finger_link", "r_gripper_finger_link")
    for name, init in (("pick", "challenging"), ("close:1", "door_compartment")):
        sub, region = subs[name], regions[name]
        spawn = _spawns(ctx, sub, region, init, n=1, seed=3)[0]
        r = _plan(ctx, sub, region, spawn)
        assert r.ok, r.message
        for a, q in sub.target.articulation_qpos.items():
            arts[a].set_qpos(np.array([q], dtype=np.float32))
        try:
            probe = SapienSceneProbe.of_env(env)
            allowed = set(sub.target.target.ignore_bodies)
            for q in r.densify(0.03).waypoints:
                hits = {
                    k: s for k, s in probe.contacts(q).items() if s < -1e-4 and not (k[0] in grip and k[1] in allowed)
                }
                assert not hits, f"{name}: SAPIEN contacts {hits} at {q.round(3)}"
        finally:
            for a in sub.target.articulation_qpos:
                arts[a].set_qpos(np.zeros(1, dtype=np.float32))


@pytest.mark.parametrize("planner", ["rrtconnect", "rrtstar"])
def test_a_seeded_plan_is_the_same_on_a_slow_machine(planning0, monkeypatch, planner):
    """The budget counts Drake queries, not seconds: with every query made 0.3 ms slower (a
    loaded machine) the plan is the same path, and the search spent the same work. RRT* is
    anytime: it searches until its path is short enough or the budget is spent, both counted."""
    env, ctx, subs, regions = planning0
    sub, region = subs["close:1"], regions["close:1"]
    spawn = _spawns(ctx, sub, region, "door_compartment", n=1, seed=7)[0]
    a = _plan(ctx, sub, region, spawn, seed=4, planner=planner)
    real = type(ctx.twin).has_collisions

    def slow(self, *args, **kw):
        t = time.perf_counter()
        while time.perf_counter() - t < 3e-4:
            pass
        return real(self, *args, **kw)

    monkeypatch.setattr(type(ctx.twin), "has_collisions", slow)
    b = _plan(ctx, sub, region, spawn, seed=4, planner=planner)
    assert a.ok and b.ok
    assert not (a.stats.base_direct and a.stats.arm_direct)  # a stage searched: the budget mattered
    assert a.stats.total_s < b.stats.total_s
    assert a.stats.search_work == b.stats.search_work > 0
    np.testing.assert_array_equal(a.waypoints, b.waypoints)


def test_infeasible_goal_fails_fast_with_a_reason(planning0):
    env, ctx, subs, regions = planning0
    sub, region = subs["pick"], regions["pick"]
    spawn = _spawns(ctx, sub, region, "standard", n=1)[0]
    ctx.set_state(sub)
    prob = ctx.problem(sub, spawn, region)
    inside_wall = prob.goal_q[:5].copy()
    inside_wall[:, :2] = (4.0, 1.0)  # in the interior wall between the rooms
    t = time.perf_counter()
    r = plan(ctx.twin, PlanningProblem(prob.start_q, inside_wall, name="wall"), PlannerConfig(), ctx.clearance(sub))
    assert isinstance(r, PlanningFailure) and not r.ok
    assert r.reason == "infeasible_goal" and "collision-free" in r.message
    assert time.perf_counter() - t < 1.0  # rejected up front, not by running out the budget
    assert r.stats.search_work < 0.1 * PlannerConfig().check_budget
    with pytest.raises(Exception, match="infeasible_goal"):
        r.raise_error()
    bad_start = prob.start_q.copy()
    bad_start[:2] = (4.0, 1.0)
    r = plan(ctx.twin, PlanningProblem(bad_start, prob.goal_q, name="start"), PlannerConfig(), ctx.clearance(sub))
    assert r.reason == "invalid_start"
    nan = prob.start_q.copy()
    nan[5] = np.nan
    assert (
        plan(ctx.twin, PlanningProblem(nan, prob.goal_q), PlannerConfig(), ctx.clearance(sub)).reason == "invalid_start"
    )


def test_close_of_a_door_plans_to_goals_from_which_the_base_can_orbit_the_hinge(planning0):
    from mpahrl.planning.clearance import ClearanceField
    from sims.scenes.door_orbit import ORBIT_HEADING_TOL, hinge_of, orbit_ok

    env, ctx, subs, regions = planning0
    sub, region = subs["close:1"], regions["close:1"]
    goals = ctx.goal_configurations(sub, region)
    assert 0 < len(goals) < len(region.q)
    hinge, sign = hinge_of(ctx.layout, sub.articulation)
    bearing = np.arctan2(goals[:, 1] - hinge[1], goals[:, 0] - hinge[0])
    assert np.all(
        np.abs((goals[:, 2] - bearing) % math.pi - math.pi / 2) < ORBIT_HEADING_TOL
    )  # lateral axis at the hinge
    # other subtasks plan to every member of their region
    assert len(ctx.goal_configurations(subs["pick"], regions["pick"])) == len(regions["pick"].q)
    # an obstacle on a goal's arc (half way through the door's closing) rules that goal out
    g = goals[:1, :3]
    q_open = sub.target.articulation_qpos[sub.articulation]
    d = sign * (0.0 - q_open) / 2
    c, s_ = math.cos(d), math.sin(d)
    mid = hinge + (g[0, :2] - hinge) @ np.array([[c, s_], [-s_, c]])
    tri = np.array([[0.0, 0.0], [0.1, 0.0], [0.1, 0.1]])
    corners = [hinge - 4.0 + tri, hinge + 4.0 + tri]  # specks that make the field cover the fridge's surroundings
    free = ClearanceField(corners)
    post = ClearanceField(corners + [mid + 0.05 * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]])])
    assert orbit_ok(ctx.layout, sub.articulation, g, q_open, 0.0, free, 0.3)[0]
    assert not orbit_ok(ctx.layout, sub.articulation, g, q_open, 0.0, post, 0.3)[0]
    turned = g.copy()
    turned[0, 2] += math.pi / 4
    assert not orbit_ok(ctx.layout, sub.articulation, turned, q_open, 0.0, free, 0.3)[0]
    # a stored path of this Close planned before the orbit goals (no "goals" in its meta) is stale
    from sims.scenes.path_cache import StalePathError, check_path_meta

    meta = {"robot_hash": "r", "scene_hash": "s", "region_hash": "g", "spawn": [0.0, 0.0, 0.0]}
    with pytest.raises(StalePathError, match="goal set 'region'"):
        check_path_meta(meta, "r", "s", [0.0, 0.0, 0.0], ctx.goal_rules(sub), "g")
    for goals in ctx.goal_rules(sub):
        check_path_meta({**meta, "goals": goals}, "r", "s", [0.0, 0.0, 0.0], ctx.goal_rules(sub), "g")
    check_path_meta(meta, "r", "s", [0.0, 0.0, 0.0], ctx.goal_rules(subs["pick"]), "g")
    with pytest.raises(StalePathError, match="another region goal"):  # e.g. built for another grasp target
        check_path_meta(meta, "r", "s", [0.0, 0.0, 0.0], ctx.goal_rules(subs["pick"]), "other")


def test_a_spent_budget_is_a_typed_failure_that_names_it(planning0):
    """A search that spends its Drake queries fails as a timeout within them (a few queries
    over: the last OMPL motion check finishes); the wall-clock safety net
    ends a plan whose query budget is large, within its seconds."""
    env, ctx, subs, regions = planning0
    sub, region = subs["close:1"], regions["close:1"]
    spawn = _spawns(ctx, sub, region, "door_compartment", n=1, seed=7)[0]
    ctx.set_state(sub)
    problem, clearance = ctx.problem(sub, spawn, region), ctx.clearance(sub)  # set-up is not the planner's budget
    full = plan(ctx.twin, problem, PlannerConfig(), clearance)
    assert full.ok
    r = plan(ctx.twin, problem, PlannerConfig(check_budget=30), clearance)
    assert not r.ok and r.reason == "timeout", r
    assert "30 Drake queries (check_budget)" in r.message
    assert r.stats.search_work < 30 + 100 < full.stats.search_work, (r.stats.search_work, full.stats.search_work)
    t = time.perf_counter()
    r = plan(ctx.twin, problem, PlannerConfig(check_budget=10**9, time_budget=0.02), clearance)
    elapsed = time.perf_counter() - t
    assert not r.ok and r.reason == "timeout" and "safety net (time_budget)" in r.message, r
    assert elapsed < 0.02 + 0.15, elapsed


def test_clearance_skipping_verifies_exactly_as_checking_every_state(planning0):
    """On base-only edges the verification skips states proven free by a checked state's
    clearance; on random base paths (most through furniture) and planned ones, with and
    without the palm's allowance, it finds the same first invalid state as checking every
    state, with fewer queries; the yaw turns the robot about base_link's origin (the axis the
    motion bound assumes)."""
    env, ctx, subs, regions = planning0
    twin = ctx.twin
    rng = np.random.default_rng(5)
    q = twin.spec.rest_qpos.copy()
    q[:3] = (2.0, 2.0, 0.3)
    twin.set_robot_q(q, validate=False)
    X0 = twin.plant.EvalBodyPoseInWorld(twin.plant_context, twin.plant.GetBodyByName("base_link", twin.robot))
    q[2] += 1.0
    twin.set_robot_q(q, validate=False)
    X1 = twin.plant.EvalBodyPoseInWorld(twin.plant_context, twin.plant.GetBodyByName("base_link", twin.robot))
    assert np.allclose(X0.translation(), X1.translation(), atol=1e-9)
    saved = {"skip": 0, "all": 0}
    outcomes = set()
    for name in ("navigate:3", "pick"):
        sub, region = subs[name], regions[name]
        ctx.set_state(sub)
        spawns = _spawns(ctx, sub, region, "standard", n=6, seed=3)
        prob = ctx.problem(sub, spawns[0], region)
        with twin.allow_gripper_contact(prob.allowed_contact if name == "pick" else ()):
            paths = [_plan(ctx, sub, region, sp).waypoints for sp in spawns[:2]]
            for sp in spawns:
                start = np.asarray(ctx.problem(sub, sp, region).start_q, dtype=np.float64)
                for _ in range(5):
                    wp = np.repeat(start[None], 4, axis=0)
                    wp[1:, :2] += np.cumsum(rng.uniform(-0.8, 0.8, (3, 2)), axis=0)
                    wp[1:, 2] += np.cumsum(rng.uniform(-1.5, 1.5, 3))
                    paths.append(wp)
            for wp in paths:
                fast = verify_path(twin, wp, 0.01, math.radians(1))
                slow = verify_path(twin, wp, 0.01, math.radians(1), clearance_skip=False)
                assert (fast.ok, fast.first_bad) == (slow.ok, slow.first_bad)
                assert (fast.bad_q is None) == (slow.bad_q is None)
                if fast.bad_q is not None:
                    np.testing.assert_array_equal(fast.bad_q, slow.bad_q)
                outcomes.add(fast.ok)
                if fast.ok:
                    saved["skip"] += fast.checks
                    saved["all"] += slow.checks
    assert outcomes == {True, False}, "both free and colliding paths were compared"
    assert saved["skip"] < 0.6 * saved["all"], saved


def test_verification_rejects_a_path_through_an_obstacle(planning0):
    env, ctx, subs, regions = planning0
    sub, region = subs["navigate:3"], regions["navigate:3"]
    ctx.set_state(sub)
    q = ctx.twin.spec.rest_qpos.copy()
    a, b = q.copy(), q.copy()
    a[:3], b[:3] = (3.4, 2.0, 0.0), (4.6, 2.0, 0.0)  # straight through the interior wall at x = 4
    res = verify_path(ctx.twin, np.stack([a, b]), 0.01, math.radians(1))
    assert not res.ok and res.first_bad == 0 and 3.5 < res.bad_q[0] < 4.1  # the robot front meets the wall
    r = _plan(ctx, sub, region, _spawns(ctx, sub, region, "standard", n=1)[0])
    assert r.ok
    res = verify_path(ctx.twin, r.waypoints, 0.01, math.radians(1))
    assert res.ok and res.checks >= r.stats.verify_checks - 1


def test_the_base_goes_round_a_wall_by_a_doorway_far_off_the_straight_line(planning0):
    """Start and goal 1.6 m apart on either side of layout 0's interior wall (x = 4), whose
    doorway (y 1.2-1.9) lies 2.6 m off the line between them: the base stage's bounds grow
    until they hold a way round (the box around start and goal grown by 2 m held none and
    the plan timed out)."""
    env, ctx, subs, regions = planning0
    sub = subs["navigate:3"]
    ctx.set_state(sub)
    a = ctx.twin.spec.rest_qpos.copy()
    b = a.copy()
    a[:3], b[:3] = (3.2, 5.0, math.pi / 2), (4.8, 5.0, math.pi / 2)
    r = plan(ctx.twin, PlanningProblem(a, b[None], base_only=True), PlannerConfig(), ctx.clearance(sub))
    assert r.ok, r
    assert r.waypoints[:, 1].min() < 2.0  # through the doorway
    np.testing.assert_allclose(r.waypoints[-1, :2], b[:2], atol=1e-9)
    assert verify_path(ctx.twin, r.waypoints, 0.01, math.radians(1)).ok


def test_a_navigate_scores_its_goals_by_the_way_over_the_floor(planning0):
    """Of two goals, one 1.6 m away straight across layout 0's interior wall (the way round
    through its doorway is ~7 m) and one ~3.5 m away on the start's side, the geodesic score
    takes the near-by-floor one; the straight line (the default) takes the one behind the wall."""
    env, ctx, subs, regions = planning0
    sub = subs["navigate:3"]
    ctx.set_state(sub)
    a = ctx.twin.spec.rest_qpos.copy()
    across = a.copy()
    a[:3], across[:3] = (3.2, 5.0, math.pi / 2), (4.8, 5.0, math.pi / 2)
    field = ctx.clearance(sub)
    way = plan(ctx.twin, PlanningProblem(a, across[None], base_only=True), PlannerConfig(), field)
    assert way.ok, way
    wp = way.waypoints
    side = wp[(wp[:, 0] < 3.7) & (np.hypot(wp[:, 0] - 3.2, wp[:, 1] - 5.0) > 2.5)]
    assert len(side), "the way round passes the start's side of the doorway"
    near = a.copy()
    near[:3] = side[0, :3]
    goals = np.stack([across, near])
    geo = plan(ctx.twin, PlanningProblem(a, goals, base_only=True), PlannerConfig(goal_distance="geodesic"), field)
    straight = plan(ctx.twin, PlanningProblem(a, goals, base_only=True), PlannerConfig(), field)
    assert geo.ok and straight.ok
    np.testing.assert_allclose(geo.waypoints[-1, :2], near[:2], atol=1e-9)
    np.testing.assert_allclose(straight.waypoints[-1, :2], across[:2], atol=1e-9)

    def floor_length(w):
        return float(np.hypot(np.diff(w[:, 0]), np.diff(w[:, 1])).sum())

    assert floor_length(geo.waypoints) < floor_length(straight.waypoints)
    with pytest.raises(PlannerConfigError, match="goal_distance"):
        PlannerConfig(goal_distance="manhattan")


def test_an_open_or_close_weighs_the_arm_travel_by_handle_score_weight(spec):
    """Of a goal 1 cm away whose wrist is flexed 2.4 rad from rest and one 0.5 m away at 1.6 rad,
    the paper's score with w = 0.1 takes the near one; a handle problem (Open / Close, whose arm
    must be back at rest within the horizon) weighs the travel with handle_score_weight."""
    from types import SimpleNamespace

    from mpahrl.planning.budget import Budget
    from mpahrl.planning.hierarchical import _select_goal

    wrist = spec.index("wrist_flex_joint")
    start = spec.rest_qpos.copy()
    near, far = start.copy(), start.copy()
    near[0], near[wrist] = 0.01, start[wrist] - 2.4
    far[0], far[wrist] = 0.5, start[wrist] - 1.6
    goals = np.stack([near, far])
    twin = SimpleNamespace(spec=spec)
    cfg = PlannerConfig()
    for handle, want in ((False, near), (True, far)):
        problem = PlanningProblem(start, goals, handle=handle)
        goal, _ = _select_goal(twin, problem, cfg, start, goals, lambda q: True, Budget.start(100, 10.0))
        np.testing.assert_allclose(goal, want)
    with pytest.raises(PlannerConfigError, match="handle_score_weight"):
        PlannerConfig(handle_score_weight=-1.0)


def test_two_d_prefilters_are_sound(planning0):
    """States proven free are free in Drake; states proven blocked collide in Drake."""
    from mpahrl.planning.validity import ConfigValidity
    from mpahrl.scene.footprint import BASE_INSCRIBED_RADIUS, BASE_SLICE_Z
    from mpahrl.scene.footprint import robot_discs

    env, ctx, subs, regions = planning0
    for name in ("close:1", "place"):
        sub = subs[name]
        ctx.set_state(sub)
        q0, _ = ctx.start_config(sub)
        with ctx.carrying(sub, q0, None):
            ctx.twin.set_robot_q(q0, validate=False)
            v = ConfigValidity(
                ctx.twin,
                q0,
                np.arange(3),
                ctx.clearance(sub),
                robot_discs(ctx.twin),
                ctx.twin.upright_box_slices(BASE_SLICE_Z),
                BASE_INSCRIBED_RADIUS,
            )
            rng = np.random.default_rng(1)
            n_free = n_blocked = 0
            for _ in range(600):
                x = np.array([rng.uniform(0.3, 8.7), rng.uniform(0.3, 5.7), rng.uniform(-math.pi, math.pi)])
                truth = v.drake_valid(v.full(x))
                if v.proven_free(x):
                    n_free += 1
                    assert truth, f"{name}: {x} proven free but collides"
                if v.proven_blocked(x):
                    n_blocked += 1
                    assert not truth, f"{name}: {x} proven blocked but free"
            assert n_free > 100 and n_blocked > 20


def test_the_blocked_grid_tests_each_box_near_it_only_and_gives_the_same_cells():
    """base_blocked_grid (each box on the cells within its reach) equals base_blocked at every
    cell centre of the floor, for boxes turned, off the grid and across its edges; so does
    base_blocked_runs (once per run of equal points) on a pose grid and on shuffled poses."""
    from mpahrl.scene.footprint import base_blocked, base_blocked_grid, base_blocked_runs

    rng = np.random.default_rng(0)
    origin, res, shape = np.array([-1.3, 0.7]), 0.05, (90, 70)
    boxes = np.column_stack(
        [
            rng.uniform(-2.0, 4.5, 40),
            rng.uniform(0.0, 5.0, 40),
            rng.uniform(0.01, 0.6, 40),
            rng.uniform(0.01, 0.6, 40),
            rng.uniform(-math.pi, math.pi, 40),
        ]
    )
    boxes[0] = [20.0, 20.0, 0.3, 0.3, 0.0]  # far off the grid
    xs, ys = origin[0] + res * np.arange(shape[0]), origin[1] + res * np.arange(shape[1])
    centres = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    for radius in (0.05, 0.2313):
        grid = base_blocked_grid(origin, res, shape, boxes, radius)
        assert np.array_equal(grid, base_blocked(centres, boxes, radius).reshape(shape))
        assert 0 < grid.sum() < grid.size
        poses = np.repeat(centres, 4, axis=0)  # 4 yaws per cell, as a G_r grid in C order
        assert np.array_equal(base_blocked_runs(poses, boxes, radius), base_blocked(poses, boxes, radius))
        mixed = poses[rng.permutation(len(poses))[:3000]]
        assert np.array_equal(base_blocked_runs(mixed, boxes, radius), base_blocked(mixed, boxes, radius))
    assert base_blocked_runs(np.zeros((0, 2)), boxes).shape == (0,)


def test_planner_config_errors_are_typed(tmp_path):
    with pytest.raises(PlannerConfigError, match="unknown"):
        PlannerConfig(planner="astar")
    with pytest.raises(PlannerConfigError, match="time_budget"):
        PlannerConfig(time_budget=-1)
    with pytest.raises(PlannerConfigError, match="shortcut_min_gain"):
        PlannerConfig(shortcut_min_gain=-0.1)
    with pytest.raises(PlannerConfigError, match="check_budget must be a whole number"):
        PlannerConfig(check_budget=2.5)
    bad = tmp_path / "p.yaml"
    bad.write_text("planner: rrtconnect\nbudget_s: 3\n")
    with pytest.raises(PlannerConfigError, match="budget_s"):
        PlannerConfig.from_yaml(bad)
    bad.write_text("- a list\n")
    with pytest.raises(PlannerConfigError, match="mapping"):
        PlannerConfig.from_yaml(bad)
    good = tmp_path / "g.yaml"
    good.write_text("planner: rrtstar\ntime_budget: 0.5\n")
    assert PlannerConfig.from_yaml(good).planner == "rrtstar"


def test_reference_path_storage_roundtrip_and_format(tmp_path, spec):
    from mpahrl.planning.reference_path import PlanningError
    from mpahrl.robot.fetch_spec import PLANNING_JOINTS

    q = np.repeat(spec.rest_qpos[None], 3, axis=0)
    q[1:, 0], q[2, 2] = 1.0, 3.0
    p = ReferencePath(q, spec.indices(PLANNING_JOINTS))
    assert p.arc_length[0] == 0 and p.length == pytest.approx(1.0 + 3.0)
    p.save(tmp_path / "p.npz", {"note": "x"})
    back = ReferencePath.load(tmp_path / "p.npz")
    np.testing.assert_array_equal(back.waypoints, p.waypoints)
    assert back.meta["note"] == "x"
    with pytest.raises(PlanningError, match="finite"):
        ReferencePath(np.full((2, 15), np.nan), spec.indices(PLANNING_JOINTS))
    np.savez(
        tmp_path / "old.npz",
        waypoints=q,
        planning_index=spec.indices(PLANNING_JOINTS),
        meta=np.array('{"format": "x"}'),
    )
    with pytest.raises(PlanningError, match="build-paths"):
        ReferencePath.load(tmp_path / "old.npz")


def test_cli_plan_writes_stats_png_and_an_html_page_that_renders(tmp_path):
    import os

    from mpahrl.apps.report import check_page

    env = {**os.environ, "MPAHRL_REGION_DIR": str(tmp_path / "regions"), "MPAHRL_SPAWN_DIR": str(tmp_path / "spawns")}
    out = tmp_path / "plan"
    # a coarse map in the cache makes the CLI skip the full build
    _build_coarse_map(tmp_path / "regions", 0, "set_table", "open")
    p = subprocess.run(
        [*MPAHRL, "plan", "--layout", "0", "--subtask", "open", "--init", "challenging", "--json", "--out", str(out)],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    rep = json.loads(p.stdout.strip().splitlines()[-1])
    assert rep["ok"] and rep["stats"]["total_s"] > 0 and rep["n_waypoints"] >= 2
    assert abs(rep["start_facing_error_deg"] - 180.0) < 1.0
    files = [Path(f) for f in rep["files"]]
    assert all(f.is_file() and f.stat().st_size > 1000 for f in files)
    html = next(f for f in files if f.suffix == ".html")
    shot = tmp_path / "shot.png"
    page = check_page(html, screenshot=shot)  # Playwright: every step has a timeout, no hung browser
    errors = [e for e in page["console_errors"] if "GPU stall" not in e]
    assert not errors and not page["broken_media"], page
    from PIL import Image

    img = np.asarray(Image.open(shot).convert("RGB"))
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50, "the page rendered a blank image"


def test_cli_plan_bad_input_is_a_clear_error(tmp_path):
    p = subprocess.run(
        [*MPAHRL, "plan", "--layout", "0", "--subtask", "fly"], capture_output=True, text=True, timeout=300
    )
    assert p.returncode == 2 and "unknown subtask type 'fly'" in p.stderr and "Traceback" not in p.stderr
    p = subprocess.run(
        [*MPAHRL, "plan", "--layout", "0", "--subtask", "pick", "--init", "door_compartment"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 2 and "door_compartment" in p.stderr and "Traceback" not in p.stderr


def _build_coarse_map(cache: Path, layout: int, task: str, name: str) -> None:
    code = (
        "import sys; from mpahrl.apps.planning import open_context; from mpahrl.region_goal.builder import RegionBuildConfig\n"
        f"env, ctx = open_context({layout}, {task!r}); sub = ctx.resolve({name!r})\n"
        f"ctx.region(sub, {str(cache)!r}, cfg=RegionBuildConfig(res=0.1, n_yaw=18)); env.close()"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=600, capture_output=True)


def test_build_paths_resumes_and_rejects_stale_paths(tmp_path):
    import os

    env = {**os.environ, "MPAHRL_REGION_DIR": str(tmp_path / "regions"), "MPAHRL_SPAWN_DIR": str(tmp_path / "spawns")}
    _build_coarse_map(tmp_path / "regions", 0, "set_table", "pick")
    out = tmp_path / "paths"
    args = [
        *MPAHRL,
        "build-paths",
        "--layout",
        "0",
        "--tasks",
        "set_table",
        "--subtasks",
        "pick",
        "--inits",
        "standard",
        "challenging",
        "--per",
        "2",
        "--out",
        str(out),
    ]
    p = subprocess.run(args, capture_output=True, text=True, env=env, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    files = sorted(out.rglob("*.npz"))
    assert len(files) == 4 and "planned 4 paths" in p.stdout
    meta = ReferencePath.load(files[0]).meta
    assert {"robot_hash", "scene_hash", "spawn", "init"} <= set(meta)
    # resume: all current -> skipped; a stale one (other scene hash) is re-planned
    stale = ReferencePath.load(files[0])
    stale.meta["scene_hash"] = "0" * 64
    stale.save(files[0])
    (out / "layout00" / ".x.npz.partial").write_bytes(b"half")
    p = subprocess.run(args, capture_output=True, text=True, env=env, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "planned 1 paths, skipped 3" in p.stdout
    assert ReferencePath.load(files[0]).meta["scene_hash"] != "0" * 64
    assert not list(out.rglob("*.partial"))


def test_a_stage_whose_start_lies_a_hair_past_its_bounds_still_plans():
    """A live start read from the float32 simulation can lie just past a joint limit (the
    torso 2e-9 m above its upper limit, layout 8's bowl Pick): OMPL gave up on it at once,
    reported as a timeout of the arm stage, in 4 of 10 SetTable chains."""
    from mpahrl.planning.budget import Budget
    from mpahrl.planning.ompl_stage import plan_stage

    def valid(x):  # a wall at |x| < 0.2 from the bottom of the box up to y = 0.8
        return not (abs(x[0]) < 0.2 and x[1] < 0.8)

    lo, hi = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    start, goal = np.array([-0.5, -1.0 - 1e-7]), np.array([0.5, -1.0])
    r = plan_stage(valid, lo, hi, start, goal, PlannerConfig(), Budget.start(2000, 5.0), 0)
    assert r.path is not None and not r.direct, r.reason
    np.testing.assert_array_equal(r.path[0], start)
    np.testing.assert_array_equal(r.path[-1], goal)
    assert r.path[:, 1].max() > 0.8  # over the wall
    assert all(valid(x) for x in r.path)


def test_turn_drive_turn_is_differential_and_avoids_a_blocked_turn():
    """The base rewrite gives turn-in-place / straight-drive edges with the same start and goal,
    and where the smallest turn is blocked (here: sweeping through yaw 0.5 rad) it turns the
    other way round or drives the other way."""
    from mpahrl.planning.base_motion import is_differential, turn_drive_turn

    holonomic = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 0.3], [2.0, 1.0, 1.0]])
    dd, ok = turn_drive_turn(holonomic)
    assert ok and is_differential(dd)
    assert np.allclose(dd[0], holonomic[0]) and np.allclose(dd[-1], holonomic[-1])
    smallest = dd

    def sweeps_blocked_yaw(a, b):  # a turn in place through yaw 0.5 (mod 2 pi) collides
        if np.allclose(a[:2], b[:2]):
            lo, hi = sorted((a[2], b[2]))
            k = math.ceil((lo - 0.5) / (2 * math.pi))
            return not 0.5 + 2 * math.pi * k <= hi
        return True

    assert not all(sweeps_blocked_yaw(a, b) for a, b in zip(smallest[:-1], smallest[1:]))  # the smallest turns collide
    dd, ok = turn_drive_turn(holonomic, edge_ok=sweeps_blocked_yaw)
    assert ok and is_differential(dd)
    assert all(sweeps_blocked_yaw(a, b) for a, b in zip(dd[:-1], dd[1:]))
    assert np.allclose(dd[-1][:2], holonomic[-1][:2])
    assert math.isclose((dd[-1][2] - holonomic[-1][2]) % (2 * math.pi), 0.0, abs_tol=1e-9) or math.isclose(
        (dd[-1][2] - holonomic[-1][2]) % (2 * math.pi), 2 * math.pi, abs_tol=1e-9
    )
    _, ok = turn_drive_turn(holonomic, edge_ok=lambda a, b: False)  # nothing passes: flagged
    assert not ok


def test_turn_drive_turn_takes_the_rewrite_that_turns_least_in_all():
    """Choosing each edge's smallest first turn drives this edge backwards and leaves a
    half-turn onto the goal yaw (4.33 rad in all); driving it forwards turns 1.96 rad. A
    waypoint a few millimetres off the straight drive (a search's mostly-turning edge) is
    dropped instead of being driven to with a turn of its own; a motion that collides is still
    avoided (the next cheapest rewrite is taken)."""
    from mpahrl.planning.base_motion import is_differential, turn_drive_turn

    h = 1.658
    path = np.array([[0.0, 0.0, 0.0], [math.cos(h), math.sin(h), h + 0.3]])
    dd, ok = turn_drive_turn(path)
    assert ok and is_differential(dd)
    assert np.abs(np.diff(dd[:, 2])).sum() == pytest.approx(1.958, abs=1e-6)
    assert np.allclose(dd[-1], path[-1])

    wiggle = np.array([[0.0, 0.0, 0.0], [0.0, 0.004, 1.2], [0.5, 0.003, -0.7], [1.0, 0.0, 0.0]])
    dd, ok = turn_drive_turn(wiggle)
    assert ok and is_differential(dd) and np.allclose(dd[-1], wiggle[-1])
    assert np.abs(np.diff(dd[:, 2])).sum() < 1e-6  # one straight drive

    def no_forward_start(a, b):  # the first drive forwards is blocked at the start
        return not (np.allclose(a[:2], 0.0) and not np.allclose(b[:2], a[:2]) and math.cos(b[2] - h) > 0)

    dd, ok = turn_drive_turn(path, edge_ok=no_forward_start)
    assert ok and is_differential(dd) and np.allclose(dd[-1][:2], path[-1][:2])
    assert all(no_forward_start(a, b) for a, b in zip(dd[:-1], dd[1:]))
    assert np.abs(np.diff(dd[:, 2])).sum() > 4.0  # backwards, then the long turn onto the goal


def test_an_arm_path_that_detours_is_searched_again_and_the_least_travel_kept(monkeypatch):
    """An arm stage whose joint travel exceeds arm_detour_ratio times the straight line's is
    searched again with other seeds (at most arm_retries times) and the path of least travel
    kept; one within the ratio is kept as it is, with no further search."""
    from mpahrl.planning import hierarchical
    from mpahrl.planning.budget import Budget
    from mpahrl.planning.ompl_stage import StageResult

    start, goal = np.zeros(8), np.r_[np.zeros(7), 1.5]
    detour = np.stack([start, np.r_[np.full(7, 1.6), 0.0], np.r_[np.full(7, 1.6), 1.5], goal])
    straight = np.stack([start, goal])
    seeds = []

    def fake_stage(valid, lo, hi, a, b, cfg, budget, seed, plan_budget=None, *args):
        seeds.append(seed)
        return StageResult(straight if seed == 21 else detour, seconds=0.1)

    monkeypatch.setattr(hierarchical, "plan_stage", fake_stage)
    budget = Budget.start(1e6, 60.0)
    first = StageResult(detour, seconds=0.1)
    assert hierarchical.joint_travel(detour) == pytest.approx(4.7)
    got = hierarchical._fewer_detours(first, None, None, None, start, goal, PlannerConfig(seed=0), budget)
    assert got.path is straight and seeds == [11, 21] and got.seconds == pytest.approx(0.3)
    seeds.clear()
    got = hierarchical._fewer_detours(first, None, None, None, start, goal, PlannerConfig(arm_retries=0), budget)
    assert got.path is detour and seeds == []
    got = hierarchical._fewer_detours(StageResult(straight), None, None, None, start, goal, PlannerConfig(), budget)
    assert got.path is straight and seeds == []
    with pytest.raises(PlannerConfigError, match="arm_retries"):
        PlannerConfig(arm_retries=-1)


def test_an_edge_whose_rewrite_collides_is_replanned_as_differential_motions():
    """A sideways base edge out of a pocket where the base cannot turn in place (layout 9's
    Navigate by the open fridge door) has no collision-free turn-drive-turn: it is re-planned
    locally with the differential drive's own motions (drive out, turn, drive, turn, back in)
    instead of leaving the whole base path holonomic; with the repair off it stays flagged."""
    import dataclasses

    from mpahrl.planning.base_motion import is_differential
    from mpahrl.planning.budget import Budget
    from mpahrl.planning.config import PlannerConfig
    from mpahrl.planning.hierarchical import _differential_repair, _executable
    from mpahrl.planning.ompl_stage import edge_valid

    def valid(x):  # within 0.3 m of either end the base cannot turn more than 0.3 rad off yaw 0
        pocket = min(np.hypot(x[0], x[1]), np.hypot(x[0], x[1] - 1.0)) < 0.3
        return not (pocket and abs(math.remainder(x[2], 2 * math.pi)) > 0.3) and -2 < x[0] < 2 and -2 < x[1] < 3

    holonomic = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    assert edge_valid(valid, holonomic[0], holonomic[1], 0.02, end=True)  # the search's edge is free
    lo, hi = np.array([-2.0, -2.0, -math.pi]), np.array([2.0, 3.0, math.pi])
    cfg = PlannerConfig(resolution=0.02)
    kept, ok = _executable(holonomic, valid, cfg.resolution, None)
    assert not ok and np.array_equal(kept, holonomic)  # no repair: holonomic, flagged
    fix = _differential_repair(valid, lo, hi, cfg, Budget.start(1e9, 30.0), seed=0)
    dd, ok = _executable(holonomic, valid, cfg.resolution, fix)
    assert ok and is_differential(dd, tol=1e-6)
    np.testing.assert_allclose(dd[0], holonomic[0])
    np.testing.assert_allclose(dd[-1][:2], holonomic[-1][:2], atol=1e-9)
    assert abs(math.remainder(dd[-1][2] - holonomic[-1][2], 2 * math.pi)) < 1e-9
    assert all(edge_valid(valid, a, b, cfg.resolution, end=True) for a, b in zip(dd[:-1], dd[1:]))
    off = _differential_repair(
        valid, lo, hi, dataclasses.replace(cfg, differential_repair_share=0.0), Budget.start(1e9, 30.0), 0
    )
    assert not _executable(holonomic, valid, cfg.resolution, off)[1]


def test_the_last_edge_and_the_goal_turn_are_chosen_together():
    """Driving the last edge backwards needs the smaller first turn but leaves a 2.5 rad turn at
    a goal where only small turns are free; driving it forwards ends near the goal yaw. The
    rewrite takes the forward drive (it used to take the backward one and flag the path)."""
    from mpahrl.planning.base_motion import is_differential, turn_drive_turn
    from mpahrl.planning.ompl_stage import edge_valid

    goal = np.array([-1.0, 0.0, math.pi])

    def valid(x):  # within 0.3 m of the goal the yaw must stay near pi or near 0: no turning there
        near = np.hypot(x[0] - goal[0], x[1] - goal[1]) < 0.3
        yaw = abs(math.remainder(x[2], 2 * math.pi))
        return not near or yaw > math.pi - 0.7 or yaw < 0.2

    holonomic = np.array([[0.0, 0.0, 0.3], goal])  # heading pi; backwards means yaw 0 (0.3 away)
    dd, ok = turn_drive_turn(holonomic, edge_ok=lambda a, b: edge_valid(valid, a, b, 0.02, end=True))
    assert ok and is_differential(dd)
    assert all(edge_valid(valid, a, b, 0.02, end=True) for a, b in zip(dd[:-1], dd[1:]))
    np.testing.assert_allclose(dd[-1][:2], goal[:2], atol=1e-9)


def test_a_turn_drive_turn_corner_that_collides_is_never_taken():
    """The rewrite's corners (the drive's end at the drive's heading) are states the search
    never checked: the edge check takes its end state too (measured: layout 1's apple Place
    ended its drive 0.3 mm inside a chair, and its verification failed twice)."""
    from mpahrl.planning.base_motion import turn_drive_turn
    from mpahrl.planning.ompl_stage import edge_valid

    def valid(x):  # only the forward drive's corner (1, 0, yaw 0) collides
        return not (np.hypot(x[0] - 1.0, x[1]) < 0.02 and abs(math.remainder(x[2], 2 * math.pi)) < 0.05)

    holonomic = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, math.pi / 2]])
    assert valid(holonomic[0]) and valid(holonomic[1])
    dd, ok = turn_drive_turn(holonomic, edge_ok=lambda a, b: edge_valid(valid, a, b, 0.1, end=True))
    assert ok and all(valid(q) for q in dd)
    np.testing.assert_allclose(dd[-1][:2], holonomic[-1][:2])
    assert abs(math.remainder(dd[-1][2] - holonomic[-1][2], 2 * math.pi)) < 1e-9
    blind, _ = turn_drive_turn(holonomic, edge_ok=lambda a, b: edge_valid(valid, a, b, 0.1))
    assert not all(valid(q) for q in blind)  # interior states alone miss the corner


def test_the_edge_that_fails_verification_is_repaired_alone():
    """An edge that grazes an obstacle between its planning-resolution checks is re-planned
    alone at the verification resolution (the rest of the path kept), and the concatenated
    path's failing segment is mapped to its stage's edge."""
    from mpahrl.planning.budget import Budget
    from mpahrl.planning.hierarchical import _concatenate, _repair_segment, _segment_stage
    from mpahrl.planning.ompl_stage import edge_states

    def valid(x):  # a 5 mm slab at x in [0.505, 0.51], |y| < 0.2: the 3 cm checks of (0,0)->(1,0) miss it
        return not (0.505 <= x[0] <= 0.51 and abs(x[1]) < 0.2)

    path = np.array([[-0.5, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 0.5]])
    assert all(valid(x) for x in edge_states(path[1], path[2], 0.03))
    assert not all(valid(x) for x in edge_states(path[1], path[2], 0.001))
    lo, hi = np.array([-1.0, -1.0]), np.array([2.0, 1.0])
    cfg = PlannerConfig(resolution=0.001)
    fixed = _repair_segment(path, 1, valid, lo, hi, cfg, Budget.start(50000, 30.0), 0)
    assert fixed is not None
    np.testing.assert_array_equal(fixed[:2], path[:2])
    np.testing.assert_array_equal(fixed[-2:], path[-2:])
    assert all(valid(x) for a, b in zip(fixed[:-1], fixed[1:]) for x in edge_states(a, b, 0.001))
    inside = path.copy()
    inside[2] = [0.507, 0.0]  # an end of the edge is itself invalid: no local repair
    assert _repair_segment(inside, 1, valid, lo, hi, cfg, Budget.start(50000, 30.0), 0) is None

    base, arm = (
        np.array([[0.0, 0, 0], [1, 0, 0], [1, 0, 1], [2, 0, 1]]),
        np.array([np.zeros(8), np.ones(8), 2 * np.ones(8)]),
    )
    base_i, arm_i = np.arange(3), np.arange(3, 11)
    start, goal = np.zeros(15), np.zeros(15)
    goal[base_i], goal[arm_i] = base[-1], arm[-1]
    wp = _concatenate(start, goal, base_i, arm_i, base, arm)
    for i in range(len(wp) - 1):
        name, j = _segment_stage(i, len(base))
        stage, cols = (base, base_i) if name == "base" else (arm, arm_i)
        np.testing.assert_array_equal(wp[i][cols], stage[j])
        np.testing.assert_array_equal(wp[i + 1][cols], stage[j + 1])


def test_a_long_way_turn_is_split_so_every_reader_turns_the_checked_way():
    """turn_drive_turn turns the long way round where the short way is blocked, and the planner
    checked that edge moving linearly in yaw; verification and zeta(t) interpolate along the
    short way, so an edge of more than pi is cut into pieces under pi along the checked line
    (this was the systematic verification failure of the fridge Open, challenging, layout 0)."""
    from mpahrl.geometry import wrap_angle
    from mpahrl.planning.base_motion import is_differential, split_long_turns
    from mpahrl.planning.reference_path import interpolate

    path = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 4.9], [1.0 * math.cos(4.9), math.sin(4.9), 4.9]])
    out = split_long_turns(path)
    assert np.allclose(out[0], path[0]) and np.allclose(out[-1], path[-1]) and is_differential(out)
    assert np.all(np.abs(np.diff(out[:, 2])) <= math.pi / 2 + 1e-12)
    # the short-way reading of the split path sweeps the yaws the linear (checked) edge sweeps
    swept = np.concatenate(
        [interpolate(a, b, np.linspace(0, 1, 9)[:, None], 2)[:, 2] for a, b in zip(out[:-1], out[1:])]
    )
    assert swept.min() >= -1e-9 and swept.max() == pytest.approx(4.9) and np.all(np.diff(swept) >= -1e-9)
    unsplit = interpolate(path[0], path[1], np.linspace(0, 1, 50)[:, None], 2)[:, 2]
    assert unsplit.min() == pytest.approx(wrap_angle(4.9))  # read the short way, the unsplit edge turns backwards
    assert len(split_long_turns(path[[0, 2]] * [1, 1, 0])) == 2  # nothing to split: unchanged


def test_the_arm_stage_keeps_the_yaw_the_base_path_ends_with():
    """A base path that turned the long way round ends 2 pi from the goal's yaw (the same
    heading); the arm stage's waypoints keep the base path's end, so nothing that follows
    zeta's yaw unwrapped (the scripted expert) turns once more round on arrival (it did, beside
    the open fridge door, and the arm swept into it)."""
    from mpahrl.planning.hierarchical import _concatenate

    start = np.zeros(15)
    goal = np.zeros(15)
    goal[:3] = [1.0, 0.0, 0.611 - 2 * math.pi]
    goal[3] = 0.3
    base_i, arm_i = np.array([0, 1, 2]), np.array([3, 5, 7])
    base_path = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.611]])
    arm_path = np.stack([start[arm_i], goal[arm_i]])
    wp = _concatenate(start, goal, base_i, arm_i, base_path, arm_path)
    assert np.all(np.abs(np.diff(wp[:, 2])) < math.pi)
    assert np.allclose(wp[-1, :2], goal[:2]) and math.isclose(math.cos(wp[-1, 2] - goal[2]), 1.0)
    assert np.allclose(wp[-1, arm_i], goal[arm_i])


def test_a_goal_clearance_prefers_a_roomier_goal_and_falls_back_to_the_best(planning0):
    """With ``goal_clearance`` the planner passes over best-scoring goals whose arm comes closer
    than that to the scene; when no candidate is that clear it takes the best collision-free
    goal, the one it takes without the option."""
    from mpahrl.planning.hierarchical import arm_clearance

    env, ctx, subs, regions = planning0
    sub, region = subs["pick"], regions["pick"]
    spawn = _spawns(ctx, sub, region, "standard", n=1)[0]
    plain = _plan(ctx, sub, region, spawn)
    roomy = _plan(ctx, sub, region, spawn, goal_clearance=0.02)
    unreachable = _plan(ctx, sub, region, spawn, goal_clearance=1.0)
    assert plain.ok and roomy.ok and unreachable.ok
    ctx.set_state(sub)
    with ctx.twin.allow_gripper_contact(sub.target.target.ignore_bodies):
        gap_plain = arm_clearance(ctx.twin, plain.waypoints[-1], 0.05)
        gap_roomy = arm_clearance(ctx.twin, roomy.waypoints[-1], 0.05)
    assert gap_roomy >= 0.02 and gap_roomy >= gap_plain
    assert np.allclose(unreachable.waypoints[-1], plain.waypoints[-1])
    with pytest.raises(PlannerConfigError, match="goal_clearance"):
        PlannerConfig(goal_clearance=-0.01)


def test_a_navigate_goes_to_the_member_whose_own_arm_is_nearest_rest(planning0):
    """A Navigate to a handle: its goals are the members of the Close's G_r. The target score
    s = d + w dq^2 counts each member's own torso and arm (the manipulation moves the arm there
    and back, most of its horizon), dq its largest joint travel from rest (which sets how long
    that takes), not the start arm every base-only goal keeps: the base goes a little further
    to a member that needs less arm travel."""
    from mpahrl.geometry import wrap_angle
    from mpahrl.robot.fetch_spec import ARM_JOINTS, TORSO_JOINT

    env, ctx, subs, regions = planning0
    sub, region = subs["navigate:3"], regions["navigate:3"]
    spec = ctx.twin.spec
    arm = spec.indices((TORSO_JOINT,) + ARM_JOINTS)
    spawn = _spawns(ctx, sub, region, "standard", n=1)[0]
    res = _plan(ctx, sub, region, spawn)
    assert res.ok
    q = region.q.astype(np.float64)
    end = res.waypoints[-1]
    d_end = np.hypot(q[:, 0] - end[0], q[:, 1] - end[1]) + np.abs(wrap_angle(q[:, 2] - end[2]))
    chosen = int(np.argmin(d_end))
    assert d_end[chosen] < 1e-6  # zeta ends on a member's base pose
    dq = np.abs(wrap_angle(q[:, arm] - spec.rest_qpos[arm])).max(axis=1)
    d = np.hypot(q[:, 0] - spawn[0], q[:, 1] - spawn[1])
    nearest = int(np.argmin(d))
    score = d + PlannerConfig().score_weight * dq**2
    assert int(np.sum(score < score[chosen] - 1e-9)) == 0  # the best-scoring member is free here
    assert dq[chosen] < dq[nearest] and d[chosen] > d[nearest]  # further for the base, less arm travel


def test_a_navigate_to_a_handle_prefers_a_member_the_arm_reaches_straight(planning0):
    """Of the best-scoring members of an Open handle's G_r, the Navigate takes the first whose arm
    the manipulation can move there from rest in a straight joint-space line (clear of the
    scene until the hand is at the handle): the score treats every arm move as straight. Here
    the best member's straight line is made to collide (a validity that refuses its middle):
    the second is taken; with ``arm_way_candidates=0`` the best; with neither clear, the best."""
    from mpahrl.planning.budget import Budget
    from mpahrl.planning.hierarchical import _select_goal
    from mpahrl.planning.validity import ConfigValidity
    from mpahrl.robot.fetch_spec import ARM_JOINTS, TORSO_JOINT

    env, ctx, subs, regions = planning0
    sub, region = subs["navigate:3"], regions["navigate:3"]
    spec = ctx.twin.spec
    arm = spec.indices((TORSO_JOINT,) + ARM_JOINTS)
    spawn = _spawns(ctx, sub, region, "standard", n=1)[0]
    problem = dataclasses.replace(ctx.problem(sub, spawn, region), prefer_arm_way=True)  # as before an Open
    ctx.set_state(sub)
    cfg = PlannerConfig(arm_way_candidates=8)  # the default
    real = ConfigValidity(ctx.twin, problem.start_q, np.arange(spec.nq))
    best, _ = _select_goal(
        ctx.twin,
        problem,
        dataclasses.replace(cfg, arm_way_candidates=0),
        problem.start_q,
        problem.goal_q,
        real,
        Budget.start(1e9, 60.0),
    )
    from mpahrl.geometry import wrap_angle

    off = np.abs(problem.goal_q[:, :2] - best[:2]).sum(axis=1) + np.abs(wrap_angle(problem.goal_q[:, 2] - best[2]))
    k_best = int(np.argmin(off))
    assert off[k_best] < 1e-9
    member = problem.goal_q[k_best]
    rest = problem.start_q[arm]

    def blocking(members):
        def valid(q):  # a wall across the middle of each blocked member's straight arm line
            for m in members:
                v = m[arm] - rest
                t = float((q[arm] - rest) @ v / (v @ v))
                if 0.3 < t < 0.7 and np.allclose(q[arm], rest + t * v, atol=1e-6):
                    return False
            return real(q)

        return valid

    def chosen(valid, **kw):
        g, _ = _select_goal(
            ctx.twin,
            problem,
            dataclasses.replace(cfg, **kw),
            problem.start_q,
            problem.goal_q,
            valid,
            Budget.start(1e9, 60.0),
        )
        return g

    assert chosen(real) is not None and np.allclose(chosen(real), best)  # its way is clear: kept
    other = chosen(blocking([member]))
    assert not np.allclose(other[:3], best[:3])  # another member, its arm line clear
    np.testing.assert_allclose(chosen(blocking([member]), arm_way_candidates=0), best)
    np.testing.assert_allclose(chosen(blocking(list(problem.goal_q)), arm_way_candidates=3), best)
    with pytest.raises(PlannerConfigError, match="arm_way_candidates"):
        PlannerConfig(arm_way_candidates=-1)
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(PlannerConfigError, match="differential_repair_share"):
            PlannerConfig(differential_repair_share=bad)


def _room_with_a_doorway():
    """A 4 m room split by a wall at x = 2 with a 0.9 m doorway at 3.0 < y < 3.9."""
    from mpahrl.planning.clearance import ClearanceField

    def box(x0, y0, x1, y1):
        return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)

    walls = [box(1.9, -0.5, 2.1, 3.0), box(1.9, 3.9, 2.1, 4.5), box(-0.5, -0.5, 4.5, -0.3), box(-0.5, 4.3, 4.5, 4.5)]
    walls += [box(-0.5, -0.5, -0.3, 4.5), box(4.3, -0.5, 4.5, 4.5)]
    return ClearanceField(walls)


def test_a_first_solution_search_restarts_with_doubling_attempts_inside_its_budget(monkeypatch):
    """RRT-Connect's run time on a narrow passage is heavy-tailed (one fridge Close's arm
    stage: 1.7 k to over 10 k queries over six seeds): a search restarts with a fresh tree and
    another seed after ``restart_work`` queries without a solution, each attempt twice as long,
    the last taking what is left, and never spends more than its budget; so does an anytime
    planner until its first solution."""
    from mpahrl.planning import ompl_stage
    from mpahrl.planning.budget import Budget

    attempts = []
    real = ompl_stage._ompl_attempt

    def counted(valid, lo, hi, start, goal, cfg, budget, seed, first_by, edge=None):
        attempts.append((seed, (budget.limit if first_by is None else first_by) - budget.counter.work))
        return real(valid, lo, hi, start, goal, cfg, budget, seed, first_by, edge)

    monkeypatch.setattr(ompl_stage, "_ompl_attempt", counted)

    def checker(budget, gap):
        def valid(x):  # a wall at |x| < 0.05 with a slot of width ``gap`` at y = 0.5
            budget.counter.drake += 1
            return not (abs(x[0]) < 0.05 and not (0.5 < x[1] < 0.5 + gap))

        return valid

    lo, hi = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    start, goal = np.array([-0.6, -0.6]), np.array([0.6, 0.6])
    cfg = PlannerConfig(restart_work=30.0, shortcut_rounds=0)
    budget = Budget.start(20000, 60.0)
    r = ompl_stage.plan_stage(checker(budget, 0.02), lo, hi, start, goal, cfg, budget, 3)
    assert r.path is not None, r.reason
    assert len(attempts) >= 2  # 30 queries cannot find a 2 cm slot
    assert len({seed for seed, _ in attempts}) == len(attempts)
    grants = [w for _, w in attempts[:-1]]
    assert grants[0] == pytest.approx(30.0) and all(b == pytest.approx(2 * a) for a, b in zip(grants, grants[1:]))
    crosses = [a for a, b in zip(r.path[:-1], r.path[1:]) if a[0] * b[0] < 0]
    assert crosses and budget.counter.work <= budget.limit

    attempts.clear()  # no way through: every attempt fails, the last spends what is left, no more
    sealed = Budget.start(3000, 60.0)
    r = ompl_stage.plan_stage(checker(sealed, 0.0), lo, hi, start, goal, cfg, sealed, 3)
    assert r.path is None and r.reason == "checks"
    assert len(attempts) >= 4 and attempts[-1][1] < 2 * attempts[-2][1]
    assert sealed.limit <= sealed.counter.work <= sealed.limit + 5

    attempts.clear()  # an anytime planner restarts too until it has a solution, then keeps its tree
    star = Budget.start(20000, 60.0)
    r = ompl_stage.plan_stage(
        checker(star, 0.02), lo, hi, start, goal, dataclasses.replace(cfg, planner="rrtstar"), star, 3
    )
    assert r.path is not None and len(attempts) >= 2
    assert all(abs(x[0]) >= 0.05 or 0.5 < x[1] < 0.52 for x in r.path)

    attempts.clear()  # restart_work 0: one attempt with the whole budget
    one = Budget.start(3000, 60.0)
    ompl_stage.plan_stage(checker(one, 0.0), lo, hi, start, goal, dataclasses.replace(cfg, restart_work=0.0), one, 3)
    assert len(attempts) == 1


def test_the_grid_guide_goes_through_the_doorway_and_saves_the_search():
    """Navigate's first try: the clearance grid's cheapest path round a wall, followed with the
    real validity, replaces a sampling search that must find the doorway (fewer checks)."""
    from mpahrl.planning.budget import Budget
    from mpahrl.planning.grid_path import grid_base_path
    from mpahrl.planning.ompl_stage import plan_stage

    field = _room_with_a_doorway()
    discs = np.array([[0.0, 0.0, 0.3]])
    calls = [0]

    def valid(x):  # a disc robot of radius 0.3
        calls[0] += 1
        return bool(field.clearance(np.asarray(x[:2]))[0] >= 0.3)

    start, goal = np.array([1.0, 0.6, 0.0]), np.array([3.0, 0.6, math.pi / 2])
    lo, hi = np.array([-0.5, -0.5, -math.pi]), np.array([4.5, 4.5, 2 * math.pi])
    guide = grid_base_path(field, discs, None, start, goal, lo[:2], hi[:2])
    assert guide is not None
    np.testing.assert_array_equal(guide[0], start)
    np.testing.assert_array_equal(guide[-1], goal)
    assert guide[:, 1].max() > 3.0  # through the doorway, not the wall
    assert len(guide) <= 12  # the cell path simplified to its corners
    cfg = PlannerConfig(shortcut_rounds=0)  # count the search, not the shortcutting after it
    with_guide = plan_stage(valid, lo, hi, start, goal, cfg, Budget.start(20000, 30.0), 0, None, lambda: guide)
    n_guided, calls[0] = calls[0], 0
    search = plan_stage(valid, lo, hi, start, goal, cfg, Budget.start(20000, 30.0), 0)
    n_search = calls[0]
    assert with_guide.proposed and not search.proposed and search.path is not None
    assert all(valid(x) for x in with_guide.path)
    assert n_guided < n_search, (n_guided, n_search)  # in this open room; in an apartment far fewer


def test_the_grid_guide_is_bridged_where_it_collides_and_absent_where_no_way_exists():
    """A guide that collides (here with a post the clearance field does not hold) is bridged
    by a short search round it; a wall with no doorway has no guide."""
    from mpahrl.planning.budget import Budget
    from mpahrl.planning.clearance import ClearanceField
    from mpahrl.planning.grid_path import grid_base_path
    from mpahrl.planning.ompl_stage import plan_stage

    field = _room_with_a_doorway()
    discs = np.array([[0.0, 0.0, 0.3]])

    def valid(x):  # a post of radius 5 cm at (1.5, 3.1), on the guide's way to the doorway
        free = field.clearance(np.asarray(x[:2]))[0] >= 0.3
        return bool(free and np.hypot(x[0] - 1.5, x[1] - 3.1) > 0.35)

    start, goal = np.array([1.0, 0.6, 0.0]), np.array([3.0, 0.6, 0.0])
    lo, hi = np.array([-0.5, -0.5, -math.pi]), np.array([4.5, 4.5, math.pi])
    guide = grid_base_path(field, discs, None, start, goal, lo[:2], hi[:2])
    assert not all(valid(x) for x in guide)
    r = plan_stage(valid, lo, hi, start, goal, PlannerConfig(), Budget.start(20000, 10.0), 0, None, lambda: guide)
    assert r.path is not None and r.proposed
    assert all(valid(x) for x in r.path)
    sealed = ClearanceField([np.array([[1.9, -0.5], [2.1, -0.5], [2.1, 4.5], [1.9, 4.5]])])
    blocked = sealed.blocked_layer(np.array([[2.0, 2.0, 0.1, 2.5, 0.0]]), 0.25)
    assert grid_base_path(sealed, discs, blocked, start, goal, lo[:2], hi[:2]) is None


def test_a_shortcut_gaining_less_than_the_minimum_is_not_checked():
    """``shortcut(min_gain=...)``: a random shortcut that would shorten the path by less than
    that share of its length costs no validity check, while the corner of a detour round an
    obstacle is still cut (PlannerConfig.shortcut_min_gain's default)."""
    from mpahrl.planning.ompl_stage import path_length, shortcut

    calls = []

    def valid(x) -> bool:  # a square obstacle in the corner the path goes round
        calls.append(1)
        return not (0.5 < x[0] < 1.5 and 0.5 < x[1] < 1.5)

    path = np.array([[0.0, 0.0], [0.0, 2.0], [2.0, 2.0]])
    greedy = shortcut(valid, path, 0.02, 0, np.random.default_rng(0))
    n_greedy = len(calls)
    assert len(greedy) == 3  # the diagonal is blocked: the corner stays

    calls.clear()
    kept = shortcut(valid, path, 0.02, 40, np.random.default_rng(0), min_gain=10.0)  # no gain is that large
    assert len(calls) == n_greedy and np.array_equal(kept, greedy)

    cut = shortcut(valid, path, 0.02, 40, np.random.default_rng(0), min_gain=PlannerConfig().shortcut_min_gain)
    assert path_length(cut) < 3.6  # from 4.0: the corner is cut
    assert all(valid(x) for a, b in zip(cut[:-1], cut[1:]) for x in np.linspace(a, b, 200))
