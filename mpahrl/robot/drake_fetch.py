"""The Fetch in Drake: a MultibodyPlant + SceneGraph with the root welded to the world, so the
base moves through the URDF's own planar joints (x, y, yaw), and the SRDF's disabled pairs
applied as SceneGraph collision filters.

``add_fetch`` is the building block that scene twins reuse; ``DrakeFetch`` is a ready-made
robot-only diagram with forward kinematics and self-collision queries. Configurations given to
``DrakeFetch`` are in SAPIEN order (mpahrl's canonical order) unless a method says otherwise.
"""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mpahrl.errors import RobotModelError
from mpahrl.paths import DRAKE_FETCH_DIR, DRAKE_FETCH_URDF
from mpahrl.robot.fetch_spec import (
    DRAKE_JOINT_ORDER,
    FINGER_LINKS,
    ROOT_LINK,
    TCP_LINK,
    FetchSpec,
    load_fetch_spec,
)

import pydrake.common  # noqa: E402,F401  (configures the "drake" logger; must precede setLevel)

logging.getLogger("drake").setLevel(logging.ERROR)  # inertia/friction warnings of the stock URDF

TCP_FRAME = "tcp"
"""Drake frame equal to ManiSkill's ``Fetch.tcp`` (the ``gripper_link`` frame)."""


def parse_srdf_pairs(srdf: Path) -> list[tuple[str, str]]:
    """The ``<disable_collisions>`` link pairs of an SRDF."""
    try:
        root = ET.parse(srdf).getroot()
    except FileNotFoundError:
        raise RobotModelError(f"SRDF not found: {srdf}") from None
    except ET.ParseError as e:
        raise RobotModelError(f"SRDF {srdf} is not valid XML ({e})") from None
    return [(e.attrib["link1"], e.attrib["link2"]) for e in root.findall("disable_collisions")]


def add_fetch(plant, scene_graph, urdf: Path | str | None = None, X_WR=None):
    """Add the Fetch to an un-finalized ``plant``, weld its root to the world (at ``X_WR``,
    default identity) and return the model instance. Call :func:`apply_srdf_filters` after
    ``plant.Finalize()``."""
    from pydrake.math import RigidTransform
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.tree import FixedOffsetFrame

    urdf = Path(urdf) if urdf is not None else DRAKE_FETCH_URDF
    if not urdf.is_file():
        hint = (
            "Generate it with `make setup` or `.venv/bin/python tools/build_drake_fetch.py`."
            if urdf == DRAKE_FETCH_URDF
            else "Check the path."
        )
        raise RobotModelError(f"Drake Fetch URDF not found: {urdf}. {hint}")
    try:
        (model,) = Parser(plant, scene_graph).AddModels(str(urdf))
    except (RuntimeError, ValueError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise RobotModelError(f"Drake could not parse the Fetch URDF {urdf}: {first}") from None
    try:
        plant.WeldFrames(
            plant.world_frame(), plant.GetFrameByName(ROOT_LINK, model), X_WR if X_WR is not None else RigidTransform()
        )
        gripper = plant.GetFrameByName(TCP_LINK, model)
    except RuntimeError:
        raise RobotModelError(
            f"{urdf} lacks link {ROOT_LINK!r} or {TCP_LINK!r}; it is not the mpahrl Fetch model"
        ) from None
    # ManiSkill's Fetch.tcp is the gripper_link frame itself; name it so IK can ask for "tcp".
    plant.AddFrame(FixedOffsetFrame(TCP_FRAME, gripper, RigidTransform()))
    return model


def apply_srdf_filters(plant, scene_graph, model, srdf: Path | str) -> int:
    """Exclude collisions between the SRDF's disabled link pairs; return how many were applied."""
    from pydrake.geometry import CollisionFilterDeclaration, GeometrySet

    manager = scene_graph.collision_filter_manager()
    n = 0
    for a, b in parse_srdf_pairs(Path(srdf)):
        try:
            ga = plant.GetCollisionGeometriesForBody(plant.GetBodyByName(a, model))
            gb = plant.GetCollisionGeometriesForBody(plant.GetBodyByName(b, model))
        except RuntimeError:
            raise RobotModelError(f"SRDF {srdf} names link pair ({a}, {b}) that the Fetch model lacks") from None
        manager.Apply(CollisionFilterDeclaration().ExcludeBetween(GeometrySet(ga), GeometrySet(gb)))
        n += 1
    return n


@dataclass(frozen=True)
class Penetration:
    body_a: str
    body_b: str
    depth: float  # > 0: penetration depth; < 0 (from distance queries): clearance


class DrakeFetch:
    """Robot-only Drake diagram of the Fetch with FK and self-collision queries."""

    def __init__(
        self,
        urdf: Path | str | None = None,
        srdf: Path | str | None = None,
        spec: FetchSpec | None = None,
    ) -> None:
        from pydrake.planning import RobotDiagramBuilder

        if urdf is None:
            from mpahrl.robot.drake_export import require_current_model

            require_current_model(DRAKE_FETCH_DIR)
        self.urdf = Path(urdf) if urdf is not None else DRAKE_FETCH_URDF
        srdf = Path(srdf) if srdf is not None else self.urdf.with_suffix(".srdf")
        self.spec = spec or load_fetch_spec()
        builder = RobotDiagramBuilder(time_step=0.0)
        self.plant = builder.plant()
        self.model = add_fetch(self.plant, builder.scene_graph(), self.urdf)
        self.plant.Finalize()
        self.n_filtered_pairs = (
            apply_srdf_filters(self.plant, builder.scene_graph(), self.model, srdf) if srdf.is_file() else 0
        )
        self.diagram = builder.Build()
        self.scene_graph = self.diagram.scene_graph()
        self.context = self.diagram.CreateDefaultContext()
        self.plant_context = self.plant.GetMyContextFromRoot(self.context)
        self.sg_context = self.scene_graph.GetMyContextFromRoot(self.context)
        self._query_port = self.scene_graph.get_query_output_port()

        if self.plant.num_positions() != self.spec.nq:
            raise RobotModelError(
                f"Drake Fetch from {self.urdf} has {self.plant.num_positions()} positions, expected {self.spec.nq}; "
                "is the root welded?"
            )
        order = sorted(
            (self.plant.get_joint(j).position_start(), self.plant.get_joint(j).name())
            for j in self.plant.GetJointIndices(self.model)
            if self.plant.get_joint(j).num_positions() == 1
        )
        self.joint_names_drake = tuple(n for _, n in order)
        if self.joint_names_drake != DRAKE_JOINT_ORDER:
            raise RobotModelError(
                f"Drake position order {self.joint_names_drake} differs from mpahrl.robot.fetch_spec's "
                f"DRAKE_JOINT_ORDER {DRAKE_JOINT_ORDER}"
            )
        self.bodies = {
            self.plant.get_body(b).name(): self.plant.get_body(b) for b in self.plant.GetBodyIndices(self.model)
        }
        inspector = self.scene_graph.model_inspector()
        self._body_of_geometry = {}
        for body in self.bodies.values():
            for g in self.plant.GetCollisionGeometriesForBody(body):
                self._body_of_geometry[g] = body.name()
        self._inspector = inspector

    # --- state --------------------------------------------------------------------------------
    def set_q(self, q: np.ndarray, validate: bool = True) -> None:
        """Set the configuration (SAPIEN order)."""
        q = self.spec.validate(q) if validate else np.asarray(q, dtype=np.float64)
        self.plant.SetPositions(self.plant_context, self.model, self.spec.to_drake(q))

    def link_poses(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """World pose of every body at the current configuration: name -> (xyz, wxyz)."""
        out = {}
        for name, body in self.bodies.items():
            X = self.plant.EvalBodyPoseInWorld(self.plant_context, body)
            out[name] = (X.translation().copy(), X.rotation().ToQuaternion().wxyz())
        return out

    def link_transform(self, name: str) -> np.ndarray:
        """4x4 world transform of body ``name`` at the current configuration."""
        return self.plant.EvalBodyPoseInWorld(self.plant_context, self.bodies[name]).GetAsMatrix4()

    def tcp_transform(self) -> np.ndarray:
        """ManiSkill's ``Fetch.tcp``: the ``gripper_link`` frame (Drake frame ``"tcp"``)."""
        return self.plant.GetFrameByName(TCP_FRAME, self.model).CalcPoseInWorld(self.plant_context).GetAsMatrix4()

    def finger_midpoint(self) -> np.ndarray:
        """MS-HAB's ``tcp_pose`` position: the midpoint of the two finger link origins.

        The finger origins sit at +-(0.015425 + q_finger) along gripper_link's y axis, so with
        equal finger positions (the mimic gripper) this is exactly the gripper_link origin.
        """
        a, b = (self.link_transform(n)[:3, 3] for n in FINGER_LINKS)
        return 0.5 * (a + b)

    # --- collision ---------------------------------------------------------------------------
    def _query(self):
        return self._query_port.Eval(self.sg_context)

    def has_collisions(self) -> bool:
        """Fast yes/no self-collision verdict at the current configuration (filters applied)."""
        return self._query().HasCollisions()

    def penetrations(self) -> list[Penetration]:
        """Penetrating body pairs at the current configuration, deepest first."""
        out = []
        for pp in self._query().ComputePointPairPenetration():
            out.append(Penetration(self._body_of_geometry[pp.id_A], self._body_of_geometry[pp.id_B], float(pp.depth)))
        return sorted(out, key=lambda p: -p.depth)

    def signed_distances(self, max_distance: float) -> dict[frozenset[str], float]:
        """Minimum signed distance of each unfiltered body pair closer than ``max_distance``."""
        out: dict[frozenset[str], float] = {}
        for sd in self._query().ComputeSignedDistancePairwiseClosestPoints(max_distance):
            key = frozenset((self._body_of_geometry[sd.id_A], self._body_of_geometry[sd.id_B]))
            out[key] = min(out.get(key, np.inf), float(sd.distance))
        return out

    def collision_filtered(self, a: str, b: str) -> bool:
        """Whether every geometry pair between bodies ``a`` and ``b`` is filtered out."""
        ga = self.plant.GetCollisionGeometriesForBody(self.bodies[a])
        gb = self.plant.GetCollisionGeometriesForBody(self.bodies[b])
        return all(self._inspector.CollisionFiltered(x, y) for x in ga for y in gb)

    # --- model facts -----------------------------------------------------------------------------
    def joint(self, name: str):
        return self.plant.GetJointByName(name, self.model)

    def joint_type(self, name: str) -> str:
        """ "prismatic", "revolute" (limited) or "continuous" (unlimited revolute)."""
        j = self.joint(name)
        t = j.type_name()
        if t == "revolute" and not np.all(np.isfinite([j.position_lower_limits()[0], j.position_upper_limits()[0]])):
            return "continuous"
        return t

    def joint_axis_world(self, name: str) -> np.ndarray:
        """Unit axis of joint ``name`` in the world at the current configuration."""
        j = self.joint(name)
        axis = j.translation_axis() if j.type_name() == "prismatic" else j.revolute_axis()
        R = j.frame_on_child().CalcPoseInWorld(self.plant_context).rotation().matrix()
        return R @ np.asarray(axis)

    def joint_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper), SAPIEN order."""
        lo = np.array([self.joint(n).position_lower_limits()[0] for n in self.spec.joint_names])
        hi = np.array([self.joint(n).position_upper_limits()[0] for n in self.spec.joint_names])
        return lo, hi
