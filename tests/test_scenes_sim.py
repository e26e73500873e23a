"""The embedded apartments in SAPIEN, and their Drake twins."""

from __future__ import annotations

import numpy as np
import pytest

from mpahrl.apps.scenes import open_apartment_env
from mpahrl.errors import ConfigurationError
from mpahrl.scene.drake_twin import DrakeSceneTwin, canonical_name
from sims.scenes.layout import N_LAYOUTS, make_layout


@pytest.fixture(scope="module")
def env0():
    env = open_apartment_env(0)
    yield env
    env.close()


@pytest.mark.parametrize("i", range(N_LAYOUTS))
def test_layout_builds_and_stays_put_for_100_steps(i):
    env = open_apartment_env(i)
    try:
        sb = env.unwrapped.scene_builder
        start = {n: o.pose.p[0].numpy().copy() for n, o in sb.movable_objects.items()}
        assert set(start) == {o.name for o in make_layout(i).objects}
        for _ in range(100):
            env.step(np.zeros(env.action_space.shape, dtype=np.float32))
        for n, o in sb.movable_objects.items():
            moved = float(np.linalg.norm(o.pose.p[0].numpy() - start[n]))
            assert moved < 0.01, f"layout {i}: {n} moved {moved * 100:.1f} cm with the robot idle"
        for name, art in sb.articulations.items():
            assert abs(float(art.qpos[0, 0])) < 0.01, f"{name} drifted open"
    finally:
        env.close()


@pytest.mark.parametrize("name, force_axis", [("kitchen_counter", "prismatic"), ("fridge", "revolute")])
def test_articulations_move_through_their_full_range(env0, name, force_axis):
    art = env0.unwrapped.scene_builder.articulations[name]._objs[0]
    link = art.get_links()[1]
    lo, hi = np.asarray(art.get_active_joints()[0].get_limits())[0]
    px = env0.unwrapped.scene.px
    saved = px.pack()
    try:

        def push(sign):
            if force_axis == "prismatic":
                axis = art.get_active_joints()[0].get_global_pose().to_transformation_matrix()[:3, 0]
                return sign * 60.0 * axis, np.zeros(3)
            axis = art.get_active_joints()[0].get_global_pose().to_transformation_matrix()[:3, 0]
            return np.zeros(3), sign * 40.0 * axis

        for _ in range(400):
            link.add_force_torque(*push(+1.0))
            px.step()
        opened = float(art.get_qpos()[0])
        assert opened >= lo + 0.95 * (hi - lo), f"{name} opened only to {opened:.3f} of [{lo}, {hi}]"
        for _ in range(400):
            link.add_force_torque(*push(-1.0))
            px.step()
        closed = float(art.get_qpos()[0])
        assert closed <= lo + 0.05 * (hi - lo), f"{name} closed only to {closed:.3f}"
    finally:
        px.unpack(saved)


def test_twin_has_the_same_collision_bodies(env0):
    import sapien.physx as px

    u = env0.unwrapped
    twin = DrakeSceneTwin(u.scene.sub_scenes[0], u.agent.robot._objs[0])
    robot_links = set(u.agent.robot._objs[0].get_links())
    expected = {}
    for e in u.scene.sub_scenes[0].entities:
        for c in e.components:
            kinds = (px.PhysxRigidStaticComponent, px.PhysxRigidDynamicComponent, px.PhysxArticulationLinkComponent)
            if isinstance(c, kinds) and c not in robot_links:
                if c.get_collision_shapes():
                    expected[canonical_name(e.name)] = len(c.get_collision_shapes())
    got = {n: tb.n_sapien_shapes for n, tb in twin.entities.items()}
    assert got == expected
    assert twin.collision_bodies() == expected  # one Drake geometry per PhysX shape (no triangle meshes here)
    assert set(twin.articulations) == {"kitchen_counter", "fridge"}


def test_twin_articulation_state_matches_sapien(env0):
    u = env0.unwrapped
    twin = DrakeSceneTwin(u.scene.sub_scenes[0], u.agent.robot._objs[0])
    for name, q in (("kitchen_counter", 0.33), ("fridge", 1.2)):
        art = u.scene_builder.articulations[name]._objs[0]
        saved = art.get_qpos()
        art.set_qpos(np.array([q], dtype=np.float32))
        twin.set_articulation_qpos(name, [q])
        link = art.get_links()[1]
        X = twin.plant.EvalBodyPoseInWorld(twin.plant_context, twin.entities[canonical_name(link.entity.name)].body)
        np.testing.assert_allclose(X.translation(), link.get_entity_pose().p, atol=1e-5)
        art.set_qpos(saved)
    with pytest.raises(ConfigurationError, match="outside"):
        twin.set_articulation_qpos("kitchen_counter", [0.9])
    with pytest.raises(ConfigurationError, match="unknown articulation"):
        twin.set_articulation_qpos("oven", [0.0])


def test_held_object_follows_the_gripper_and_collides_with_the_scene(env0, spec):
    u = env0.unwrapped
    twin = DrakeSceneTwin(u.scene.sub_scenes[0], u.agent.robot._objs[0])
    from pydrake.math import RigidTransform

    q = u.agent.robot.get_qpos()[0].numpy().astype(np.float64)
    twin.set_robot_q(q)
    twin.attach("apple", RigidTransform([0.0, 0.0, 0.0]))  # the apple between the fingers
    twin.set_robot_q(q)
    assert not twin.has_collisions(), twin.penetrations()  # touching the fingers is not a collision
    q2 = q.copy()
    q2[spec.index("root_x_axis_joint")] += 0.3
    twin.set_robot_q(q2)
    X_WG = twin.plant.EvalBodyPoseInWorld(twin.plant_context, twin.robot_bodies["gripper_link"])
    np.testing.assert_allclose(twin.object_pose("apple").translation(), X_WG.translation(), atol=1e-9)
    # drive the held apple into the west wall (x = 0) with the arm out front: the apple hits first
    q3 = q.copy()
    q3[spec.index("root_x_axis_joint")] = 0.38
    q3[spec.index("root_z_rotation_joint")] = np.pi
    twin.set_robot_q(q3)
    kinds = {k for k, *_ in twin.penetrations()}
    assert "held-scene" in kinds
    twin.detach()
    twin.set_robot_q(q3)
    assert "held-scene" not in {k for k, *_ in twin.penetrations()}
    with pytest.raises(ConfigurationError, match="unknown object"):
        twin.attach("pineapple")


def test_check_scene_catches_a_twin_that_disagrees(env0):
    """A twin whose drawer is open while SAPIEN's is closed must disagree near the counter."""
    from mpahrl.consistency.scene import SceneCheckConfig, check_scene

    u = env0.unwrapped
    twin = DrakeSceneTwin(u.scene.sub_scenes[0], u.agent.robot._objs[0])
    twin.set_articulation_qpos("kitchen_counter", [0.4])
    counter = make_layout(0).fixture("kitchen_counter")
    x0, y0, x1, y1 = counter.world_rect(0.3, -0.6, 1.1, 0.6)  # the floor in front of the drawer
    r = check_scene(
        env0, "layout00-broken", (x0, y0, x1, y1), SceneCheckConfig(n=150, arm_random_fraction=0.0), twin=twin
    )
    assert r.n_disagreements > 0 and r.agreement_outside_band < 0.99
    good = check_scene(env0, "layout00", (x0, y0, x1, y1), SceneCheckConfig(n=150, arm_random_fraction=0.0))
    assert good.agreement_outside_band == 1.0


def test_apartment_env_rejects_bad_kwargs():
    from mpahrl.robot.sapien_fetch import make_maniskill_env
    import sims.envs  # noqa: F401

    with pytest.raises(ConfigurationError, match="unknown layout 42"):
        make_maniskill_env("mpahrl/ApartmentScene-v0", layout=42, sim_backend="cpu", render_backend="none")
    with pytest.raises(ConfigurationError, match="unknown scene source"):
        make_maniskill_env("mpahrl/ApartmentScene-v0", scene="habitat", sim_backend="cpu", render_backend="none")


def test_the_fingers_may_close_on_a_grasped_object_the_palm_only_graze_it(env0):
    """Within ``allow_gripper_contact`` the finger pads may lie in the object; the palm counts
    as colliding once it lies deeper in it than PALM_CONTACT_DEPTH, and other robot links at
    any depth. Outside it any contact is a collision."""
    from pydrake.math import RigidTransform

    from mpahrl.robot.fetch_spec import PALM_DEPTH
    from mpahrl.scene.drake_twin import PALM_CONTACT_DEPTH
    from sims.scenes.layout import object_spec

    u = env0.unwrapped
    twin = DrakeSceneTwin(u.scene.sub_scenes[0], u.agent.robot._objs[0])
    twin.set_robot_q(u.agent.robot.get_qpos()[0].numpy().astype(np.float64))
    assert not twin.has_collisions()
    X_WG = twin.tcp_pose()
    hx = object_spec("sugar_box").dims[0]  # its half depth along the gripper's approach axis

    def box_at(x: float) -> None:  # the box turned as the gripper, its centre x ahead of the TCP
        twin.set_object_pose("sugar_box", X_WG @ RigidTransform([x, 0.0, 0.0]))

    box_at(0.0)  # between the fingers (the rest opening is narrower than the box): pads inside
    assert twin.has_collisions()
    with twin.allow_gripper_contact(["sugar_box"]):
        assert not twin.has_collisions()
        for depth, collides in ((0.6 * PALM_CONTACT_DEPTH, False), (2.0 * PALM_CONTACT_DEPTH, True), (0.03, True)):
            box_at(-PALM_DEPTH + hx - depth)  # the box's far face that deep behind the palm's face
            assert twin.has_collisions() == collides, depth
    box_at(-PALM_DEPTH + hx - 0.6 * PALM_CONTACT_DEPTH)
    assert twin.has_collisions()  # the allowance ends with the context


def test_the_gripper_may_touch_only_near_its_contact_zone(env0):
    """``gripper_contact_near``: the allowance holds while the TCP is within the zone's radius
    of its centre; farther away the fingers touching the allowed body are a collision (a hand
    sweeping a door panel on its way to the handle), and the allowance returns with the
    zone's end. A bad radius is a typed error."""
    from pydrake.math import RigidTransform

    u = env0.unwrapped
    twin = DrakeSceneTwin(u.scene.sub_scenes[0], u.agent.robot._objs[0])
    twin.set_robot_q(u.agent.robot.get_qpos()[0].numpy().astype(np.float64))
    X_WG = twin.tcp_pose()
    twin.set_object_pose("sugar_box", X_WG @ RigidTransform([0.0, 0.0, 0.0]))  # between the fingers
    p = X_WG.translation()
    with twin.allow_gripper_contact(["sugar_box"]):
        with twin.gripper_contact_near(p + [0.0, 0.0, 0.05], 0.06):
            assert not twin.has_collisions()  # 5 cm from the centre: inside
        with twin.gripper_contact_near(p + [0.0, 0.0, 0.08], 0.06):
            assert twin.has_collisions()  # 8 cm: the touch is a collision
        assert not twin.has_collisions()
        with pytest.raises(ConfigurationError, match="radius"):
            twin.gripper_contact_near(p, 0.0)
    assert twin.has_collisions()


def test_the_hand_sphere_holds_the_hand_at_any_finger_opening(env0):
    """The sphere the gripper allowance culls pairs with holds every hull vertex of the palm
    and the fingers, fingers closed, half open and open."""
    from mpahrl.robot.fetch_spec import FINGER_JOINTS, FINGER_LINKS, TCP_LINK
    from mpahrl.scene.bounding_spheres import hand_sphere

    u = env0.unwrapped
    twin = DrakeSceneTwin(u.scene.sub_scenes[0], u.agent.robot._objs[0])
    plant, insp, bodies = twin.plant, twin.scene_graph.model_inspector(), twin.robot_bodies
    c, r = hand_sphere(plant, insp, twin.robot, bodies[TCP_LINK], [bodies[n] for n in FINGER_LINKS], FINGER_JOINTS)
    ctx = plant.CreateDefaultContext()
    farthest = 0.0
    for f in (0.0, 0.5, 1.0):
        for n in FINGER_JOINTS:
            j = plant.GetJointByName(n, twin.robot)
            lo, hi = j.position_lower_limits()[0], j.position_upper_limits()[0]
            j.set_translation(ctx, lo + f * (hi - lo))
        for n in (TCP_LINK, *FINGER_LINKS):
            X_PB = plant.CalcRelativeTransform(ctx, bodies[TCP_LINK].body_frame(), bodies[n].body_frame())
            for g in plant.GetCollisionGeometriesForBody(bodies[n]):
                hull = insp.GetShape(g).GetConvexHull()
                X_PG = X_PB @ insp.GetPoseInFrame(g)
                for i in range(hull.num_vertices()):
                    farthest = max(farthest, float(np.linalg.norm(X_PG.multiply(hull.vertex(i)) - c)))
    assert farthest <= r + 1e-9
    assert r < 0.2  # a bound that culls: the hand is about 0.25 m long


def test_the_gripper_allowance_culls_only_pairs_that_are_apart(env0):
    """The allowance's sphere culling answers as one Drake query per pair does, for the palm
    in the zone, the whole hand outside it and the clearance, on random arm configurations
    with the allowed box placed at random around the hand, moved inside the context (its
    cached sphere must follow)."""
    from pydrake.math import RigidTransform, RollPitchYaw

    from mpahrl.robot.fetch_spec import ARM_JOINTS
    from mpahrl.scene.drake_twin import PALM_CONTACT_DEPTH

    u = env0.unwrapped
    twin = DrakeSceneTwin(u.scene.sub_scenes[0], u.agent.robot._objs[0])
    q0 = u.agent.robot.get_qpos()[0].numpy().astype(np.float64)
    spec = twin.spec
    rng = np.random.default_rng(0)
    lo, hi = spec.sample_bounds()
    arm = spec.indices(ARM_JOINTS)

    def brute(pairs, below):
        qo = twin.query_object()
        return any(qo.ComputeSignedDistancePairClosestPoints(a, b).distance < below for a, b in pairs)

    def brute_clearance(cap):
        qo, d = twin.query_object(), cap
        for sd in qo.ComputeSignedDistancePairwiseClosestPoints(cap):
            a, b = twin._owner.get(sd.id_A), twin._owner.get(sd.id_B)
            if a is not None and b is not None and (a[0] == "scene") != (b[0] == "scene"):
                d = min(d, sd.distance)
        for a, b in twin._palm_pairs:
            d = min(d, qo.ComputeSignedDistancePairClosestPoints(a, b).distance + PALM_CONTACT_DEPTH)
        return d

    hits = {"palm": 0, "grip": 0}
    with twin.allow_gripper_contact(["sugar_box"]):
        for _ in range(150):
            q = q0.copy()
            q[arm] = rng.uniform(lo[arm], hi[arm])
            twin.set_robot_q(q)
            p = twin.tcp_pose().translation()
            offset = rng.normal(0.0, 0.08, 3)
            twin.set_object_pose("sugar_box", RigidTransform(RollPitchYaw(rng.uniform(-3, 3, 3)), p + offset))
            palm = brute(twin._palm_pairs, -PALM_CONTACT_DEPTH)
            grip = brute(twin._grip_pairs, 0.0)
            hits["palm"] += palm
            hits["grip"] += grip
            assert twin.gripper_allowance_exceeded() == palm
            with twin.gripper_contact_near(p + [0.0, 0.0, 1.0], 0.5):  # the TCP outside the zone
                assert twin.gripper_allowance_exceeded() == grip
            assert twin.scene_clearance(0.25) == pytest.approx(brute_clearance(0.25), abs=1e-12)
    assert hits["palm"] > 10 and 150 - hits["grip"] > 10  # both answers occur


def test_a_collision_tolerance_lets_only_a_graze_pass(env0):
    """``has_collisions(tolerance)``: a box grazing the robot's base a few hundredths of a
    millimetre deep passes a tolerance of 0.1 mm (what the path verification allows), one
    2 mm deep does not; without a tolerance both collide."""
    from pydrake.math import RigidTransform

    u = env0.unwrapped
    twin = DrakeSceneTwin(u.scene.sub_scenes[0], u.agent.robot._objs[0])
    q = u.agent.robot.get_qpos()[0].numpy().astype(np.float64)
    twin.set_robot_q(q)
    c, s = np.cos(q[2]), np.sin(q[2])
    ahead = np.array([q[0] + 1.0 * c, q[1] + 1.0 * s, 0.15])  # 1 m in front of the base, at its height
    twin.set_object_pose("sugar_box", RigidTransform(ahead))
    gap = min(v for (a, b), v in twin.robot_scene_distances(2.0).items() if b == "sugar_box")
    toward = -np.array([c, s, 0.0])
    for depth, tolerated in ((2e-5, True), (2e-3, False)):
        twin.set_object_pose("sugar_box", RigidTransform(ahead + (gap + depth) * toward))
        deepest = max(d for _, _, b, d in twin.penetrations() if b == "sugar_box")
        assert 0 < deepest <= 1.5 * depth, (depth, deepest)
        assert twin.has_collisions()
        assert twin.has_collisions(1e-4) != tolerated, depth


def test_a_placed_apple_stops_rolling(env0):
    """PhysX has no rolling resistance: a sphere set down with a few mm/s rolled on until it
    left its goal. With SPHERE_ROLLING_DAMPING the embedded apple, rolling at 3 cm/s along the
    floor, has nearly stopped within a second, less than 2 cm on."""
    import torch
    from mani_skill.utils.structs.pose import Pose

    u = env0.unwrapped
    apple = u.scene_builder.movable_objects["apple"]
    p0 = torch.tensor([[2.0, 2.0, 0.0401]])  # on the floor, clear of the furniture and the robot
    apple.set_pose(Pose.create_from_pq(p0, torch.tensor([[1.0, 0.0, 0.0, 0.0]])))
    v = 0.03
    apple.set_linear_velocity(torch.tensor([[v, 0.0, 0.0]]))
    apple.set_angular_velocity(torch.tensor([[0.0, v / 0.04, 0.0]]))  # rolling, not sliding
    dt = 1.0 / u.sim_freq
    for _ in range(int(1.0 / dt)):
        u.scene.px.step()
    travelled = float(torch.linalg.norm(apple.pose.p[0, :2] - p0[0, :2]))
    assert travelled < 0.6 * v * 1.0, travelled  # undamped it rolls the full 3 cm (and on)
    assert float(torch.linalg.norm(apple.linear_velocity[0])) < 0.2 * v
