"""Non-convex static meshes (ReplicaCAD's stages are such) are mirrored shape for shape, not
replaced by their convex hull, and Drake agrees with PhysX about them."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def l_wall_scene(tmp_path_factory):
    import sapien
    import trimesh

    from mpahrl.paths import maniskill_fetch_urdf

    d = tmp_path_factory.mktemp("mesh")
    wall = trimesh.util.concatenate(
        [
            trimesh.creation.box([2.0, 0.1, 1.5]).apply_translation([1.0, 0.0, 0.75]),
            trimesh.creation.box([0.1, 2.0, 1.5]).apply_translation([0.0, 1.0, 0.75]),
        ]
    )
    wall.export(d / "l_wall.obj")
    scene = sapien.Scene()
    loader = scene.create_urdf_loader()
    loader.fix_root_link = True
    robot = loader.load(str(maniskill_fetch_urdf()))
    b = scene.create_actor_builder()
    b.add_nonconvex_collision_from_file(str(d / "l_wall.obj"))
    b.initial_pose = sapien.Pose([1.0, 1.0, 0.0])
    b.build_static(name="l_wall")
    return scene, robot


def test_l_shaped_mesh_is_not_its_hull_and_agrees_with_physx(l_wall_scene, spec):
    from mpahrl.consistency.scene import SapienSceneProbe
    from mpahrl.scene.drake_twin import DrakeSceneTwin

    scene, robot = l_wall_scene
    twin = DrakeSceneTwin(scene, robot)
    assert twin.entities["l_wall"].n_sapien_shapes == 1 and len(twin.entities["l_wall"].geometries) >= 12
    probe = SapienSceneProbe(scene.physx_system, robot)
    ix, iy = spec.index("root_x_axis_joint"), spec.index("root_y_axis_joint")
    q = spec.rest_qpos
    q[ix], q[iy] = 1.7, 1.7  # inside the corner: free, although inside the L's convex hull
    twin.set_robot_q(q)
    assert not twin.robot_scene_penetrations()
    assert not [k for k, sep in probe.contacts(q).items() if sep < 0]
    rng = np.random.default_rng(0)
    agree = n = 0
    for _ in range(120):
        q = spec.rest_qpos
        q[ix], q[iy] = rng.uniform(0.3, 3.2, 2)
        q[spec.index("root_z_rotation_joint")] = rng.uniform(-np.pi, np.pi)
        twin.set_robot_q(q)
        dist = twin.robot_scene_distances(0.01)
        if dist and min(abs(v) for v in dist.values()) < 0.01:
            continue  # within the 1 cm band
        d = bool(twin.robot_scene_penetrations())
        s = any(sep < 0 for sep in probe.contacts(q).values())
        agree += d == s
        n += 1
    assert n >= 80 and agree / n >= 0.99, (agree, n)
