"""The Drake twin of a SAPIEN scene: the Fetch from drake_models plus every other actor and
articulation of the scene, derived from the SAPIEN scene itself (collision shapes, poses,
joints, joint states and collision groups), so that any ManiSkill scene gets one.

* static actors become geometry on the world body;
* dynamic actors become free bodies whose pose can be set (``set_object_pose``);
* articulations become their own model instances with the same joints
  (``set_articulation_qpos``); a fixed root is welded where it stands;
* PhysX's collision-group rule (``collide = (a0 & b1 or b0 & a1) and not (a2 & b2)``) is
  mirrored as Drake collision filters between robot and scene; scene-vs-scene pairs are
  filtered out, because the twin answers one question: does the robot (and what it holds)
  touch the scene;
* a held object can be attached to the gripper (``attach``): it then follows the TCP and is
  checked against the scene, but not against the fingers that hold it.

Configurations are in SAPIEN order.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mpahrl.errors import ConfigurationError
from mpahrl.robot.drake_fetch import Penetration, add_fetch, apply_srdf_filters
from mpahrl.robot.fetch_spec import BASE_LINK, FINGER_JOINTS, FINGER_LINKS, TCP_LINK, FetchSpec, load_fetch_spec
from mpahrl.scene.shapes import drake_shapes, sapien_pose_to_rigid_transform

_PREFIX = re.compile(r"^scene-\d+_(L\d+_)?")


def canonical_name(entity_name: str) -> str:
    """Strip ManiSkill's sub-scene prefix (``scene-0_``) and mpahrl's layout tag (``L3_``)."""
    return _PREFIX.sub("", entity_name)


def _groups_collide(a, b) -> bool:
    return bool(((a[0] & b[1]) or (b[0] & a[1])) and not (a[2] & b[2]))


@dataclass
class TwinBody:
    """Bookkeeping of one mirrored SAPIEN entity."""

    name: str
    kind: str  # "static" | "dynamic" | "link"
    body: object | None  # Drake body (None: welded to world as world geometry)
    geometries: list = field(default_factory=list)
    groups: list = field(default_factory=list)
    kinds: list = field(default_factory=list)
    n_sapien_shapes: int = 0


class DrakeSceneTwin:
    """Drake MultibodyPlant + SceneGraph mirror of a SAPIEN scene with the Fetch in it."""

    def __init__(
        self,
        scene,
        robot_articulation=None,
        spec: FetchSpec | None = None,
        robot_urdf: Path | None = None,
        meshcat=None,
    ) -> None:
        """``meshcat``: a pydrake Meshcat to draw into (robot visuals, scene collision shapes);
        publish with :meth:`publish`."""
        import sapien.physx as px
        from pydrake.geometry import CollisionFilterDeclaration, GeometrySet
        from pydrake.math import RigidTransform
        from pydrake.multibody.tree import FixedOffsetFrame, PrismaticJoint, RevoluteJoint, SpatialInertia, WeldJoint
        from pydrake.multibody.plant import CoulombFriction
        from pydrake.planning import RobotDiagramBuilder

        from mpahrl.robot.drake_export import require_current_model

        if robot_urdf is None:
            require_current_model()
        self.spec = spec or load_fetch_spec()
        builder = RobotDiagramBuilder(time_step=0.0)
        plant, sg = builder.plant(), builder.scene_graph()
        self.plant = plant
        robot_pose = RigidTransform()
        robot_links = set()
        if robot_articulation is not None:
            robot_pose = sapien_pose_to_rigid_transform(robot_articulation.get_root_pose())
            robot_links = set(robot_articulation.get_links())
        self.robot = add_fetch(plant, sg, robot_urdf, X_WR=robot_pose)
        friction = CoulombFriction(0.5, 0.5)
        self.entities: dict[str, TwinBody] = {}
        self.articulations: dict[str, dict] = {}

        def register(tb: TwinBody, body, shapes, label: str, X_WB=None) -> None:
            """Mirror ``shapes`` onto ``body`` (or onto the world at ``X_WB`` for static actors)."""
            frame_body = body if body is not None else plant.world_body()
            for k, s in enumerate(shapes):
                for j, ds in enumerate(drake_shapes(s, f"{label}_{k}")):
                    X = ds.X_BG if X_WB is None else X_WB @ ds.X_BG
                    gid = plant.RegisterCollisionGeometry(frame_body, X, ds.shape, f"{label}_{k}_{j}", friction)
                    tb.geometries.append(gid)
                    tb.kinds.append(ds.kind)
                    tb.groups.append(tuple(int(g) for g in s.get_collision_groups()))
            tb.n_sapien_shapes += len(shapes)

        for entity in scene.entities:
            comps = [
                c
                for c in entity.components
                if isinstance(c, (px.PhysxRigidStaticComponent, px.PhysxRigidDynamicComponent))
            ]
            if not comps:  # articulation links are mirrored with their articulation below
                continue
            comp = comps[0]
            shapes = comp.get_collision_shapes()
            if not shapes:
                continue
            name = canonical_name(entity.name)
            tb_pose = sapien_pose_to_rigid_transform(entity.get_pose())
            if isinstance(comp, px.PhysxRigidStaticComponent):
                tb = TwinBody(name, "static", None)
                register(tb, None, shapes, name, X_WB=tb_pose)
            else:
                inst = plant.AddModelInstance(f"obj_{name}")
                mass = max(float(comp.get_mass()), 1e-3)
                body = plant.AddRigidBody(name, inst, SpatialInertia.SolidSphereWithMass(mass, 0.05))
                tb = TwinBody(name, "dynamic", body)
                register(tb, body, shapes, name)
                tb.initial_pose = tb_pose  # type: ignore[attr-defined]
            self.entities[name] = tb

        for art in scene.get_all_articulations():
            if art.get_links()[0] in robot_links:
                continue
            aname = canonical_name(art.get_name() or art.get_links()[0].entity.name)
            inst = plant.AddModelInstance(f"art_{aname}")
            bodies = {}
            for link in art.get_links():
                lname = canonical_name(link.entity.name)
                body = plant.AddRigidBody(
                    lname, inst, SpatialInertia.SolidSphereWithMass(max(float(link.get_mass()), 1e-3), 0.05)
                )
                bodies[link] = body
                tb = TwinBody(lname, "link", body)
                register(tb, body, link.get_collision_shapes(), lname)
                self.entities[lname] = tb
            joints = []
            for link in art.get_links():
                j = link.get_joint()
                parent = link.get_parent()
                child_body = bodies[link]
                if parent is None:  # root: welded where it stands when the articulation is fixed
                    if j is not None and j.get_type() not in ("fixed", "undefined"):
                        raise ConfigurationError(f"articulation {aname}: free-floating roots are not mirrored")
                    X_WL = sapien_pose_to_rigid_transform(link.get_entity_pose())
                    plant.AddJoint(WeldJoint(f"{aname}_root_weld", plant.world_frame(), child_body.body_frame(), X_WL))
                    continue
                pb = bodies[parent]
                F = plant.AddFrame(
                    FixedOffsetFrame(
                        f"{j.get_name()}_F", pb.body_frame(), sapien_pose_to_rigid_transform(j.get_pose_in_parent())
                    )
                )
                M = plant.AddFrame(
                    FixedOffsetFrame(
                        f"{j.get_name()}_M",
                        child_body.body_frame(),
                        sapien_pose_to_rigid_transform(j.get_pose_in_child()),
                    )
                )
                t = j.get_type()
                lim = np.asarray(j.get_limits(), dtype=np.float64).reshape(-1, 2) if j.get_dof() else None
                if t == "prismatic":
                    dj = plant.AddJoint(PrismaticJoint(j.get_name(), F, M, [1.0, 0.0, 0.0], lim[0, 0], lim[0, 1]))
                elif t in ("revolute", "revolute_unwrapped", "continuous"):
                    dj = plant.AddJoint(RevoluteJoint(j.get_name(), F, M, [1.0, 0.0, 0.0], lim[0, 0], lim[0, 1], 0.0))
                elif t == "fixed":
                    plant.AddJoint(WeldJoint(j.get_name(), F, M, RigidTransform()))
                    continue
                else:
                    raise ConfigurationError(f"articulation {aname}: joint {j.get_name()} of type {t} is not mirrored")
                joints.append((j.get_name(), dj))
            self.articulations[aname] = {"instance": inst, "joints": joints, "sapien": art}

        plant.Finalize()
        srdf = (robot_urdf or _default_urdf()).with_suffix(".srdf")
        if srdf.is_file():
            apply_srdf_filters(plant, sg, self.robot, srdf)

        # --- collision filters --------------------------------------------------------------
        manager = sg.collision_filter_manager()
        scene_geoms = [g for tb in self.entities.values() for g in tb.geometries]
        manager.Apply(CollisionFilterDeclaration().ExcludeWithin(GeometrySet(scene_geoms)))
        self._robot_bodies = {plant.get_body(b).name(): plant.get_body(b) for b in plant.GetBodyIndices(self.robot)}
        robot_groups = {}
        if robot_articulation is not None:
            for link in robot_articulation.get_links():
                if link.get_collision_shapes():
                    robot_groups[_link_name(link)] = tuple(
                        int(g) for g in link.get_collision_shapes()[0].get_collision_groups()
                    )
        n_excluded = 0
        for lname, rgroups in robot_groups.items():
            body = self._robot_bodies.get(lname)
            if body is None:
                continue
            rg = plant.GetCollisionGeometriesForBody(body)
            blocked = [
                g
                for tb in self.entities.values()
                for g, sg_ in zip(tb.geometries, tb.groups)
                if not _groups_collide(rgroups, sg_)
            ]
            if rg and blocked:
                manager.Apply(CollisionFilterDeclaration().ExcludeBetween(GeometrySet(rg), GeometrySet(blocked)))
                n_excluded += len(blocked)
        self.n_group_filtered = n_excluded
        # The planar base cannot leave the floor: the bodies welded to base_link rest on it by
        # construction (PhysX reports them touching at +1e-6 m); checking them is meaningless.
        base_group = [
            g
            for b in plant.GetBodiesWeldedTo(self._robot_bodies[BASE_LINK])
            for g in plant.GetCollisionGeometriesForBody(b)
        ]
        planes = [g for tb in self.entities.values() for g, kind in zip(tb.geometries, tb.kinds) if kind == "plane"]
        if base_group and planes:
            manager.Apply(CollisionFilterDeclaration().ExcludeBetween(GeometrySet(base_group), GeometrySet(planes)))

        self._visualizers = []
        if meshcat is not None:
            from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Rgba, Role

            # collision geometry only: it is what the twin checks, and the robot's COLLADA visuals
            # reference texture files that a static (file://) page cannot load
            params = MeshcatVisualizerParams(
                role=Role.kProximity, prefix="collision", default_color=Rgba(0.55, 0.65, 0.85, 1.0)
            )
            self._visualizers.append(MeshcatVisualizer.AddToBuilder(builder.builder(), sg, meshcat, params))
        self.diagram = builder.Build()
        self.scene_graph = self.diagram.scene_graph()
        self.context = self.diagram.CreateDefaultContext()
        self.plant_context = plant.GetMyContextFromRoot(self.context)
        self.sg_context = self.scene_graph.GetMyContextFromRoot(self.context)
        self._query_port = self.scene_graph.get_query_output_port()
        self._inspector = self.scene_graph.model_inspector()
        self._owner = {}
        for tb in self.entities.values():
            for g in tb.geometries:
                self._owner[g] = ("scene", tb.name)
        for name, body in self._robot_bodies.items():
            for g in plant.GetCollisionGeometriesForBody(body):
                self._owner[g] = ("robot", name)
        self._attached: tuple[str, object] | None = None
        self._palm_pairs: list = []  # (palm geometry, allowed body geometry): see allow_gripper_contact
        self._grip_pairs: list = []  # (palm or finger geometry, allowed body geometry)
        self._contact_zone: tuple[tuple[float, float, float], float] | None = None  # see gripper_contact_near
        self._scene_version = 0  # bumped by every setter of scene state or contact pairs (caches key on it)
        self._spheres: dict = {}  # geometry id -> bounding sphere in its frame (bounding_spheres)
        self._pair_rows: dict = {}  # see _sphere_pairs
        for tb in self.entities.values():
            if tb.kind == "dynamic":
                plant.SetFreeBodyPose(self.plant_context, tb.body, tb.initial_pose)  # type: ignore[attr-defined]
        for aname in self.articulations:
            self.set_articulation_qpos(
                aname, np.asarray(self.articulations[aname]["sapien"].get_qpos(), dtype=np.float64)
            )

    # --- state ---------------------------------------------------------------------------
    def set_robot_q(self, q: np.ndarray, validate: bool = True) -> None:
        q = self.spec.validate(q) if validate else np.asarray(q, dtype=np.float64)
        self.plant.SetPositions(self.plant_context, self.robot, self.spec.to_drake(q))
        if self._attached is not None:
            name, X_GO = self._attached
            X_WG = self.tcp_pose()
            self.plant.SetFreeBodyPose(self.plant_context, self.entities[name].body, X_WG @ X_GO)

    def clip_articulation_qpos(self, name: str, qpos) -> np.ndarray:
        """``qpos`` of articulation ``name`` clipped to the twin's joint limits: a position read
        from the simulation sits a little past a limit the solver holds it at (measured: a
        fridge door at -2.5e-6 rad, past set_articulation_qpos's 1e-6 tolerance)."""
        if name not in self.articulations:
            raise ConfigurationError(f"unknown articulation {name!r}; the scene has {sorted(self.articulations)}")
        joints = self.articulations[name]["joints"]
        lo = np.array([j.position_lower_limits()[0] for _, j in joints])
        hi = np.array([j.position_upper_limits()[0] for _, j in joints])
        return np.clip(np.atleast_1d(np.asarray(qpos, dtype=np.float64)), lo, hi)

    def set_articulation_qpos(self, name: str, qpos) -> None:
        """Joint positions of articulation ``name`` (its SAPIEN active-joint order)."""
        if name not in self.articulations:
            raise ConfigurationError(f"unknown articulation {name!r}; the scene has {sorted(self.articulations)}")
        joints = self.articulations[name]["joints"]
        qpos = np.atleast_1d(np.asarray(qpos, dtype=np.float64))
        if len(qpos) != len(joints):
            raise ConfigurationError(f"articulation {name!r} has {len(joints)} joints, got {len(qpos)} positions")
        for (_, j), v in zip(joints, qpos):
            lo, hi = j.position_lower_limits()[0], j.position_upper_limits()[0]
            if not lo - 1e-6 <= v <= hi + 1e-6:
                raise ConfigurationError(f"articulation {name!r}: {j.name()} = {v:.4g} outside [{lo:.4g}, {hi:.4g}]")
            if j.type_name() == "prismatic":
                j.set_translation(self.plant_context, v)
            else:
                j.set_angle(self.plant_context, v)
        self._scene_version += 1

    def set_object_pose(self, name: str, pose) -> None:
        """World pose of dynamic object ``name`` (a sapien.Pose or a RigidTransform)."""
        tb = self._dynamic(name)
        X = pose if hasattr(pose, "rotation") else sapien_pose_to_rigid_transform(pose)
        self.plant.SetFreeBodyPose(self.plant_context, tb.body, X)
        self._scene_version += 1

    def object_pose(self, name: str):
        return self.plant.EvalBodyPoseInWorld(self.plant_context, self._dynamic(name).body)

    def _dynamic(self, name: str) -> TwinBody:
        tb = self.entities.get(name)
        if tb is None or tb.kind != "dynamic":
            dyn = sorted(n for n, t in self.entities.items() if t.kind == "dynamic")
            raise ConfigurationError(f"unknown object {name!r}; movable objects: {dyn}")
        return tb

    # --- held objects -----------------------------------------------------------------------
    def attach(self, name: str, X_GO=None) -> None:
        """Attach object ``name`` to the gripper (at ``X_GO`` in gripper_link, default: as it is now)."""
        from pydrake.geometry import CollisionFilterDeclaration, GeometrySet

        tb = self._dynamic(name)
        if X_GO is None:
            X_WG = self.tcp_pose()
            X_GO = X_WG.inverse() @ self.object_pose(name)
        self.detach()
        held = GeometrySet(tb.geometries)
        others = [g for t in self.entities.values() if t is not tb for g in t.geometries]
        grip = [
            g
            for n in (TCP_LINK, *FINGER_LINKS)
            for g in self.plant.GetCollisionGeometriesForBody(self._robot_bodies[n])
        ]
        mgr = self.scene_graph.collision_filter_manager(self.sg_context)
        self._filter_id = mgr.ApplyTransient(
            CollisionFilterDeclaration().AllowBetween(held, GeometrySet(others)).ExcludeBetween(held, GeometrySet(grip))
        )
        self._attached = (name, X_GO)
        self._owner.update({g: ("held", name) for g in tb.geometries})
        self._scene_version += 1

    @property
    def attached(self):
        """(name, X_GO) of the object held in the gripper, None when nothing is attached."""
        return self._attached

    def attach_upright(self, name: str, standoff: float = 0.0) -> None:
        """Attach ``name`` upright (world-aligned) with its origin ``standoff`` ahead of the TCP
        along the approach axis (the point the grasp family holds, see
        :class:`mpahrl.ik.targets.ApproachFamily`) in the current configuration: the grasp that
        sets an object straight down on a goal under that point."""
        from pydrake.math import RigidTransform

        X_WG = self.tcp_pose()
        p = X_WG.translation() + standoff * X_WG.rotation().matrix()[:, 0]
        self.attach(name, X_WG.inverse() @ RigidTransform(p))

    @property
    def robot_bodies(self) -> dict:
        """The robot's Drake bodies by link name (read-only use)."""
        return dict(self._robot_bodies)

    def tcp_pose(self):
        """X_WG: the TCP (gripper_link) in the world at the current configuration."""
        return self.plant.EvalBodyPoseInWorld(self.plant_context, self._robot_bodies[TCP_LINK])

    def detach(self) -> None:
        if self._attached is None:
            return
        name = self._attached[0]
        self.scene_graph.collision_filter_manager(self.sg_context).RemoveDeclaration(self._filter_id)
        self._owner.update({g: ("scene", name) for g in self.entities[name].geometries})
        self._attached = None
        self._scene_version += 1

    def base_group_bodies(self) -> frozenset[str]:
        """Robot bodies rigidly attached to base_link (their pose depends on the base alone)."""
        base = self._robot_bodies[BASE_LINK]
        return frozenset(b.name() for b in self.plant.GetBodiesWeldedTo(base))

    def allow_gripper_contact(self, bodies, palm: bool = True) -> "_GripperContact":
        """Context manager: the fingers may touch ``bodies`` (the grasped object, the handle
        link) and the palm (the rest of gripper_link) graze them, penetrating at most
        ``PALM_CONTACT_DEPTH``, without it counting as a collision; every other robot link
        touching them still is one. Finger pads close on what they grasp; a palm deep inside
        it is a grasp the simulation cannot make. ``palm`` False: the fingers alone (for
        optimizers that see only the collision filters, e.g. a minimum-distance constraint)."""
        return _GripperContact(self, tuple(bodies), palm)

    def gripper_contact_near(self, center, radius: float) -> "_ContactZone":
        """Context manager: the contact ``allow_gripper_contact`` allows holds only while the
        TCP is within ``radius`` (m) of ``center`` (the grasp); elsewhere the hand touching an
        allowed body (a held object excepted) is a collision. A path may then close on a handle
        but not sweep the hand across the door panel that carries it."""
        return _ContactZone(self, np.asarray(center, dtype=np.float64).reshape(3), float(radius))

    def upright_box_slices(self, z: float) -> np.ndarray:
        """(K, 5) rows (cx, cy, hx, hy, yaw) of every scene box that is upright (vertical z
        axis) and spans height ``z``: the exact obstacle footprint at that height. Other
        shapes are left out, so anything derived from this is conservative."""
        qo = self._query()
        rows = []
        for tb in self.entities.values():
            for g in tb.geometries:
                shape = self._inspector.GetShape(g)
                if type(shape).__name__ != "Box":
                    continue
                X = qo.GetPoseInWorld(g)
                R = X.rotation().matrix()
                if abs(R[2, 2]) < 1 - 1e-9:
                    continue
                hz = shape.height() / 2  # Drake's Box(width, depth, height) spans x, y, z
                c = X.translation()
                if not c[2] - hz <= z <= c[2] + hz:
                    continue
                rows.append((c[0], c[1], shape.width() / 2, shape.depth() / 2, np.arctan2(R[1, 0], R[0, 0])))
        return np.asarray(rows, dtype=np.float64).reshape(-1, 5)

    def scene_fingerprint(self) -> str:
        """SHA-256 of every scene geometry (type, size, world pose at the current state), so a
        cached result computed on another scene or articulation state is detected."""
        import hashlib

        h = hashlib.sha256()
        qo = self._query()
        for name in sorted(self.entities):
            for g in self.entities[name].geometries:
                shape = self._inspector.GetShape(g)
                X = qo.GetPoseInWorld(g).GetAsMatrix4()
                h.update(f"{name}|{type(shape).__name__}|{_shape_dims(shape)}|".encode())
                h.update(np.round(X[:3], 6).tobytes())
        return h.hexdigest()

    # --- queries --------------------------------------------------------------------------
    def _query(self):
        return self._query_port.Eval(self.sg_context)

    def publish(self, time: float | None = None) -> None:
        """Draw the current state in the Meshcat given at construction (at ``time`` when recording)."""
        if time is not None:
            self.context.SetTime(time)
        for v in self._visualizers:
            v.ForcedPublish(v.GetMyContextFromRoot(self.context))

    def query_object(self):
        """SceneGraph's QueryObject at the current state (poses of every geometry)."""
        return self._query()

    def robot_geometries(self) -> list:
        """Collision geometry ids of the robot, plus those of the held object when one is attached."""
        out = [g for b in self._robot_bodies.values() for g in self.plant.GetCollisionGeometriesForBody(b)]
        if self._attached is not None:
            out += self.entities[self._attached[0]].geometries
        return out

    def scene_geometries(self) -> list:
        """Collision geometry ids of the scene that the robot can touch (the held object excluded)."""
        held = self._attached[0] if self._attached is not None else None
        return [g for n, tb in self.entities.items() if n != held for g in tb.geometries]

    def has_collisions(self, tolerance: float = 0.0) -> bool:
        """Robot (and held object) in collision with the scene or itself, the palm counted as
        colliding with a body it may graze when it lies deeper in it than ``PALM_CONTACT_DEPTH``.
        ``tolerance`` (m): penetrations at most this deep do not count (a verification's slack
        for surfaces grazed between a planner's samples; 0: any contact counts)."""
        qo = self._query()
        if qo.HasCollisions():
            if tolerance <= 0:
                return True
            if any(pp.depth > tolerance for pp in qo.ComputePointPairPenetration()):
                return True
        return self.gripper_allowance_exceeded(tolerance)

    def gripper_allowance_exceeded(self, tolerance: float = 0.0) -> bool:
        """The part of :meth:`has_collisions` the collision filters leave out: the palm deeper
        than ``PALM_CONTACT_DEPTH`` in a body it may graze (``allow_gripper_contact``), or the
        hand touching one outside the contact zone (``gripper_contact_near``). False outside
        those contexts. A caller that has proven every filtered-in pair clear needs only this."""
        qo = self._query()
        if self._contact_zone is not None and self._grip_pairs:
            center, radius = self._contact_zone
            if math.dist(self.tcp_pose().translation().tolist(), center) > radius:  # no allowance out here
                return any(
                    qo.ComputeSignedDistancePairClosestPoints(a, b).distance < -tolerance
                    for a, b in self._sphere_pairs(qo, "grip", 0.0)
                )
        return any(
            qo.ComputeSignedDistancePairClosestPoints(a, b).distance < -PALM_CONTACT_DEPTH
            for a, b in self._sphere_pairs(qo, "palm", 0.0)
        )

    def _sphere_pairs(self, qo, which: str, gap: float):
        """The pairs of ``allow_gripper_contact`` (``which``: "palm" or "grip") whose bounding
        spheres lie closer than ``gap`` (m): every other pair is at least ``gap`` apart, so a
        caller testing for a smaller distance skips it. A sphere holding the whole hand at any
        finger opening is tested first against each allowed geometry, then each hand geometry's
        own. A held object's pairs are left out (it is checked against the scene, not the hand
        holding it). The allowed geometries' spheres are cached per scene state."""
        rows = self._pair_rows.get((which, self._scene_version))
        if rows is None:
            rows = self._sphere_rows(qo, which)
        hand, unbounded, groups = rows
        yield from unbounded
        if not groups:
            return
        M = qo.GetPoseInWorld(hand[0]).GetAsMatrix34().tolist()
        hx, hy, hz = _place(M, hand[1])
        poses = {hand[0]: M}
        centres: dict = {}
        for bx, by, bz, rb, box, members in groups:
            dx, dy, dz, reach = hx - bx, hy - by, hz - bz, hand[2] + rb + gap
            if dx * dx + dy * dy + dz * dz > reach * reach:
                continue
            if box is not None and _box_gap2((hx, hy, hz), box) > (hand[2] + gap) ** 2:
                continue
            for a, b, ca, ra in members:
                c = centres.get(a)
                if c is None:
                    M = poses.get(a) or qo.GetPoseInWorld(a).GetAsMatrix34().tolist()
                    c = centres[a] = _place(M, ca)
                dx, dy, dz, reach = c[0] - bx, c[1] - by, c[2] - bz, ra + rb + gap
                if dx * dx + dy * dy + dz * dz > reach * reach:
                    continue
                if box is None or _box_gap2(c, box) <= (ra + gap) ** 2:
                    yield a, b

    def _sphere_rows(self, qo, which: str):
        """Cache of :meth:`_sphere_pairs` at the current scene state: (the hand sphere as (a
        palm geometry, centre in its frame, radius), the pairs without a bound, per allowed
        geometry (world centre x, y, z, radius, the exact box when it is one, its pairs with each
        hand geometry's sphere))."""
        from mpahrl.scene.bounding_spheres import geometry_sphere, hand_sphere

        if "hand" not in self._spheres:
            palm = self._robot_bodies[TCP_LINK]
            c, r = hand_sphere(
                self.plant,
                self._inspector,
                self.robot,
                palm,
                [self._robot_bodies[n] for n in FINGER_LINKS],
                FINGER_JOINTS,
            )
            g = self.plant.GetCollisionGeometriesForBody(palm)[0]
            X_PG = self._inspector.GetPoseInFrame(g)  # the palm body's frame -> its first geometry's
            self._spheres["hand"] = (g, tuple(map(float, X_PG.inverse().multiply(c))), r)
        held = set(self.entities[self._attached[0]].geometries) if self._attached is not None else ()
        unbounded, groups = [], {}
        for a, b in self._palm_pairs if which == "palm" else self._grip_pairs:
            if b in held:
                continue
            for g in (a, b):
                if g not in self._spheres:
                    self._spheres[g] = geometry_sphere(self._inspector, g)
            sa, sb = self._spheres[a], self._spheres[b]
            if sa is None or sb is None:
                unbounded.append((a, b))
                continue
            if b not in groups:
                X_WB = qo.GetPoseInWorld(b)
                cb = X_WB.multiply(sb[0])
                shape, box = self._inspector.GetShape(b), None
                if type(shape).__name__ == "Box":  # the exact box: far tighter than its sphere for a panel
                    R, t = X_WB.rotation().matrix(), X_WB.translation()
                    box = (
                        tuple(map(float, t)),
                        tuple(tuple(map(float, R[:, k])) for k in range(3)),
                        tuple(map(float, shape.size() / 2)),
                    )
                groups[b] = (float(cb[0]), float(cb[1]), float(cb[2]), sb[1], box, [])
            groups[b][5].append((a, b, tuple(map(float, sa[0])), sa[1]))
        rows = (self._spheres["hand"], unbounded, list(groups.values()))
        self._pair_rows = {k: v for k, v in self._pair_rows.items() if k[1] == self._scene_version}
        self._pair_rows[(which, self._scene_version)] = rows
        return rows

    def scene_clearance(self, max_distance: float) -> float | None:
        """How far every robot (and held-object) point may move, the links' relative poses
        kept, before :meth:`has_collisions` could turn true: the least signed distance of a
        robot or held geometry to a scene geometry it is checked against (capped at
        ``max_distance``), a palm pair of ``allow_gripper_contact`` counted with its allowance
        ``PALM_CONTACT_DEPTH``. None inside ``gripper_contact_near`` (whose test depends on
        where the TCP is) or where Drake has no distance for a pair. Only meaningful at a
        configuration that :meth:`has_collisions` passes; self pairs do not count (they do not
        change under a rigid motion of the robot)."""
        if self._contact_zone is not None:
            return None
        qo = self._query()
        d = float(max_distance)
        try:
            for sd in qo.ComputeSignedDistancePairwiseClosestPoints(max_distance):
                a, b = self._owner.get(sd.id_A), self._owner.get(sd.id_B)
                if a is None or b is None or (a[0] == "scene") == (b[0] == "scene"):
                    continue
                d = min(d, float(sd.distance))
            for a, b in self._sphere_pairs(qo, "palm", max(d - PALM_CONTACT_DEPTH, 0.0)):
                d = min(d, float(qo.ComputeSignedDistancePairClosestPoints(a, b).distance) + PALM_CONTACT_DEPTH)
        except RuntimeError:  # a shape pair without a signed distance in Drake
            return None
        return d

    def penetrations(self) -> list[tuple[str, str, str, float]]:
        """(kind, robot/held body, other body, depth) of every penetrating pair, deepest first."""
        out = []
        for pp in self._query().ComputePointPairPenetration():
            a, b = self._owner.get(pp.id_A), self._owner.get(pp.id_B)
            if a is None or b is None:
                continue
            if a[0] == "scene":
                a, b = b, a
            kind = "self" if a[0] == b[0] == "robot" else f"{a[0]}-scene"
            out.append((kind, a[1], b[1], float(pp.depth)))
        return sorted(out, key=lambda t: -t[3])

    def robot_scene_penetrations(self) -> list[Penetration]:
        return [Penetration(a, b, d) for kind, a, b, d in self.penetrations() if kind == "robot-scene"]

    def robot_scene_distances(self, max_distance: float) -> dict[tuple[str, str], float]:
        """Signed distance of each robot-scene body pair closer than ``max_distance``."""
        out: dict[tuple[str, str], float] = {}
        for sd in self._query().ComputeSignedDistancePairwiseClosestPoints(max_distance):
            a, b = self._owner.get(sd.id_A), self._owner.get(sd.id_B)
            if a is None or b is None or {a[0], b[0]} != {"robot", "scene"}:
                continue
            if a[0] == "scene":
                a, b = b, a
            key = (a[1], b[1])
            out[key] = min(out.get(key, np.inf), float(sd.distance))
        return out

    def collision_bodies(self) -> dict[str, int]:
        """Mirrored scene entities -> number of Drake collision geometries."""
        return {n: len(tb.geometries) for n, tb in self.entities.items()}


PALM_CONTACT_DEPTH = 0.005
"""m: the deepest the palm may lie in a body the gripper may touch (issue 13: the palm outside
what it grasps; a few millimetres are the slack of the grasp frames and of the convex hulls)."""


class _GripperContact:
    def __init__(self, twin: DrakeSceneTwin, bodies: tuple[str, ...], palm: bool = True) -> None:
        self.twin, self.bodies, self.palm, self.id, self.outer = twin, bodies, palm, None, []

    def __enter__(self):
        from pydrake.geometry import CollisionFilterDeclaration, GeometrySet

        t = self.twin
        unknown = [b for b in self.bodies if b not in t.entities]
        if unknown:
            raise ConfigurationError(f"unknown scene bodies {unknown}")
        geoms = [g for b in self.bodies for g in t.entities[b].geometries]
        palm = list(t.plant.GetCollisionGeometriesForBody(t._robot_bodies[TCP_LINK])) if self.palm else []
        grip = palm + [g for n in FINGER_LINKS for g in t.plant.GetCollisionGeometriesForBody(t._robot_bodies[n])]
        if geoms:  # excluded from the broad check; the palm's depth is checked pair by pair
            mgr = t.scene_graph.collision_filter_manager(t.sg_context)
            self.id = mgr.ApplyTransient(
                CollisionFilterDeclaration().ExcludeBetween(GeometrySet(grip), GeometrySet(geoms))
            )
        self.outer = (t._palm_pairs, t._grip_pairs)
        t._palm_pairs = self.outer[0] + [(a, b) for a in palm for b in geoms]
        t._grip_pairs = self.outer[1] + [(a, b) for a in grip for b in geoms]
        t._scene_version += 1
        return t

    def __exit__(self, *exc) -> None:
        self.twin._palm_pairs, self.twin._grip_pairs = self.outer
        self.twin._scene_version += 1
        if self.id is not None:
            self.twin.scene_graph.collision_filter_manager(self.twin.sg_context).RemoveDeclaration(self.id)


class _ContactZone:
    def __init__(self, twin: DrakeSceneTwin, center: np.ndarray, radius: float) -> None:
        if not (np.isfinite(center).all() and radius > 0):
            raise ConfigurationError(f"a gripper contact zone needs a finite centre and radius > 0, got {radius}")
        self.twin, self.zone, self.outer = twin, (tuple(map(float, center)), radius), None

    def __enter__(self):
        self.outer, self.twin._contact_zone = self.twin._contact_zone, self.zone
        return self.twin

    def __exit__(self, *exc) -> None:
        self.twin._contact_zone = self.outer


def _place(M: list, c: tuple) -> tuple[float, float, float]:
    """The point ``c`` of a frame whose world pose is the 3x4 ``M`` (nested lists), in the world."""
    r0, r1, r2 = M
    x, y, z = c
    return (
        r0[0] * x + r0[1] * y + r0[2] * z + r0[3],
        r1[0] * x + r1[1] * y + r1[2] * z + r1[3],
        r2[0] * x + r2[1] * y + r2[2] * z + r2[3],
    )


def _box_gap2(c: tuple, box: tuple) -> float:
    """Squared distance from the point ``c`` to the solid ``box`` ((centre, its three axes in the
    world, half sizes); 0 inside)."""
    t, axes, h = box
    rx, ry, rz = c[0] - t[0], c[1] - t[1], c[2] - t[2]
    out = 0.0
    for (ax, ay, az), hk in zip(axes, h):
        e = abs(rx * ax + ry * ay + rz * az) - hk
        if e > 0.0:
            out += e * e
    return out


def _shape_dims(shape) -> str:
    import hashlib

    name = type(shape).__name__
    if name == "Box":
        return str(np.round(shape.size(), 6).tolist())
    if name == "Sphere":
        return f"{shape.radius():.6f}"
    if name in ("Cylinder", "Capsule"):
        return f"{shape.radius():.6f},{shape.length():.6f}"
    if name == "Convex":
        src = shape.source()
        data = src.in_memory().mesh_file.contents() if src.is_in_memory() else str(src.path())
        return hashlib.sha256(data.encode() if isinstance(data, str) else bytes(data)).hexdigest()[:16]
    return name


def _default_urdf() -> Path:
    from mpahrl.paths import DRAKE_FETCH_URDF

    return DRAKE_FETCH_URDF


def _link_name(link) -> str:
    """A robot link's URDF name from its SAPIEN entity name (``scene-0-fetch_base_link``)."""
    name = link.get_name()
    return name.split("fetch_", 1)[1] if "fetch_" in name else name
