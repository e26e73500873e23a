"""Region goals: batched kinematics vs Drake, G_r confirmed by independent Drake IK, empty
regions explained, storage hash-checked, builds deterministic, killed builds resume."""

from __future__ import annotations

import dataclasses

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mpahrl.ik import batched_ik
from mpahrl.ik.arm_kinematics import ArmChain
from mpahrl.ik.targets import SIDE, TOP_DOWN, GraspTarget
from mpahrl.region_goal.builder import BASE_INSCRIBED_RADIUS, BASE_SLICE_Z, RegionBuildConfig, build_region
from mpahrl.region_goal.storage import StaleRegionMapError, load_region, robot_model_hash, save_region

MPAHRL = [sys.executable, "-m", "mpahrl.cli"]


def test_batched_fk_matches_drake(spec, drake_fetch):
    chain = ArmChain(spec)
    Q = spec.sample_uniform(np.random.default_rng(3), 40)
    Q[:, :3] = 0.0
    p, R = chain.forward(Q[:, chain.index_in_q])
    for i, q in enumerate(Q):
        drake_fetch.set_q(q)
        T = drake_fetch.tcp_transform()
        np.testing.assert_allclose(T[:3, 3], p[i], atol=1e-9)
        np.testing.assert_allclose(T[:3, :3], R[i], atol=1e-9)


def test_batched_ik_reaches_reachable_targets(spec):
    chain = ArmChain(spec)
    rng = np.random.default_rng(5)
    Q = spec.sample_uniform(rng, 64)[:, chain.index_in_q]
    p, R = chain.forward(Q)
    rest = np.repeat(spec.rest_qpos[chain.index_in_q][None], 64, axis=0)
    res = batched_ik.solve(chain, p, "dir", rest, R[:, :, 0], iters=150)
    p2, R2 = chain.forward(res.q)
    ok = res.ok
    assert ok.mean() > 0.6  # a single seed; the region builder adds seeds and continuation
    assert np.all(np.linalg.norm(p2[ok] - p[ok], axis=1) < 2e-3)
    assert np.all(np.sum(R2[ok, :, 0] * R[ok, :, 0], axis=1) > math.cos(math.radians(2)))
    lo, hi = chain.lower, chain.upper
    lim = np.isfinite(lo)
    assert np.all(res.q[:, lim] >= lo[lim] - 1e-9) and np.all(res.q[:, lim] <= hi[lim] + 1e-9)


def test_batched_ik_tilted_side_approach(spec):
    """The region tables' tilted side grasps: any azimuth, approach axis 3.5 deg below the horizontal."""
    chain = ArmChain(spec)
    sx, sy = chain.pan_axis_xy()
    P = np.array([[sx + r, sy, 0.8] for r in np.linspace(0.45, 0.7, 6)])
    rest = np.repeat(spec.rest_qpos[chain.index_in_q][None], len(P), axis=0)
    e = -math.radians(3.5)
    res = batched_ik.solve(chain, P, "horizontal", rest, iters=150, elevation=np.full(len(P), e))
    assert res.ok.mean() >= 0.5  # one seed (rest); the tables add seeds and continuation
    _, R = chain.forward(res.q[res.ok])
    np.testing.assert_allclose(np.arcsin(R[:, 2, 0]), e, atol=math.radians(2.0))


def test_base_inscribed_disc_is_inside_the_base_hull():
    import trimesh
    from scipy.spatial import ConvexHull

    from mpahrl.paths import DRAKE_FETCH_DIR

    hull = trimesh.load(DRAKE_FETCH_DIR / "meshes" / "collision" / "base_link_0.obj", force="mesh").convex_hull
    section = hull.section(plane_origin=[0, 0, BASE_SLICE_Z], plane_normal=[0, 0, 1])
    eq = ConvexHull(np.asarray(section.vertices)[:, :2]).equations
    assert (-eq[:, 2]).min() >= BASE_INSCRIBED_RADIUS


@pytest.fixture(scope="module")
def scene0():
    from mpahrl.apps.scenes import open_apartment_env
    from mpahrl.scene.drake_twin import DrakeSceneTwin
    from sims.scenes.layout import make_layout

    env = open_apartment_env(0)
    u = env.unwrapped
    twin = DrakeSceneTwin(u.scene.sub_scenes[0], u.agent.robot._objs[0])
    yield env, twin, make_layout(0)
    env.close()


@pytest.fixture(scope="module")
def drawer_region(scene0):
    from sims.scenes.subtask_targets import apply_start_state, reset_state, subtask_targets
    from sims.scenes.task_gen import load_embedded_task

    env, twin, L = scene0
    sub = next(s for s in subtask_targets(twin, L, load_embedded_task(0, "set_table")) if s.type == "open")
    reset_state(twin, L)
    apply_start_state(twin, sub)
    region = build_region(twin, sub.target)
    return sub, region, twin.scene_fingerprint()


def test_reachable_target_gives_a_region_confirmed_by_independent_drake_ik(scene0, drawer_region):
    from mpahrl.ik.drake_ik import solve_ik_at_base, verify
    from mpahrl.scene.drake_twin import DrakeSceneTwin

    env, _, _ = scene0
    sub, region, _ = drawer_region
    assert region.n_poses > 1000, region.reason
    u = env.unwrapped
    fresh = DrakeSceneTwin(u.scene.sub_scenes[0], u.agent.robot._objs[0])  # independent of the builder's twin
    poses, qs = region.sample(25, np.random.default_rng(0))
    assert all(verify(fresh, sub.target, q) for q in qs)
    assert np.allclose(qs[:, :3], poses)
    for p in poses[:3]:
        assert solve_ik_at_base(fresh, sub.target, p) is not None


def test_reachability_tables_on_disk_give_the_same_map(scene0, drawer_region, tmp_path, monkeypatch):
    """The canonical tables are solved once and cached on disk (shared by targets, layouts and
    processes); a map built from the stored tables, or after a damaged table file was solved
    again, equals the one built from freshly solved tables, bit for bit."""
    from mpahrl.region_goal import builder as B

    _, twin, _ = scene0
    sub, region, fingerprint = drawer_region
    assert twin.scene_fingerprint() == fingerprint
    monkeypatch.setenv("MPAHRL_TABLE_DIR", str(tmp_path))

    def fresh_build():
        B.forget_tables()
        return build_region(twin, sub.target)

    solved = fresh_build()
    files = sorted(tmp_path.glob("*.npz"))
    assert files, "no table was stored"
    stamps = [f.stat().st_mtime_ns for f in files]
    loaded = fresh_build()
    assert [f.stat().st_mtime_ns for f in files] == stamps  # read, not solved again
    files[0].write_bytes(files[0].read_bytes()[:100])  # cut short
    repaired = fresh_build()
    assert files[0].stat().st_size > 100
    for other in (loaded, repaired, region):
        assert np.array_equal(other.mask, solved.mask) and np.array_equal(other.q, solved.q)


def test_the_obstacle_distance_transform_is_scipys_exact_one():
    """distance_to_obstacles (the edt package) gives scipy's exact Euclidean transform: the
    ball test's upper bound rests on it."""
    from scipy.ndimage import distance_transform_edt

    from mpahrl.scene.obstacle_grid import distance_to_obstacles

    rng = np.random.default_rng(3)
    occ = np.zeros((61, 47, 33), dtype=bool)
    for _ in range(12):
        lo = rng.integers(0, [55, 40, 28])
        hi = lo + rng.integers(1, 12, 3)
        occ[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] = True
    d = distance_to_obstacles(occ, 0.015)
    assert d.dtype == np.float32 and d.shape == occ.shape
    np.testing.assert_allclose(d, distance_transform_edt(~occ, sampling=0.015), atol=1e-6)
    assert (d[occ] == 0).all() and (d[~occ] > 0).all()
    assert np.isinf(distance_to_obstacles(np.zeros((4, 4, 4), bool), 0.015)).all()


def test_box_distances_are_drakes(scene0):
    """ObstacleBoxes.distance is Drake's distance to the nearest box (0 inside) wherever it
    answers, answers near every box, and is an upper bound (inf) elsewhere."""
    from mpahrl.scene.obstacle_grid import BOX_REACH, ObstacleBoxes

    env, twin, L = scene0
    lo, hi = np.array([0.0, 0.0, -0.05]), np.array([4.0, 4.0, 2.0])
    boxes = ObstacleBoxes.from_twin(twin, lo, hi)
    assert len(boxes.t) >= 10
    rng = np.random.default_rng(5)
    P = rng.uniform(lo, hi, (3000, 3))
    d = boxes.distance(P)
    qo, insp = twin.query_object(), twin.scene_graph.model_inspector()
    box_ids = {g for tb in twin.entities.values() for g in tb.geometries if type(insp.GetShape(g)).__name__ == "Box"}
    answered = 0
    for p, di in zip(P, d):
        near = qo.ComputeSignedDistanceToPoint(p, BOX_REACH + 0.5)
        truth = min((max(sd.distance, 0.0) for sd in near if sd.id_G in box_ids), default=np.inf)
        assert di >= truth - 1e-9, (p, di, truth)  # an upper bound everywhere
        if truth <= BOX_REACH:  # exact near a box: every box within BOX_REACH is listed
            answered += 1
            assert abs(di - truth) < 1e-9, (p, di, truth)
    assert answered > 100  # the test has teeth


def test_arm_ball_prefilter_is_sound_against_drake(scene0):
    """Balls sit exactly where the Drake bodies put them, and every configuration the ball test
    calls colliding is in collision in Drake (no counterexample in 1500 random states near the
    open fridge, where the arm meets shelves, walls and the door)."""
    from mpahrl.ik.arm_spheres import ArmSpheres
    from mpahrl.scene.obstacle_grid import ObstacleDistanceGrid
    from sims.scenes.subtask_targets import apply_start_state, reset_state, subtask_targets
    from sims.scenes.task_gen import load_embedded_task

    env, twin, L = scene0
    sub = next(
        s
        for s in subtask_targets(twin, L, load_embedded_task(0, "set_table"))
        if s.type == "pick" and s.target.name == "apple"
    )
    reset_state(twin, L)
    apply_start_state(twin, sub)
    chain, spec = ArmChain(twin.spec), twin.spec
    balls = ArmSpheres.from_twin(twin, chain)
    assert len(balls.radius) >= 20 and set(balls.link.tolist()) == set(range(9))
    grid = ObstacleDistanceGrid.from_twin(
        twin, sub.target.position[:2], 1.7, exclude_bodies=sub.target.ignore_bodies, robot_geometries=balls.geometries
    )
    n = 1500
    base, qa, lo, hi = _random_states(np.random.default_rng(11), sub.target.p, 1.3, n, chain)
    hit = balls.proven_colliding(grid, base, qa, chain)
    assert 0.2 < hit.mean() < 0.95  # the test has teeth, and is not "everything collides"
    voxels_only = balls.proven_colliding(dataclasses.replace(grid, boxes=None), base, qa, chain)
    assert not (voxels_only & ~hit).any() and hit.sum() > voxels_only.sum() + 20  # the exact boxes prove more
    W = balls.world_centers(base[:10], qa[:10], chain)
    names = [spec.joints[j.name].child for j in chain.moving] + ["gripper_link"]
    for i in range(n):
        q = spec.rest_qpos.copy()
        q[:3], q[chain.index_in_q] = base[i], qa[i]
        twin.set_robot_q(q, validate=False)
        if i < 10:
            for k, name in enumerate(names):
                X = twin.plant.EvalBodyPoseInWorld(twin.plant_context, twin.plant.GetBodyByName(name, twin.robot))
                sel = balls.link == k
                np.testing.assert_allclose(
                    balls.center[sel] @ X.rotation().matrix().T + X.translation(), W[i, sel], atol=1e-9
                )
        if hit[i]:
            with twin.allow_gripper_contact(sub.target.ignore_bodies):
                assert twin.has_collisions(), f"state {i}: proven colliding but Drake finds no collision"
    reset_state(twin, L)


def test_the_edges_of_the_reach_add_members_drake_confirms(scene0):
    """The table's extensions to the edges of the reach (inwards towards the body, the widest
    sideways bearing, a few mm short of an outer cell) keep every plain solution and only add
    (on the bowl in the open drawer: base poses the plain table misses, each confirmed by an
    independent Drake twin)."""
    from mpahrl.ik.drake_ik import verify
    from mpahrl.region_goal import builder as B
    from mpahrl.scene.drake_twin import DrakeSceneTwin
    from sims.scenes.subtask_targets import apply_start_state, reset_state, subtask_targets
    from sims.scenes.task_gen import load_embedded_task

    env, twin, L = scene0
    sub = next(
        s
        for s in subtask_targets(twin, L, load_embedded_task(0, "set_table"))
        if s.type == "pick" and s.target.name == "bowl"
    )
    reset_state(twin, L)
    apply_start_state(twin, sub)
    full = RegionBuildConfig()
    plain = dataclasses.replace(full, inward_window=0, frontier_substeps=0, edge_slack=0.0)
    chain = ArmChain(twin.spec)
    (t_full,), (t_plain,) = B.tables_for(chain, sub.target, full, 0.0), B.tables_for(chain, sub.target, plain, 0.0)
    n = t_plain.ok.shape[2]  # the plain slots come first, in the same order
    assert np.all(t_full.ok[:, :, :n] >= t_plain.ok)  # nothing lost ...
    assert np.array_equal(t_full.q[:, :, :n][t_plain.ok], t_plain.q[t_plain.ok])  # ... or changed
    assert t_full.ok.sum() > t_plain.ok.sum() * 1.05
    near = t_full.rho < t_plain.rho[t_plain.ok.any(axis=(1, 2))].min()
    assert t_full.ok[near].any(), "no solution closer to the body than the plain table's"
    r_full, r_plain = build_region(twin, sub.target, full), build_region(twin, sub.target, plain)
    # the per-pose budget of Drake checks goes to the solutions closest to rest, so a new one
    # can take the place of one that would have passed: a few poses may change hands
    gained, lost = (r_full.mask & ~r_plain.mask).sum(), (r_plain.mask & ~r_full.mask).sum()
    assert gained > 0.05 * r_plain.n_poses and lost < 0.005 * r_plain.n_poses, (gained, lost)
    u = env.unwrapped
    fresh = DrakeSceneTwin(u.scene.sub_scenes[0], u.agent.robot._objs[0])
    apply_start_state(fresh, sub)
    new = ~r_plain.contains(r_full.member_poses())
    q_new = r_full.q[new][:: max(1, int(new.sum()) // 15)]
    assert all(verify(fresh, sub.target, q.astype(np.float64)) for q in q_new)
    reset_state(twin, L)


def test_membership_and_distance_numpy_and_torch(drawer_region):
    import torch

    _, region, _ = drawer_region
    members = region.member_poses()
    assert region.contains(members).all()
    far = members[:50] + np.array([10.0, 0.0, 0.0])
    assert not region.contains(far).any()
    t = torch.as_tensor(np.concatenate([members[:50], far]))
    assert torch.equal(region.contains(t), torch.as_tensor(region.contains(t.numpy())))
    d_np = region.distance(np.concatenate([members[:50], far]))
    d_t = region.distance(t).numpy()
    np.testing.assert_allclose(d_np, d_t, rtol=1e-6)
    assert np.all(d_np[:50] == 0) and np.all(d_np[50:] > 7.0)  # outside the window: window distance + edge value
    step = np.array([[0.0, 0.0, 0.0]]) + members[:1]
    ds = [region.distance(step + [[0.0, -k * 0.5, 0.0]])[0] for k in range(6)]
    assert ds[-1] > ds[0]


def test_unreachable_targets_give_empty_regions_with_a_reason(scene0):
    _, twin, L = scene0
    high = build_region(
        twin, GraspTarget("ceiling", "pick", (2.0, 3.0, 2.4), (TOP_DOWN, SIDE)), RegionBuildConfig(half_size=1.0)
    )
    assert high.empty and "out of the arm's reach" in high.reason
    counter = L.fixture("kitchen_counter")
    inside = counter.to_world([-0.1, -0.6, 0.45])  # inside the counter's cabinet block
    buried = build_region(
        twin, GraspTarget("buried", "pick", tuple(inside), (TOP_DOWN, SIDE)), RegionBuildConfig(half_size=1.0)
    )
    assert buried.empty and "in collision" in buried.reason
    with pytest.raises(Exception, match="empty region"):
        buried.sample(1, np.random.default_rng(0))


def test_storage_round_trip_and_hash_mismatch(tmp_path, drawer_region):
    _, region, scene_hash = drawer_region
    path = tmp_path / "m.npz"
    rh = robot_model_hash()
    save_region(path, region, rh, scene_hash, {"layout": 0})
    back = load_region(path, rh, scene_hash)
    assert np.array_equal(back.mask, region.mask) and np.array_equal(back.q, region.q)
    with pytest.raises(StaleRegionMapError, match="different scene"):
        load_region(path, rh, "0" * 64)
    with pytest.raises(StaleRegionMapError, match="different robot model"):
        load_region(path, "f" * 64, scene_hash)
    from dataclasses import asdict

    load_region(path, rh, scene_hash, asdict(RegionBuildConfig()))  # built with the defaults
    with pytest.raises(StaleRegionMapError, match=r"other region-builder parameters \(max_solutions\)"):
        load_region(path, rh, scene_hash, asdict(RegionBuildConfig(max_solutions=2)))
    from mpahrl.region_goal.builder import target_record

    sub = drawer_region[0]
    load_region(path, rh, scene_hash, target=target_record(sub.target))  # built for this target
    moved = dataclasses.replace(sub.target, position=tuple(np.add(sub.target.position, (0.0, 0.0, 0.02))))
    with pytest.raises(StaleRegionMapError, match="another target"):
        load_region(path, rh, scene_hash, target=target_record(moved))
    path.write_bytes(b"not a map")
    with pytest.raises(StaleRegionMapError, match="not a readable region map"):
        load_region(path)


def _arrays(path: Path):
    with np.load(path) as z:
        return z["mask"].copy(), z["q"].copy()


def test_ray_backend_missing_is_a_clear_error(monkeypatch):
    from mpahrl.apps import jobs
    from mpahrl.errors import EnvironmentSetupError

    monkeypatch.setitem(sys.modules, "ray", None)  # as if the optional extra were not installed
    with pytest.raises(EnvironmentSetupError, match=r"pip install -e \.\[ray\]"):
        jobs.run_layout_jobs(str, [0], 1, "x", progress=False, ray_address="local")


def test_builds_are_bit_identical_and_a_killed_build_resumes(tmp_path):
    """Build A runs as Ray tasks on a local Ray instance, build B in a plain process that is
    killed after its first map and resumed: both give the same bits."""
    args = ["build-regions", "--layout", "2", "--tasks", "set_table", "--no-png", "--only", "open"]
    a, b = tmp_path / "a", tmp_path / "b"
    out = subprocess.run(
        [*MPAHRL, *args, "--out", str(a), "--ray-address", "local"], capture_output=True, text=True, timeout=900
    )
    assert out.returncode == 0, out.stderr[-2000:]
    maps = sorted(a.rglob("*.npz"))
    assert len(maps) == 2  # open drawer, open fridge
    # a second build in another process, killed as soon as its first map lands, then resumed
    proc = subprocess.Popen(
        [*MPAHRL, *args, "--out", str(b)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    deadline = time.time() + 600
    while time.time() < deadline and not list(b.rglob("*.npz")):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done_before = sorted(p.name for p in b.rglob("*.npz"))
    assert 1 <= len(done_before) <= 2
    for p in b.rglob("*.npz"):
        load_region(p)  # whatever exists is complete
    out = subprocess.run([*MPAHRL, *args, "--out", str(b)], capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-2000:]
    assert f"skipped {len(done_before)} valid" in out.stdout
    assert not list(b.rglob("*.partial"))
    for pa in maps:
        pb = b / pa.relative_to(a)
        ma, qa = _arrays(pa)
        mb, qb = _arrays(pb)
        assert np.array_equal(ma, mb) and np.array_equal(qa, qb), pa.name


def test_an_incremental_update_equals_a_full_rebuild_on_random_changes(scene0):
    """update_region re-proves only the poses near what moved (objects nudged, taken away, put
    next to the target; a door turned) and gives exactly the full build of the new state;
    a map of another target or config is refused."""
    from dataclasses import replace

    from pydrake.math import RigidTransform

    from mpahrl.errors import ConfigurationError
    from mpahrl.region_goal.builder import RegionBuildConfig
    from mpahrl.region_goal.incremental import body_spheres, update_region
    from sims.scenes.subtask_targets import apply_start_state, reset_state, subtask_targets
    from sims.scenes.task_gen import load_embedded_task

    env, twin, L = scene0
    cfg = RegionBuildConfig(res=0.1, n_yaw=18)
    sub = next(s for s in subtask_targets(twin, L, load_embedded_task(0, "tidy_house")) if s.type == "pick")
    reset_state(twin, L)
    apply_start_state(twin, sub)
    region = build_region(twin, sub.target, cfg)
    t = np.asarray(sub.target.position)
    objs = [n for n, tb in twin.entities.items() if tb.kind == "dynamic" and n not in sub.target.ignore_bodies]
    near = sorted(objs, key=lambda n: np.linalg.norm(np.asarray(twin.object_pose(n).translation())[:2] - t[:2]))
    rng = np.random.default_rng(0)
    moves = [
        (near[0], lambda p: p + np.r_[rng.uniform(-0.04, 0.04, 2), 0.0]),  # nudged
        (near[0], lambda p: p + np.r_[3.0, 3.0, 0.0]),  # taken away
        (near[1], lambda p: t + np.r_[0.12, 0.0, 0.0]),  # put right beside the target
    ]
    arts = sorted(twin.articulations)
    changed_any = 0
    n_affected = [0, 0]  # poses proven again, with and without the deciding ranks
    try:
        for name, move in moves + [(arts[0], None)]:
            before, previous = body_spheres(twin, [name]), region
            if move is None:  # an articulation turned half-way
                j = twin.articulations[name]["joints"]
                lo = np.array([d.position_lower_limits()[0] for _, d in j])
                hi = np.array([d.position_upper_limits()[0] for _, d in j])
                twin.set_articulation_qpos(name, lo + 0.5 * (hi - lo))
            else:
                twin.set_object_pose(name, RigidTransform(move(np.asarray(twin.object_pose(name).translation()))))
            after = body_spheres(twin, [name])
            upd = update_region(region, twin, sub.target, before, after, cfg)
            full = build_region(twin, sub.target, cfg)
            assert np.array_equal(upd.mask, full.mask), name
            np.testing.assert_array_equal(upd.q, full.q)
            assert upd.meta["n_affected"] < upd.mask.size
            # without the old proof's trace every candidate near the change counts: more to prove
            blind = update_region(replace(region, trace=None), twin, sub.target, before, after, cfg)
            assert np.array_equal(blind.mask, full.mask) and blind.trace is None
            n_affected[0] += upd.meta["n_affected"]
            n_affected[1] += blind.meta["n_affected"]
            region = upd  # the next change updates the update: its trace must hold in the new state
            changed_any += int(not np.array_equal(full.mask, previous.mask))
        assert changed_any >= 2, "the changes must move some members in or out of G_r"
        assert 0 < n_affected[0] < n_affected[1]
        with pytest.raises(ConfigurationError, match="another RegionBuildConfig"):
            update_region(
                region, twin, sub.target, np.zeros((0, 4)), np.zeros((0, 4)), RegionBuildConfig(res=0.2, n_yaw=18)
            )
        other = next(s for s in subtask_targets(twin, L, load_embedded_task(0, "set_table")) if s.type == "pick")
        with pytest.raises(ConfigurationError, match="full build"):
            update_region(region, twin, other.target, np.zeros((0, 4)), np.zeros((0, 4)), cfg)
    finally:
        reset_state(twin, L)


def test_the_incremental_robot_cover_holds_the_robot_where_drake_puts_it(scene0):
    """The update's cover of a G_r candidate touches every point of the robot's collision
    hulls where Drake puts them in that configuration (the canonical solutions turned by the
    pan, placed at the base pose) and misses a point far above the robot."""
    from mpahrl.region_goal.builder import tables_for
    from mpahrl.region_goal.candidates import reach_slots
    from mpahrl.region_goal.incremental import robot_cover
    from mpahrl.robot.fetch_spec import BASE_JOINTS, FINGER_JOINTS
    from mpahrl.scene.footprint import local_points
    from sims.scenes.subtask_targets import apply_start_state, reset_state, subtask_targets
    from sims.scenes.task_gen import load_embedded_task

    env, twin, L = scene0
    cfg = RegionBuildConfig(res=0.1, n_yaw=18)
    sub = next(s for s in subtask_targets(twin, L, load_embedded_task(0, "tidy_house")) if s.type == "pick")
    reset_state(twin, L)
    apply_start_state(twin, sub)
    chain, spec = ArmChain(twin.spec), twin.spec
    cover = robot_cover(twin, chain, cfg.finger_opening)
    poses = cfg.grid(sub.target.position[:2]).all_poses()
    ipan = chain.names.index("shoulder_pan_joint")
    rng = np.random.default_rng(1)
    qo, insp = twin.query_object(), twin.scene_graph.model_inspector()
    checked = 0
    saved = twin.plant.GetPositions(twin.plant_context, twin.robot).copy()
    try:
        for sl in reach_slots(chain, tables_for(chain, sub.target, cfg, 0.0), sub.target, poses):
            if checked >= 6:
                break
            i = int(rng.integers(len(sl.idx)))
            qa = sl.qc[sl.cell[i]].copy()
            qa[ipan] += sl.dpan[i]
            q = spec.rest_qpos.copy()
            q[spec.indices(BASE_JOINTS)] = poses[sl.idx[i]]
            q[spec.indices(FINGER_JOINTS)] = cfg.finger_opening
            q[chain.index_in_q] = qa
            twin.set_robot_q(q, validate=False)
            qo = twin.query_object()
            pts = []
            for body in twin.robot_bodies.values():
                for g in twin.plant.GetCollisionGeometriesForBody(body):
                    V = local_points(insp.GetShape(g))
                    pts.append(qo.GetPoseInWorld(g).multiply(V[rng.choice(len(V), 3)].T).T)
            pts = np.vstack(pts)
            one = [sl.qc, sl.cell[i : i + 1], sl.dpan[i : i + 1], poses[sl.idx[i : i + 1]]]
            for p in pts:
                assert cover.near(*one, np.r_[p, 1e-4][None], chain, 0.0, sl.frames)[0], p
            assert not cover.near(*one, np.array([[p[0], p[1], pts[:, 2].max() + 1.0, 0.05]]), chain, 0.0, sl.frames)[0]
            checked += 1
    finally:
        twin.plant.SetPositions(twin.plant_context, twin.robot, saved)
        reset_state(twin, L)
    assert checked == 6


def test_a_rim_grasp_region_holds_the_fingers_across_the_bowls_wall(scene0):
    """Every member of the bowl's Pick map (coarse grid) puts the TCP on the rim point, top-down,
    with the closing axis along the rim's radial (either sense), checked with Drake FK."""
    from mpahrl.ik.drake_ik import verify
    from sims.scenes.subtask_targets import apply_start_state, reset_state, subtask_targets
    from sims.scenes.task_gen import load_embedded_task

    env, twin, L = scene0
    sub = next(s for s in subtask_targets(twin, L, load_embedded_task(0, "set_table")) if s.type == "pick")
    fam = sub.target.families[0]
    assert sub.target.name == "bowl" and fam.closing == "world"
    reset_state(twin, L)
    apply_start_state(twin, sub)
    region = build_region(twin, sub.target, RegionBuildConfig(res=0.1, n_yaw=18))
    assert region.n_poses > 20, region.reason
    radial = np.array([np.cos(fam.closing_azimuth), np.sin(fam.closing_azimuth), 0.0])
    tcp = twin.plant.GetFrameByName("tcp", twin.robot)
    for q in region.q[:: max(1, region.n_poses // 30)].astype(np.float64):
        assert verify(twin, sub.target, q)
        R = tcp.CalcPoseInWorld(twin.plant_context).rotation().matrix()
        assert R[2, 0] < -0.99 and abs(R[:, 1] @ radial) > 0.99


def test_interior_members_have_member_neighbours_in_x_y_and_yaw():
    from mpahrl.region_goal.region import RegionGoal, RegionGrid

    grid = RegionGrid((0.0, 0.0), half_size=0.25, res=0.05, n_yaw=6)  # 10 x 10 x 6 cells
    mask = np.zeros((10, 10, 6), dtype=bool)
    mask[2:7, 3:6, :] = True  # every yaw: the yaw neighbours wrap round
    mask[8, 8, 1:4] = True  # a lone column of three yaws
    region = RegionGoal(grid, mask, np.zeros((int(mask.sum()), 15), np.float32), {})
    inner = np.zeros_like(mask)
    inner[region.mask] = region.interior()
    assert inner[3:6, 4, :].all() and inner.sum() == 3 * 6
    assert not inner[8, 8].any() and not inner[2].any() and not inner[:, 3].any()


def test_a_tall_objects_grasps_keep_the_palm_outside_it(scene0):
    """Every sampled member of the bottle's Pick map (coarse grid; 11 cm tall, 3.2 cm to the
    palm) holds the palm at most PALM_CONTACT_DEPTH inside the bottle, measured pair by pair
    with Drake's signed distance, and grasps the bottle's centre with the TCP stood off."""
    from mpahrl.ik.drake_ik import verify
    from mpahrl.scene.drake_twin import PALM_CONTACT_DEPTH
    from sims.scenes.subtask_targets import apply_start_state, reset_state, subtask_targets
    from sims.scenes.task_gen import load_embedded_task

    env, twin, L = scene0
    sub = next(
        s
        for s in subtask_targets(twin, L, load_embedded_task(0, "tidy_house"))
        if s.type == "pick" and s.target.name == "bottle"
    )
    assert all(f.standoff > 0.03 for f in sub.target.families if f.mode == "down")
    reset_state(twin, L)
    apply_start_state(twin, sub)
    region = build_region(twin, sub.target, RegionBuildConfig(res=0.1, n_yaw=18))
    assert region.n_poses > 20, region.reason
    palm = twin.plant.GetCollisionGeometriesForBody(twin.robot_bodies["gripper_link"])
    bottle = twin.entities["bottle"].geometries
    modes = set()
    for q in region.q[:: max(1, region.n_poses // 30)].astype(np.float64):
        assert verify(twin, sub.target, q)
        qo = twin.query_object()
        depth = -min(qo.ComputeSignedDistancePairClosestPoints(a, b).distance for a in palm for b in bottle)
        assert depth <= PALM_CONTACT_DEPTH, depth
        X = twin.tcp_pose()
        fam = sub.target.family_for(X.rotation().matrix(), np.radians(5.0))
        modes.add(fam.mode)
        if fam.mode == "down":  # stood off: the TCP above the bottle's centre by its standoff
            assert X.translation()[2] - sub.target.p[2] > fam.standoff - 0.01
    assert modes == {"down", "horizontal"}


def test_spawns_drawn_from_another_region_are_stale(tmp_path, drawer_region):
    """A spawn set (its hand-off spawns come from G_r) is keyed by the region's digest: one
    member less, or a map built for another grasp, and the stored set is not reused."""
    import json

    from sims.scenes.spawn_sets import StaleSpawnSetError, load_spawn_set

    _, region, _ = drawer_region
    fewer = region.subset(np.arange(region.n_poses) > 0)
    moved = dataclasses.replace(region, target={**region.target, "position": [0.0, 0.0, 0.0]})
    assert len({region.digest(), fewer.digest(), moved.digest()}) == 3
    assert region.digest() == region.subset(np.ones(region.n_poses, dtype=bool)).digest()
    from sims.scenes.spawn_sets import FORMAT

    meta = {"format": FORMAT, "robot_hash": "r", "scene_hash": "s", "region_hash": region.digest(), "n": 1, "seed": 7}
    f = tmp_path / "spawns.npz"
    np.savez(f, poses=np.zeros((1, 3)), meta=np.array(json.dumps(meta)))
    assert load_spawn_set(f, "r", "s", 1, 7, region.digest()).shape == (1, 3)
    for other in (fewer, moved):
        with pytest.raises(StaleSpawnSetError, match="region_hash"):
            load_spawn_set(f, "r", "s", 1, 7, other.digest())


def _random_states(rng, tp, half: float, n: int, chain):
    """n random (base pose within ``half`` of ``tp`` in x and y, any yaw; arm configuration
    within the limits, +-pi where a joint has none), with those arm bounds."""
    base = np.stack(
        [tp[0] + rng.uniform(-half, half, n), tp[1] + rng.uniform(-half, half, n), rng.uniform(-math.pi, math.pi, n)], 1
    )
    lo = np.where(np.isfinite(chain.lower), chain.lower, -math.pi)
    hi = np.where(np.isfinite(chain.upper), chain.upper, math.pi)
    return base, rng.uniform(lo, hi, (n, 8)), lo, hi


def _apple_state(twin, L):
    from sims.scenes.subtask_targets import apply_start_state, reset_state, subtask_targets
    from sims.scenes.task_gen import load_embedded_task

    sub = next(
        s
        for s in subtask_targets(twin, L, load_embedded_task(0, "set_table"))
        if s.type == "pick" and s.target.name == "apple"
    )
    reset_state(twin, L)
    apply_start_state(twin, sub)
    return sub


def test_obstacle_lower_bounds_never_exceed_drakes_distance(scene0):
    """ObstacleLowerBound is below Drake's distance to the scene (boxes, cylinders, spheres)
    at random points around the open fridge, exact near boxes, and 0 outside its window."""
    from mpahrl.scene.obstacle_bounds import REACH, ObstacleLowerBound

    env, twin, L = scene0
    sub = _apple_state(twin, L)
    c = sub.target.p
    lo, hi = np.r_[c[:2] - 1.5, -0.05], np.r_[c[:2] + 1.5, 2.0]
    geoms = twin.scene_geometries()
    bound = ObstacleLowerBound.from_twin(twin, geoms, lo, hi)
    assert len(bound.others) >= 1  # non-box shapes are in the window too
    rng = np.random.default_rng(3)
    P = rng.uniform(lo - 0.3, hi + 0.3, (2500, 3))
    d = bound.distance(P)
    qo = twin.query_object()
    exact = 0
    for p, di in zip(P, d):
        inside = np.all((p >= lo) & (p <= hi))
        if not inside:
            assert di == 0.0
            continue
        truth = min((max(sd.distance, 0.0) for sd in qo.ComputeSignedDistanceToPoint(p, REACH + 0.5)), default=np.inf)
        assert di <= truth + 1e-9, (p, di, truth)
        exact += int(truth < REACH and abs(di - truth) < 1e-9)
    assert exact > 300 and (d > 0.05).mean() > 0.2  # the bound has teeth


def test_cover_trees_hold_every_point_of_the_robot_hulls(scene0):
    """Every point of a robot collision hull lies in the root of its geometry's tree and in a
    chain of nodes from there down to a leaf (each a child of the one before)."""
    from mpahrl.ik.cover_tree import CoverTree, robot_hulls

    env, twin, L = scene0
    chain = ArmChain(twin.spec)
    tree = CoverTree.from_twin(twin, chain, 0.045)
    hulls = robot_hulls(twin, chain, 0.045)
    assert len(hulls) == len(tree.roots) >= 15
    rng = np.random.default_rng(0)
    for gi, (g, k, V) in enumerate(hulls):
        w = rng.dirichlet(np.full(len(V), 0.05), 200)  # points inside the hull, many near its surface
        pts = np.vstack([V, w @ V])
        root = tree.roots[gi]
        assert np.all(np.linalg.norm(pts - tree.center[root], axis=1) <= tree.radius[root])
        for p in pts[::7]:  # a chain of nodes holding p from the root down to a leaf
            front, reached_leaf = np.array([root]), False
            while front.size and not reached_leaf:
                reached_leaf = bool((tree.n_child[front] == 0).any())
                kids, _ = tree.children(front[tree.n_child[front] > 0])
                front = kids[np.linalg.norm(tree.center[kids] - p, axis=1) <= tree.radius[kids]]
            assert reached_leaf, (gi, p)
        assert tree.geom_link[gi] == k


def test_the_cover_tree_is_stored_once_and_read_back_for_a_twin(scene0, tmp_path, monkeypatch):
    """The robot's cover tree is built once per robot model and opening, stored beside the
    reachability tables and read back with this twin's geometry ids; a damaged file is rebuilt."""
    from mpahrl.ik.cover_tree import CoverTree
    from mpahrl.region_goal.free_proof import cover_tree

    env, twin, L = scene0
    chain = ArmChain(twin.spec)
    monkeypatch.setenv("MPAHRL_TABLE_DIR", str(tmp_path))
    built = cover_tree(twin, chain, 0.045)
    files = list(tmp_path.glob("cover_tree_*.npz"))
    assert len(files) == 1
    stamp = files[0].stat().st_mtime_ns
    read = cover_tree(twin, chain, 0.045)
    assert files[0].stat().st_mtime_ns == stamp and read.geometries == built.geometries
    assert all(np.array_equal(a, b) for a, b in zip(read.arrays().values(), built.arrays().values()))
    fresh = CoverTree.from_twin(twin, chain, 0.045)
    assert np.array_equal(fresh.radius, built.radius) and np.array_equal(fresh.center, built.center)
    files[0].write_bytes(files[0].read_bytes()[:100])  # cut short
    again = cover_tree(twin, chain, 0.045)
    assert np.array_equal(again.radius, built.radius) and files[0].stat().st_size > 1000


def test_the_compiled_ball_test_gives_the_numpy_verdicts(scene0):
    """Every candidate of a coarse map around the open fridge (shelves, door, walls: voxel
    bounds and exact box distances) gets the same verdict from both ball tests."""
    from mpahrl.region_goal.ball_test import BallTest
    from mpahrl.region_goal.proof_kernels import proof_kernel
    from mpahrl.region_goal.builder import tables_for
    from mpahrl.region_goal.candidates import enumerate_candidates

    if proof_kernel("ball_test") is None:
        pytest.skip("no C compiler: the numpy ball test alone runs")
    env, twin, L = scene0
    sub = _apple_state(twin, L)
    cfg, chain = RegionBuildConfig(res=0.1, n_yaw=18), ArmChain(twin.spec)
    poses = cfg.grid(sub.target.position[:2]).all_poses()
    cands = enumerate_candidates(chain, tables_for(chain, sub.target, cfg, 0.0), sub.target, poses)
    balls = BallTest(twin, chain, sub.target, cfg, 0.0)
    first = np.zeros(len(cands.slots), np.int64)
    for k in np.unique(cands.slot):
        first[k] = balls.add_slot(cands.slots[k].qc, cands.slots[k].frames)
    rows, at = first[cands.slot] + cands.cell, poses[cands.pose]
    ref = balls.blocked(rows, cands.dpan, at, native=False)
    assert np.array_equal(balls.blocked(rows, cands.dpan, at), ref)
    assert 1_000 < (~ref).sum() and ref.sum() > 10_000


def test_without_a_compiler_the_free_proof_is_skipped_or_runs_in_numpy(scene0, tmp_path, monkeypatch):
    from mpahrl.errors import EnvironmentSetupError
    from mpahrl.region_goal import proof_kernels
    from mpahrl.region_goal.free_proof import FreeProof

    env, twin, L = scene0
    sub = _apple_state(twin, L)
    chain = ArmChain(twin.spec)
    proof = FreeProof(twin, chain, sub.target, 1.25, 0.045, 0.0)
    qa = np.tile(twin.spec.rest_qpos[chain.index_in_q], (4, 1))
    base = np.c_[np.full(4, sub.target.p[0] - 0.8), np.full(4, sub.target.p[1]), np.zeros(4)]
    monkeypatch.setenv("MPAHRL_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    proof_kernels.proof_kernel.cache_clear()
    try:
        with pytest.warns(RuntimeWarning, match="compiled free proof is unavailable"):
            assert proof_kernels.proof_kernel("proven_free") is None
        with pytest.raises(EnvironmentSetupError, match="C compiler"):
            proof.proven_free(base, qa, native=True)
        assert proof.proven_free(base, qa).shape == (4,)  # the numpy walk
    finally:
        proof_kernels.proof_kernel.cache_clear()


def test_the_free_proof_is_sound_against_drake_and_keeps_the_map(scene0):
    """Every configuration FreeProof calls collision-free is free in Drake (random states near
    the open fridge, the arm among shelves, walls and the door), the compiled walk gives the
    numpy walk's verdicts, and a map built with the proof equals the one built without it."""
    from mpahrl.region_goal.free_proof import FreeProof
    from mpahrl.region_goal.proof_kernels import proof_kernel

    env, twin, L = scene0
    sub = _apple_state(twin, L)
    chain, spec = ArmChain(twin.spec), twin.spec
    proof = FreeProof(twin, chain, sub.target, 1.25, 0.045, 0.0)
    rng = np.random.default_rng(7)
    n = 1200
    base, qa, lo, hi = _random_states(rng, sub.target.p, 1.4, n, chain)
    qa[: n // 2] = spec.rest_qpos[chain.index_in_q] + rng.normal(0, 0.3, (n // 2, 8))  # near rest: more free ones
    qa = np.clip(qa, lo, hi)
    free = proof.proven_free(base, qa, native=False)
    base_free = proof.base_clear(base, native=False)
    if proof_kernel("proven_free") is not None:
        assert np.array_equal(proof.proven_free(base, qa, native=True), free)
        assert np.array_equal(proof.base_clear(base, native=True), base_free)
    drake_free = base_hits = 0
    welded = twin.base_group_bodies()
    with twin.allow_gripper_contact(sub.target.ignore_bodies):
        for i in range(n):
            q = spec.rest_qpos.copy()
            q[:3], q[chain.index_in_q] = base[i], qa[i]
            q[spec.indices(("l_gripper_finger_joint", "r_gripper_finger_joint"))] = 0.045
            twin.set_robot_q(q, validate=False)
            collides = twin.query_object().HasCollisions()
            drake_free += int(not collides)
            assert not (free[i] and collides), f"state {i}: proven free but Drake finds a collision"
            base_hit = any(k == "robot-scene" and a in welded for k, a, _, _ in twin.penetrations())
            base_hits += int(base_hit)
            assert not (base_free[i] and base_hit), f"state {i}: base proven clear but it penetrates the scene"
    assert free.sum() > 0.3 * drake_free > 30  # the proof has teeth
    assert base_free.sum() > 0.3 * (n - base_hits) and base_hits > 30
    cfg = RegionBuildConfig(res=0.1, n_yaw=18)
    a = build_region(twin, sub.target, cfg, free_proof=False)
    b = build_region(twin, sub.target, cfg, free_proof=True)
    assert np.array_equal(a.mask, b.mask) and np.array_equal(a.q, b.q)
    assert b.meta["n_proven_free"] > 0 and b.meta["n_drake_checks"] < a.meta["n_drake_checks"]
