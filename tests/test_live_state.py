"""The Drake twin follows the simulation: a subtask's start state is placed in SAPIEN and read
back (objects placed by earlier subtasks, an object in an opened drawer), region maps are
hashed by it, and a held object is attached with the grasp the simulation actually has."""

from __future__ import annotations

import numpy as np
import pytest
import torch


def _twin_xyz(twin, name):
    return np.asarray(twin.object_pose(name).translation())


def test_start_state_has_earlier_objects_on_their_goals_and_the_bowl_in_the_open_drawer(make_subtask_env):
    env = make_subtask_env("Place", task="tidy_house", target=1, reward={"enabled": False})
    try:
        env.reset(seed=0)
        u = env.unwrapped
        first = next(s.object for s in u.ctx.task.subtasks if s.type == "place")
        goal = np.asarray(u.ctx.task.object(first).goal_position)
        sim = u.scene_builder.movable_objects[first].pose.p[0].numpy()
        assert np.allclose(sim, goal, atol=1e-4), "the first object stands on its goal in the simulation"
        u.ctx.set_state(u.sub)
        assert np.allclose(_twin_xyz(u.ctx.twin, first), sim, atol=1e-5), "and in the twin the map was built in"
    finally:
        env.close()
    env = make_subtask_env("Pick", reward={"enabled": False})  # SetTable: the bowl in the opened drawer
    try:
        env.reset(seed=0)
        u = env.unwrapped
        sim = u.obj.pose.p[0].numpy()
        from sims.scenes.grasp_points import grasp_point
        from sims.scenes.layout import object_spec

        rim = grasp_point(object_spec("bowl"), sim, u.sub.target.target.families[0])
        assert np.linalg.norm(rim - sim) > 0.05, "the bowl is taken by its rim, not its centre"
        assert np.allclose(rim, u.sub.target.target.position, atol=1e-4), "the pick target is where the bowl is"
        u.ctx.set_state(u.sub)
        assert np.allclose(_twin_xyz(u.ctx.twin, "bowl"), sim, atol=1e-5)
    finally:
        env.close()


def test_a_map_for_another_start_state_is_stale(make_subtask_env, env_cache):
    """The region map is hashed by the recorded start state: moving an object in it makes the
    stored map stale (rebuilt, not reused)."""
    from mpahrl.region_goal.storage import StaleRegionMapError, load_region, robot_model_hash
    from sims.scenes.region_cache import map_path
    from sims.scenes.twin_sync import read_sim_state

    env = make_subtask_env("Place", task="tidy_house", target=1, reward={"enabled": False})
    try:
        env.reset(seed=0)
        u = env.unwrapped
        path = map_path(env_cache / "regions", u.layout_index, u.task_name, u.sub.target)
        u.ctx.set_state(u.sub)
        from dataclasses import asdict

        from mpahrl.region_goal.builder import RegionBuildConfig

        cfg = asdict(RegionBuildConfig(res=0.1, n_yaw=18))
        load_region(path, robot_model_hash(), u.ctx.twin.scene_fingerprint(), cfg)  # current: loads
        state = read_sim_state(u.scene_builder.movable_objects, u.scene_builder.articulations)
        first = next(s.object for s in u.ctx.task.subtasks if s.type == "place")
        state.object_poses[first] = state.object_poses[first].copy()
        state.object_poses[first][0, 3] += 0.3  # the can 30 cm further along the table
        assert u.ctx.record_start_state(u.sub, state)
        u.ctx.set_state(u.sub)
        try:
            load_region(path, robot_model_hash(), u.ctx.twin.scene_fingerprint(), cfg)
            raise AssertionError("a map built for another start state was accepted")
        except StaleRegionMapError:
            pass
    finally:
        env.close()


def test_sync_attaches_the_held_object_with_the_real_grasp(make_subtask_env):
    from sims.scenes.twin_sync import read_sim_state, sync_twin

    env = make_subtask_env("Place", task="tidy_house", reward={"enabled": False})
    try:
        env.reset(seed=0)
        u = env.unwrapped
        a = torch.zeros(13)
        a[11] = 0.5
        for _ in range(5):  # drive a little: the held object settles in the fingers
            env.step(a)
        sb = u.scene_builder
        sync_twin(
            u.ctx.twin, read_sim_state(sb.movable_objects, sb.articulations, u.agent.robot), held=u.sub.held_object
        )
        twin = u.ctx.twin
        X_WG = u.agent.tcp.pose.to_transformation_matrix()[0].numpy()
        X_WO = u.obj.pose.to_transformation_matrix()[0].numpy()
        X_GO_sim = np.linalg.inv(X_WG) @ X_WO
        X_GO_twin = twin._attached[1].GetAsMatrix4()
        assert np.allclose(X_GO_twin, X_GO_sim, atol=1e-4)
        q = u.agent.robot.get_qpos()[0].numpy().astype(np.float64)
        q[0] += 0.2  # moving the robot carries the object along at the real grasp
        twin.set_robot_q(q, validate=False)
        moved = twin.object_pose(u.sub.held_object).translation()
        assert not np.allclose(moved, X_WO[:3, 3], atol=0.05)
        for name, art in sb.articulations.items():
            j = twin.articulations[name]["joints"][0][1]
            v = (
                j.get_translation(twin.plant_context)
                if j.type_name() == "prismatic"
                else j.get_angle(twin.plant_context)
            )
            assert abs(v - float(art.get_qpos()[0, 0])) < 1e-6
    finally:
        u.ctx.twin.detach()
        env.close()


def test_a_live_map_is_updated_from_a_kept_one_when_little_moved(make_subtask_env):
    """The next live state of the same target, with one earlier object set down 3 cm off, gets
    the kept map updated (not rebuilt), equal to a full build; the old state's map stays."""
    from mpahrl.region_goal.builder import RegionBuildConfig, build_region
    from sims.scenes.twin_sync import read_sim_state

    cfg = RegionBuildConfig(res=0.1, n_yaw=18)
    env = make_subtask_env("Place", task="tidy_house", target=1, reward={"enabled": False})
    try:
        env.reset(seed=0)
        u = env.unwrapped
        state = read_sim_state(u.scene_builder.movable_objects, u.scene_builder.articulations)
        u.ctx.record_start_state(u.sub, state)
        first = u.ctx.live_region(u.sub, cfg)
        assert "updated_from" not in first.meta
        moved = read_sim_state(u.scene_builder.movable_objects, u.scene_builder.articulations)
        placed = next(s.object for s in u.ctx.task.subtasks if s.type == "place")
        moved.object_poses[placed] = moved.object_poses[placed].copy()
        moved.object_poses[placed][:2, 3] += (0.03, -0.02)
        assert u.ctx.record_start_state(u.sub, moved)
        upd = u.ctx.live_region(u.sub, cfg)
        assert upd.meta.get("updated_from") == first.meta["scene_fingerprint"]
        u.ctx.set_state(u.sub)
        full = build_region(u.ctx.twin, u.sub.target.target, cfg)
        assert np.array_equal(upd.mask, full.mask) and np.array_equal(upd.q, full.q)
        assert u.ctx.live_region(u.sub, cfg) is upd  # kept under the new state's digest
    finally:
        env.close()


def test_a_live_target_takes_a_joint_a_hair_past_its_limit_as_the_simulation_holds_it(make_subtask_env):
    """PhysX holds a shut door a little past its limit (measured: -2.5e-6 rad, in a SetTable
    chain on layout 8, which stopped the whole evaluation with a ConfigurationError); the twin
    takes it at the limit. A value far out of range is still an error."""
    from mpahrl.errors import ConfigurationError
    from sims.scenes.subtask_targets import live_target
    from sims.scenes.twin_sync import read_sim_state

    env = make_subtask_env("Close", reward={"enabled": False}, target=1)
    try:
        env.reset(seed=0)
        u = env.unwrapped
        sb = u.scene_builder
        state = read_sim_state(sb.movable_objects, sb.articulations, u.agent.robot)
        state.articulation_qpos["fridge"] = np.array([-2.5e-6])
        st = live_target(u.ctx.twin, u.ctx.layout, u.sub.target, state)
        assert st.articulation_qpos["fridge"] == 0.0
        with pytest.raises(ConfigurationError, match="outside"):
            u.ctx.twin.set_articulation_qpos("fridge", [-0.1])
    finally:
        env.close()
