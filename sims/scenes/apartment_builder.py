"""ManiSkill3 ``SceneBuilder`` for the embedded procedural apartments.

Follows ManiSkill's conventions: ``build(build_config_idxs)`` creates every actor and
articulation (one layout per parallel env, grouped so that envs sharing a layout share one
batched build), ``initialize(env_idx)`` puts objects, articulations and the robot at their
start state. Works on the cpu backend (one env) and the gpu backend (many envs; every layout
has the same object and articulation names, so they merge into batched views).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import sapien
import torch

from mani_skill.agents.robots.fetch.fetch import FETCH_WHEELS_COLLISION_BIT
from mani_skill.utils.building.ground import build_ground
from mani_skill.utils.scene_builder.scene_builder import SceneBuilder
from mani_skill.utils.structs import Actor, Articulation
from mpahrl.geometry import yaw_quat
from sims.scenes.layout import (
    BOWL_FOOT,
    GRID_RES,
    N_LAYOUTS,
    BoxPart,
    Fixture,
    Layout,
    ObjectSpec,
    bowl_flare,
    bowl_wall_radius,
    make_layout,
    occupancy_grid,
)

FIXTURE_DENSITY = 500.0
"""kg/m^3 of moving fixture parts (drawer 3.6 kg, fridge door 14 kg)."""
JOINT_DAMPING = 5.0
JOINT_FRICTION = 0.05


def _quat_x_to(axis) -> list[float]:
    """wxyz quaternion rotating +x onto unit ``axis`` (SAPIEN joints act along/about x)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    x = np.array([1.0, 0.0, 0.0])
    c = float(x @ a)
    if c > 1 - 1e-12:
        return [1.0, 0.0, 0.0, 0.0]
    if c < -1 + 1e-12:
        return [0.0, 0.0, 0.0, 1.0]
    v = np.cross(x, a)
    q = np.array([1.0 + c, *v])
    return list(q / np.linalg.norm(q))


def _material(color) -> sapien.render.RenderMaterial:
    return sapien.render.RenderMaterial(base_color=list(color), roughness=0.7)


def _add_boxes(builder, parts: tuple[BoxPart, ...], density: float | None = None, visual: bool = True) -> None:
    for p in parts:
        pose = sapien.Pose(p=list(p.center))
        if density is None:
            builder.add_box_collision(pose, half_size=list(p.half_size))
        else:
            builder.add_box_collision(pose, half_size=list(p.half_size), density=density)
        if visual:
            builder.add_box_visual(pose, half_size=list(p.half_size), material=_material(p.color))


_Y90 = [math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0]  # x axis -> -z: cylinders stand upright


def add_object_shapes(builder, o: ObjectSpec) -> None:
    """Collision and visual shapes of a graspable object, origin at its centre, with the
    density that gives it its nominal mass."""
    d = o.dims
    shapes: list[tuple[str, sapien.Pose, tuple]] = []
    if o.shape == "box":
        shapes.append(("box", sapien.Pose(), (d[0], d[1], d[2])))
    elif o.shape == "sphere":
        shapes.append(("sphere", sapien.Pose(), (d[0],)))
    elif o.shape == "cylinder":
        shapes.append(("cylinder", sapien.Pose(q=_Y90), (d[0], d[1])))
    elif o.shape == "mug":
        shapes.append(("cylinder", sapien.Pose(q=_Y90), (d[0], d[1])))
        shapes.append(("box", sapien.Pose(p=[d[0] + 0.012, 0, 0]), (0.012, 0.006, d[1] * 0.6)))
    elif o.shape == "bottle":
        r, hb, rn, hn = d
        shapes.append(("cylinder", sapien.Pose(p=[0, 0, -hn], q=_Y90), (r, hb)))
        shapes.append(("cylinder", sapien.Pose(p=[0, 0, hb], q=_Y90), (rn, hn)))
    elif o.shape == "bowl":
        r, hh, t = d
        shapes.append(("cylinder", sapien.Pose(p=[0, 0, -hh + 0.005], q=_Y90), (r * BOWL_FOOT, 0.005)))
        n = 10
        seg = r * math.tan(math.pi / n) * 1.05
        # walls flare outwards along bowl_wall_radius, from the foot to the rim: each box is
        # turned about its tangent by the flare angle
        r0, r1 = bowl_wall_radius(o, -hh), bowl_wall_radius(o, hh)
        flare = bowl_flare(o)
        half_len = math.hypot(hh, (r1 - r0) / 2)
        tilt = [math.cos(flare / 2), 0.0, math.sin(flare / 2), 0.0]  # +flare about y: the top leans out
        rm = (r0 + r1) / 2
        for k in range(n):
            a = 2 * math.pi * k / n
            shapes.append(
                (
                    "box",
                    sapien.Pose(
                        p=[rm * math.cos(a), rm * math.sin(a), 0.0],
                        q=(sapien.Pose(q=yaw_quat(a)) * sapien.Pose(q=tilt)).q,
                    ),
                    (t / 2, seg, half_len),
                )
            )
    else:  # pragma: no cover - OBJECTS is a closed list
        raise ValueError(o.shape)
    volume = 0.0
    for kind, _, a in shapes:
        volume += {
            "box": lambda a: 8 * a[0] * a[1] * a[2],
            "sphere": lambda a: 4 / 3 * math.pi * a[0] ** 3,
            "cylinder": lambda a: math.pi * a[0] ** 2 * 2 * a[1],
        }[kind](a)
    density = o.mass / volume
    mat = _material(o.color)
    for kind, pose, a in shapes:
        if kind == "box":
            builder.add_box_collision(pose, half_size=list(a), density=density)
            builder.add_box_visual(pose, half_size=list(a), material=mat)
        elif kind == "sphere":
            builder.add_sphere_collision(pose, radius=a[0], density=density)
            builder.add_sphere_visual(pose, radius=a[0], material=mat)
        else:
            builder.add_cylinder_collision(pose, radius=a[0], half_length=a[1], density=density)
            builder.add_cylinder_visual(pose, radius=a[0], half_length=a[1], material=mat)


SPHERE_ROLLING_DAMPING = 7.0
"""1/s of angular damping on a spherical object: PhysX has no rolling resistance, so a sphere
set down with a few mm/s rolls on for ever (a placed apple rolled 15 cm off its goal during
the next Navigate and broke SetTable's progressive check); a real apple's flattened, uneven
body stops within a second. Rolling couples the spin to the translation, so a solid sphere's
rolling speed decays at 2/7 of this rate: 2 /s."""


class ApartmentSceneBuilder(SceneBuilder):
    """The embedded apartments; ``build_configs`` are layout indices 0..N_LAYOUTS-1."""

    builds_lighting = False

    def __init__(self, env, robot_init_qpos_noise: float = 0.0):
        super().__init__(env, robot_init_qpos_noise=robot_init_qpos_noise)
        self.build_configs = list(range(N_LAYOUTS))
        self.build_config_idxs: list[int] = []
        self.layouts: list[Layout] = []

    # --- build ---------------------------------------------------------------------------
    def build(self, build_config_idxs: int | list[int]):
        n = self.env.num_envs
        if isinstance(build_config_idxs, int):
            build_config_idxs = [build_config_idxs] * n
        if len(build_config_idxs) != n:
            raise ValueError(f"need one layout per env ({n}), got {build_config_idxs}")
        self.build_config_idxs = list(build_config_idxs)
        self.layouts = [make_layout(i) for i in self.build_config_idxs]
        self.scene_objects, self.movable_objects, self.articulations = {}, {}, {}
        self.ground = build_ground(self.scene)
        self.ground.set_collision_group_bit(group=2, bit_idx=FETCH_WHEELS_COLLISION_BIT, bit=1)

        groups: dict[int, list[int]] = {}
        for env_i, idx in enumerate(self.build_config_idxs):
            groups.setdefault(idx, []).append(env_i)
        parts_by_name: dict[str, list] = {}
        for idx, envs in groups.items():
            layout = make_layout(idx)
            tag = f"L{idx}"
            # walls: one static actor
            b = self.scene.create_actor_builder()
            _add_boxes(b, layout.walls)
            b.set_scene_idxs(envs)
            b.initial_pose = sapien.Pose()
            parts_by_name.setdefault("walls", []).append(b.build_static(name=f"{tag}_walls"))
            for f in layout.fixtures:
                pose = sapien.Pose(p=[f.x, f.y, 0.0], q=yaw_quat(f.yaw))
                if f.articulated:
                    art = self._build_fixture_articulation(f, pose, envs, f"{tag}_{f.name}")
                    parts_by_name.setdefault(f.name, []).append(art)
                else:
                    b = self.scene.create_actor_builder()
                    _add_boxes(b, f.parts)
                    b.set_scene_idxs(envs)
                    b.initial_pose = pose
                    parts_by_name.setdefault(f.name, []).append(b.build_static(name=f"{tag}_{f.name}"))
            for o in layout.objects:
                b = self.scene.create_actor_builder()
                add_object_shapes(b, o)
                b.set_scene_idxs(envs)
                p = layout.placement(o.name)
                b.initial_pose = sapien.Pose(p=list(p.position), q=yaw_quat(p.yaw))
                actor = b.build(name=f"{tag}_{o.name}")
                if o.shape == "sphere":
                    for body in actor._bodies:
                        body.set_angular_damping(SPHERE_ROLLING_DAMPING)
                parts_by_name.setdefault(o.name, []).append(actor)
        for name, items in parts_by_name.items():
            merged = (
                items[0]
                if len(items) == 1
                else (
                    Articulation.merge(items, name=name)
                    if isinstance(items[0], Articulation)
                    else Actor.merge(items, name=name)
                )
            )
            if isinstance(merged, Articulation):
                self.articulations[name] = merged
            else:
                self.scene_objects[name] = merged
                if name in {o.name for o in self.layouts[0].objects}:
                    self.movable_objects[name] = merged

    def _build_fixture_articulation(self, f: Fixture, pose: sapien.Pose, envs: list[int], name: str) -> Articulation:
        ab = self.scene.create_articulation_builder()
        ab.initial_pose = pose
        ab.set_scene_idxs(envs)
        root = ab.create_link_builder()
        root.set_name(f"{f.name}_body")
        _add_boxes(root, f.parts)
        for link in f.links:
            lb = ab.create_link_builder(root)
            lb.set_name(link.name)
            _add_boxes(lb, link.parts, density=FIXTURE_DENSITY)
            j = link.joint
            jpose = sapien.Pose(p=list(j.origin), q=_quat_x_to(j.axis))
            lb.set_joint_name(j.name)
            lb.set_joint_properties(
                type="prismatic" if j.type == "prismatic" else "revolute_unwrapped",
                limits=[[j.lower, j.upper]],
                pose_in_parent=jpose,
                pose_in_child=jpose,
                friction=JOINT_FRICTION,
                damping=JOINT_DAMPING,
            )
        return ab.build(name=name, fix_root_link=True)

    # --- initialize ----------------------------------------------------------------------
    def robot_start(self, layout: Layout) -> tuple[float, float, float]:
        """A collision-free base pose in the kitchen's free area (deterministic per layout)."""
        return robot_start_pose(layout.index)

    def initialize(self, env_idx: torch.Tensor, init_config_idxs: list[int] | None = None):
        env_list = env_idx.tolist() if isinstance(env_idx, torch.Tensor) else list(env_idx)
        for name, obj in self.movable_objects.items():
            p = torch.zeros((len(env_list), 7))
            for k, e in enumerate(env_list):
                pl = self.layouts[e].placement(name)
                p[k, :3] = torch.tensor(pl.position)
                p[k, 3:] = torch.tensor(yaw_quat(pl.yaw))
            obj.set_pose(sapien_pose_batch(p))
            obj.set_linear_velocity(torch.zeros((len(env_list), 3)))
            obj.set_angular_velocity(torch.zeros((len(env_list), 3)))
        for art in self.articulations.values():
            art.set_qpos(art.qpos[env_idx] * 0)
            art.set_qvel(art.qvel[env_idx] * 0)
        agent = self.env.agent
        qpos = agent.keyframes["rest"].qpos.copy()
        starts = torch.tensor([self.robot_start(self.layouts[e]) for e in env_list], dtype=torch.float32)
        q = torch.as_tensor(qpos, dtype=torch.float32).repeat(len(env_list), 1)
        q[:, :3] = starts
        agent.reset(q)


def sapien_pose_batch(p: torch.Tensor):
    from mani_skill.utils.structs.pose import Pose

    return Pose.create_from_pq(p=p[:, :3], q=p[:, 3:])


@functools.lru_cache(maxsize=None)
def robot_start_pose(index: int) -> tuple[float, float, float]:
    """The free grid cell nearest the kitchen centre (2, 3) of layout ``index``, facing +x."""
    layout = make_layout(index)
    free = ~occupancy_grid(layout.walls, layout.fixtures)
    xs = (np.arange(free.shape[0]) + 0.5) * GRID_RES
    ys = (np.arange(free.shape[1]) + 0.5) * GRID_RES
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    d = np.where(free, np.hypot(X - 2.0, Y - 3.0), np.inf)
    i, j = np.unravel_index(np.argmin(d), d.shape)
    return float(xs[i]), float(ys[j]), 0.0
