"""The subtask rules close the exploits of env_audit.md: a moving robot is not static, a tossed
object does not count as placed, slamming a door from afar is not a Close, driving through G_r
is not a Navigate, the horizon ends in a fail, a new episode starts without the last one's
contacts, a saved state continues exactly, and the configs reject unknown keys."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from mpahrl.errors import ConfigurationError


def _zero():
    return torch.zeros(13)


# --- configs ----------------------------------------------------------------------------------


def _rollout(env, acts) -> list[tuple[float, float, float]]:
    """(reward, cumulative force, R_MP) of env 0 at each of ``acts`` stepped in turn."""
    return [
        tuple(float(x[0]) for x in (r, info["cumulative_force"], info["r_mp"]))
        for a in acts
        for _, r, _, _, info in [env.step(a)]
    ]


def test_rule_configs_load_from_yaml_with_overrides_and_reject_unknown_keys(tmp_path):
    from mpahrl.config_io import load_config, to_dict
    from sims.envs.subtasks import NavigateConfig, PlaceConfig

    f = tmp_path / "place.yaml"
    f.write_text("horizon: 100\ngoal_thresh: 0.1\n")
    cfg = load_config(PlaceConfig, f, ["termination=episodic", "force_limit=1000"])
    assert (cfg.horizon, cfg.goal_thresh, cfg.termination, cfg.force_limit) == (100, 0.1, "episodic", 1000)
    assert load_config(PlaceConfig, to_dict(cfg)) == cfg
    with pytest.raises(ConfigurationError, match="'goal_treshold'"):
        load_config(PlaceConfig, {"goal_treshold": 0.1})
    with pytest.raises(ConfigurationError, match="point_rule"):
        NavigateConfig(point_rule="nearby")
    with pytest.raises(ConfigurationError, match="key=value"):
        load_config(PlaceConfig, None, ["horizon"])


def test_env_rejects_an_unknown_rules_key(make_subtask_env):
    with pytest.raises(ConfigurationError, match="'rules.horizn'"):
        make_subtask_env("Pick", rules={"horizn": 5})
    with pytest.raises(ConfigurationError, match="'reward.wieght'"):
        make_subtask_env("Pick", reward={"wieght": 5})


# --- static -----------------------------------------------------------------------------------
def test_static_check_uses_speeds_and_signed_is_mshabs(make_subtask_env):
    env = make_subtask_env("Pick")
    try:
        env.reset(seed=0)
        rules = env.unwrapped.rules
        qvel = torch.zeros(1, 15)
        qvel[0, 0] = -0.8  # driving backwards at 0.8 m/s
        assert not bool(rules.is_static(qvel)[0])
        signed = type(rules)(env.unwrapped, rules.sub, dataclasses.replace(rules.cfg, static_check="signed"))
        assert bool(signed.is_static(qvel)[0]), "MS-HAB's signed check lets a robot moving backwards pass"
    finally:
        env.close()


# --- Navigate: driving through G_r ------------------------------------------------------------
def _set_robot(u, q, qvel=None):
    u.agent.robot.set_qpos(torch.as_tensor(q, dtype=torch.float32)[None])
    u.agent.robot.set_qvel(torch.zeros(1, 15) if qvel is None else qvel)


def test_driving_through_the_region_goal_is_not_a_navigate(make_subtask_env):
    env = make_subtask_env("Navigate", reward={"enabled": False})
    try:
        env.reset(seed=0)
        u = env.unwrapped
        member = u.fetch_spec.rest_qpos.copy()
        member[:3] = u.region.q[0, :3]
        _set_robot(u, member)
        assert bool(u.evaluate()["success"][0]), "at rest inside G_r is a success"
        fast = torch.zeros(1, 15)
        fast[0, 0] = -0.5
        _set_robot(u, member, fast)
        info = u.evaluate()
        assert bool(info["at_goal"][0]) and not bool(info["success"][0])
        arm = member.copy()
        arm[u.fetch_spec.index("shoulder_lift_joint")] += 0.5  # the arm off its rest pose
        _set_robot(u, arm)
        assert not bool(u.evaluate()["success"][0]), "Navigate success needs the arm at rest (MS-HAB's arm checks)"
    finally:
        env.close()


def test_navigate_point_modes_and_geodesic_distance(make_subtask_env):
    env = make_subtask_env(
        "Navigate",
        goal_mode="point",
        rules={"point_rule": "mshab", "point_tolerance": [2.0, 0.5]},
        reward={"enabled": False},
    )
    try:
        env.reset(seed=0)
        u = env.unwrapped
        t = u.sub.target.target.position
        q = u.fetch_spec.rest_qpos.copy()
        pose = u.region.member_poses()[0]
        q[:3] = pose
        _set_robot(u, q)
        info = u.evaluate()
        d = np.hypot(t[0] - pose[0], t[1] - pose[1])
        assert d < 2.0 and bool(info["at_goal"][0]) == (
            abs(np.angle(np.exp(1j * (np.arctan2(t[1] - pose[1], t[0] - pose[0]) - pose[2])))) <= 0.5
        )
        assert float(info["goal_distance"][0]) >= 0.0
        geo = u.rules.geodesic
        assert geo is not None
        xy = torch.as_tensor(u.spawn_poses[:, :2], dtype=torch.float32)
        straight = torch.linalg.norm(xy - torch.as_tensor(t[:2], dtype=torch.float32), dim=1)
        assert torch.all(geo.distance(xy) >= straight - 0.15), (
            "a geodesic is never (much) shorter than the straight line"
        )
    finally:
        env.close()


def test_geodesic_distance_goes_around_a_wall():
    from mpahrl.planning.geodesic import GeodesicField

    class Field:
        res, origin = 0.02, np.zeros(2)
        dist = np.full((200, 100), 5.0, np.float32)
        dist[90:110, :80] = 0.0  # a wall x in [1.8, 2.2], y in [0, 1.6]
        shape = dist.shape

    g = GeodesicField(Field(), 0.26, np.array([[3.0, 0.5]]))
    d = g.distance(np.array([[1.0, 0.5], [3.5, 0.5]]))
    assert d[0] > 3.0, "around the wall's end (1.6 m + 0.26 m up and back down), not the 2 m straight line"
    assert abs(d[1] - 0.5) < 0.05
    assert np.allclose(g.distance(torch.tensor([[1.0, 0.5], [3.5, 0.5]])).numpy(), d, atol=1e-5)


# --- Place: tossing ---------------------------------------------------------------------------
def test_a_tossed_object_passing_the_goal_is_not_placed(make_subtask_env):
    env = make_subtask_env("Place", task="tidy_house", reward={"enabled": False})
    try:
        env.reset(seed=0)
        u = env.unwrapped
        env.step(_zero())
        u.agent.robot.set_qpos(
            torch.as_tensor(u.fetch_spec.rest_qpos, dtype=torch.float32)[None] * 0 + u.agent.robot.get_qpos()
        )
        goal = u.goal_position()
        u.obj.set_pose(type(u.obj.pose).create_from_pq(p=goal, q=torch.tensor([[1.0, 0, 0, 0]])))
        u.obj.set_linear_velocity(torch.tensor([[0.0, 0.0, -1.5]]))
        info = u.evaluate()
        assert bool(info["obj_at_goal"][0]) and not bool(info["obj_at_rest"][0])
        assert not bool(info["success"][0])
        u.rules.cfg = dataclasses.replace(u.rules.cfg, object_at_rest=False)
        info = u.evaluate()
        assert bool(info["success"][0]) == bool(
            info["ee_rest"][0] & info["robot_rest"][0] & info["static"][0] & ~info["grasped"][0]
        )
    finally:
        env.close()


# --- Close: slamming --------------------------------------------------------------------------
def test_closing_from_afar_is_not_a_close(make_subtask_env):
    env = make_subtask_env("Close", reward={"enabled": False})
    try:
        env.reset(seed=0)
        u = env.unwrapped
        env.step(_zero())
        u.art.set_qpos(torch.zeros(1, 1))  # shut, with the robot at its spawn (far from the handle)
        info = u.evaluate()
        assert bool(info["articulation_done"][0]) and not bool(info["closed_near"][0])
        assert not bool(info["success"][0])
    finally:
        env.close()


# --- horizon, termination, stale contacts -----------------------------------------------------
def test_horizon_overrun_is_a_fail_and_truncates(make_subtask_env):
    env = make_subtask_env("Pick", rules={"horizon": 5})
    try:
        env.reset(seed=0)
        for t in range(5):
            _, _, term, trunc, info = env.step(_zero())
            assert not bool(term[0]), "continuous: nothing terminates early"
        assert bool(trunc[0]) and bool(info["fail"][0]) and bool(info["horizon_fail"][0])
    finally:
        env.close()


def test_episodic_success_pays_the_absorbing_value(make_subtask_env):
    env = make_subtask_env("Navigate", reward={"enabled": False})
    try:
        env.reset(seed=0)
        u = env.unwrapped
        q = u.fetch_spec.rest_qpos.copy()
        q[:3] = u.region.q[0, :3]
        _set_robot(u, q)
        info = u.evaluate()
        assert bool(info["success"][0])
        r = float(u.compute_normalized_dense_reward(None, None, info)[0])
        assert r >= 0.99 / 0.01, "a success step is worth staying in success at reward 1 forever"
    finally:
        env.close()


def test_a_new_episode_starts_without_the_last_ones_contacts(make_subtask_env):
    env = make_subtask_env("Pick", reward={"enabled": False})
    try:
        env.reset(seed=0)
        a = _zero()
        a[11] = 1.0  # drive into the table in front
        for _ in range(60):
            _, _, _, _, info = env.step(a)
        assert float(info["cumulative_force"][0]) > 0.0
        _, info = env.reset(seed=0)
        assert float(info["cumulative_force"][0]) == 0.0
        assert not bool(info["grasped"][0])
    finally:
        env.close()


def test_a_restored_state_continues_exactly(make_subtask_env):
    env = make_subtask_env("Open", reward={"q_star": "time"})
    try:
        env.reset(seed=1)
        rng = np.random.default_rng(0)
        acts = [torch.as_tensor(rng.uniform(-1, 1, 13), dtype=torch.float32) for _ in range(30)]
        for a in acts[:10]:
            env.step(a)
        u = env.unwrapped
        state = u.get_state_dict()
        first = _rollout(env, acts[10:])
        env.reset(seed=3)  # another episode in between
        u.set_state_dict(state)
        again = _rollout(env, acts[10:])
        assert np.allclose(first, again, rtol=1e-5, atol=1e-5), (first[:3], again[:3])
    finally:
        env.close()


def test_open_observes_the_object_inside_the_articulation(make_subtask_env):
    env = make_subtask_env("Open", reward={"enabled": False})  # the drawer, which holds the bowl
    try:
        obs, _ = env.reset(seed=0)
        u = env.unwrapped
        assert u.rules.observed_object() is u.scene_builder.movable_objects["bowl"]
        assert torch.linalg.norm(obs[0, 31:34]) > 0.1, "the bowl's pose in the base frame, not zeros"
    finally:
        env.close()


def test_navigate_stow_holds_the_arm_at_rest_whatever_the_policy_sends(make_subtask_env):
    """arm_control="stow": random torso/arm/gripper actions from an arm 0.4 rad off rest still
    end in robot_rest (torso within 0.01 m); with "policy" the same actions drift it away."""

    def drive(arm_control):
        env = make_subtask_env("Navigate", rules={"arm_control": arm_control}, reward={"enabled": False})
        try:
            env.reset(seed=0)
            u = env.unwrapped
            q = u.agent.robot.get_qpos()[0].clone()
            q[u.fetch_spec.index("shoulder_lift_joint")] += 0.4
            q[u.fetch_spec.index("torso_lift_joint")] -= 0.1
            _set_robot(u, q)
            gen = torch.Generator().manual_seed(0)
            for _ in range(60):
                a = torch.rand(1, 13, generator=gen) * 2 - 1
                a[0, 11:] = 0.0  # the base stands still
                env.step(a)
            return bool(u.evaluate()["robot_rest"][0])
        finally:
            env.close()

    assert drive("stow"), "the stowed arm is back at rest within 60 steps"
    assert not drive("policy"), "random arm actions do not keep the arm at rest"


def test_a_close_starts_at_ms_habs_articulation_levels_each_with_its_own_caches(make_subtask_env):
    """Close: every reset opens the articulation to one of ``articulation_levels`` spread over
    [f, 1] of its range (MS-HAB: uniform there); each level has its own G_r and spawn set (built
    for it, kept in files of their own), and a state saved at one level, restored after an
    episode at another, continues exactly."""
    env = make_subtask_env("Close", articulation_levels=2, reward={"q_star": "time"})
    try:
        u = env.unwrapped
        upper = u.ctx.layout.fixture(u.sub.articulation).links[0].joint.upper
        f = u.ctx.task.articulation(u.sub.articulation).open_fraction
        want = [(f + (1 - f) * (k + 0.5) / 2) * upper for k in range(2)]
        seen, spawns, regions = {}, {}, {}
        for seed in range(12):
            env.reset(seed=seed)
            q = float(u.art.get_qpos()[0, 0])
            k = int(np.argmin([abs(q - w) for w in want]))
            assert abs(q - want[k]) < 1e-4, (q, want)
            assert u._variant == k and u.articulation_level == k
            seen[k] = seed
            spawns[k], regions[k] = u.spawn_poses.copy(), u.region.digest()
            if len(seen) == 2:
                break
        assert len(seen) == 2, "both levels drawn in 12 resets"
        assert regions[0] != regions[1], "each level has its own G_r"
        files = {p.name for p in Path(u.spawn_dir).rglob(f"{u.sub.index:02d}_close_open*_standard.npz")}
        tags = [s.target.variant for s in u._variant_subs]
        assert all(any(t in n for n in files) for t in tags) and tags[0] != tags[1], (tags, files)
        env.reset(seed=seen[0])
        rng = np.random.default_rng(0)
        acts = [torch.as_tensor(rng.uniform(-1, 1, 13), dtype=torch.float32) for _ in range(20)]
        for a in acts[:5]:
            env.step(a)
        state = u.get_state_dict()
        first = _rollout(env, acts[5:])
        env.reset(seed=seen[1])  # an episode at the other level in between
        assert u._variant == 1
        u.set_state_dict(state)
        assert u._variant == 0 and np.allclose(u.spawn_poses, spawns[0])
        again = _rollout(env, acts[5:])
        assert np.allclose(first, again, rtol=1e-5, atol=1e-5), (first[:3], again[:3])
        fp = u.cache_fingerprint()
        assert fp["n_spawns"] == 2 * len(spawns[0]) and u._variant == 0
    finally:
        env.close()


def test_placement_variants_stand_on_the_receptacle_clear_of_the_others():
    """Pick's placement noise: the layout's own spot first, then draws within +-noise (uniform
    yaw), each inside the receptacle's surface (shrunk by 0.7 of the footprint radius, the
    layout's rule) and clear of the other objects on it; the same call gives the same spots."""
    import math

    from sims.scenes.layout import make_layout, object_spec
    from sims.scenes.placement_noise import SPACING, placement_variants

    layout = make_layout(0)
    obj = "mug" if any(p.object == "mug" for p in layout.placements) else layout.placements[-1].object
    pl = layout.placement(obj)
    fix, rec = layout.receptacles()[pl.receptacle]
    o = object_spec(obj)
    blocker = ("soup_can", np.asarray(pl.position) + [0.0, o.radius_xy + object_spec("soup_can").radius_xy + 0.04, 0.0])
    starts = placement_variants(layout, obj, [blocker], 12, 0.1, key="t")
    assert starts == placement_variants(layout, obj, [blocker], 12, 0.1, key="t")
    assert (starts[0].dx, starts[0].dy, starts[0].yaw) == (0.0, 0.0, pl.yaw)
    local0 = fix.to_local(pl.position[:2])
    assert np.allclose(fix.to_world(local0), pl.position[:2])
    moved = 0
    for v in starts[1:]:
        assert abs(v.dx) <= 0.1 and abs(v.dy) <= 0.1 and -math.pi <= v.yaw < math.pi
        local = local0 + [v.dx, v.dy]
        assert np.all(np.abs(local - rec.center[:2]) <= np.asarray(rec.half_extent) - 0.7 * o.radius_xy + 1e-9)
        w = fix.to_world(local)
        if (v.dx, v.dy) != (0.0, 0.0):
            moved += 1
            gap = float(np.hypot(*(w - blocker[1][:2]))) - o.radius_xy - object_spec("soup_can").radius_xy
            assert gap > SPACING - 1e-9
    assert moved >= 8, "most draws find a spot"
    assert len({round(v.yaw, 3) for v in starts}) == len(starts)


def test_a_pick_starts_at_placement_variants_each_with_its_own_caches(make_subtask_env):
    """Pick: every reset puts the object at one of ``placement_variants`` spots on its
    receptacle (variant 0 the layout's own), where it stays at rest; the grasp target and G_r
    move with it (each variant has its own map and spawn set, built for the state the
    simulation holds), and a state saved in one variant, restored after an episode in another,
    is back in its variant."""
    env = make_subtask_env("Pick", task="tidy_house", placement_variants=3, placement_noise=0.1)
    try:
        u = env.unwrapped
        pl = u.ctx.layout.placement(u.sub.target.target.ignore_bodies[0])
        seen, regions, scenes = {}, {}, {}
        for seed in range(20):
            env.reset(seed=seed)
            k = u.placement_variant
            assert k == u.start_variant and u.articulation_level == -1
            p0 = u.obj.pose.p[0].numpy().astype(np.float64)
            offset = np.asarray(u.sub.target.target.position) - p0
            for _ in range(10):
                env.step(_zero())
            p1 = u.obj.pose.p[0].numpy()
            assert np.linalg.norm(p1 - p0) < 0.005, "the object stands on its receptacle"
            if k == 0:
                assert np.allclose(p0, pl.position, atol=1e-4)
            seen[k], regions[k] = (p0, offset, seed), u.region.digest()
            u.ctx.set_state(u.sub)
            scenes[k] = u.ctx.twin.scene_fingerprint()
            if len(seen) == 3:
                break
        assert len(seen) == 3, "all three placements drawn in 20 resets"
        for k in (2, 0):  # placed after another variant (as prepare_caches does), not after a fresh reset
            u._place_variant(k)
            u.ctx.set_state(u.sub)
            assert u.ctx.twin.scene_fingerprint() == scenes[k], "the same start state as its resets"
        assert len({tuple(np.round(v[0], 4)) for v in seen.values()}) == 3, "three different spots"
        assert len(set(regions.values())) == 3, "each placement has its own G_r"
        for p0, offset, _ in seen.values():  # the grasp target moved with the object
            assert np.allclose(offset, seen[0][1], atol=0.03), (offset, seen[0][1])
        env.reset(seed=seen[1][2])
        state = u.get_state_dict()
        env.reset(seed=seen[2][2])
        u.set_state_dict(state)
        assert u.placement_variant == 1 and u.region.digest() == regions[1]
        assert np.allclose(u.obj.pose.p[0].numpy(), seen[1][0], atol=1e-4)
    finally:
        env.close()


def test_a_worker_missing_a_variants_map_is_told_how_to_build_it(make_subtask_env, tmp_path):
    """mpahrl build-regions builds the chain's own states only: a worker that finds a start-state
    variant's map missing is told to build the variants (cache_fingerprint, as mpahrl train
    does first), and after that the variant is found without building."""
    from mpahrl.errors import CacheMissingError

    env = make_subtask_env("Pick", task="tidy_house", region_dir=str(tmp_path / "r"), spawn_dir=str(tmp_path / "s"))
    try:
        u = env.unwrapped
        u.build_caches = False
        k = next(i for i in range(1, len(u._variant_subs)) if i != u._variant)
        with pytest.raises(CacheMissingError, match=r"start-state variant at.*cache_fingerprint\(\)") as e:
            u._place_variant(k)
        assert "build-regions" not in str(e.value)  # that command builds the chain's own states only
        u.build_caches = True
        u.cache_fingerprint()  # every variant's caches
        u.build_caches = False
        u._place_variant(k)
        assert u.placement_variant == k
    finally:
        env.close()


def test_placement_variants_are_a_pick_option(make_subtask_env):
    with pytest.raises(ConfigurationError, match="placement_variants is a Pick option"):
        make_subtask_env("Place", placement_variants=2)
    with pytest.raises(ConfigurationError, match="placement_noise"):
        make_subtask_env("Pick", placement_noise=-0.1)


def test_articulation_levels_are_a_close_option(make_subtask_env):
    with pytest.raises(ConfigurationError, match="articulation_levels is a Close option"):
        make_subtask_env("Pick", articulation_levels=3)
    with pytest.raises(ConfigurationError, match="articulation_levels"):
        make_subtask_env("Close", articulation_levels=0)


def test_a_planner_config_may_come_as_a_mapping(make_subtask_env):
    """``planner`` as a mapping (``mpahrl evaluate --env '{"planner": {...}}'``) is a typed
    PlannerConfig; an unknown field is named."""
    from mpahrl.planning.config import PlannerConfig, PlannerConfigError

    env = make_subtask_env("Navigate", planner={"arm_retries": 0})
    try:
        cfg = env.unwrapped.planner_config
        assert isinstance(cfg, PlannerConfig) and cfg.arm_retries == 0
    finally:
        env.close()
    with pytest.raises(PlannerConfigError, match="arm_retry"):
        make_subtask_env("Navigate", planner={"arm_retry": 0})
