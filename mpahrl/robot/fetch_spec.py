"""The one place that knows the Fetch: joint names, their order in SAPIEN and in Drake,
limits, the rest keyframe, the frames we use as TCP, and which joints the RL action drives.

Every other module asks this one for joint indices; none hard-codes them.

Order conventions
-----------------
* **SAPIEN order** (the canonical order of mpahrl, ManiSkill's ``robot.get_qpos()``): the
  PhysX articulation's breadth-first order, which puts ``shoulder_pan`` before ``head_tilt``.
* **Drake order** (``plant.GetPositions()``): the URDF depth-first order, which puts
  ``head_tilt`` before ``shoulder_pan``.

Both orders are written out below and verified against the engines by
``mpahrl check-kinematics`` and the test-suite. Limits, axes and origins are not copied here:
they are read from the URDF that mani-skill ships, the source of truth for the kinematics.
"""

from __future__ import annotations

import functools
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from mpahrl.errors import ConfigurationError, RobotModelError

Order = Literal["sapien", "drake"]

SAPIEN_JOINT_ORDER: tuple[str, ...] = (
    "root_x_axis_joint",
    "root_y_axis_joint",
    "root_z_rotation_joint",
    "torso_lift_joint",
    "head_pan_joint",
    "shoulder_pan_joint",
    "head_tilt_joint",
    "shoulder_lift_joint",
    "upperarm_roll_joint",
    "elbow_flex_joint",
    "forearm_roll_joint",
    "wrist_flex_joint",
    "wrist_roll_joint",
    "r_gripper_finger_joint",
    "l_gripper_finger_joint",
)
"""Active joints in SAPIEN/ManiSkill order (the canonical order of every ``q`` in mpahrl)."""

DRAKE_JOINT_ORDER: tuple[str, ...] = (
    "root_x_axis_joint",
    "root_y_axis_joint",
    "root_z_rotation_joint",
    "torso_lift_joint",
    "head_pan_joint",
    "head_tilt_joint",
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "upperarm_roll_joint",
    "elbow_flex_joint",
    "forearm_roll_joint",
    "wrist_flex_joint",
    "wrist_roll_joint",
    "r_gripper_finger_joint",
    "l_gripper_finger_joint",
)
"""The same joints in Drake's position order (URDF depth-first)."""

BASE_JOINTS = ("root_x_axis_joint", "root_y_axis_joint", "root_z_rotation_joint")
TORSO_JOINT = "torso_lift_joint"
HEAD_JOINTS = ("head_pan_joint", "head_tilt_joint")
ARM_JOINTS = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "upperarm_roll_joint",
    "elbow_flex_joint",
    "forearm_roll_joint",
    "wrist_flex_joint",
    "wrist_roll_joint",
)
FINGER_JOINTS = ("l_gripper_finger_joint", "r_gripper_finger_joint")
PLANNING_JOINTS: tuple[str, ...] = BASE_JOINTS + (TORSO_JOINT,) + ARM_JOINTS
"""The 11-D planning space of the paper: base x, y, yaw + torso + 7-DoF arm."""

ROOT_LINK = "root"
BASE_LINK = "base_link"
TCP_LINK = "gripper_link"
"""ManiSkill's ``Fetch.tcp`` (``ee_link_name``): the ``gripper_link`` frame itself."""
FINGER_LINKS = ("l_gripper_finger_link", "r_gripper_finger_link")
"""MS-HAB's ``tcp_pose``: the midpoint of these two link origins."""
PALM_DEPTH = 0.032
"""m: the palm's front face (the front of gripper_link's collision hull) lies this far behind
the TCP along the approach axis; the finger pads span about +-3 cm about the TCP."""

REST_QPOS_SAPIEN = np.array(
    [0.0, 0.0, 0.0, 0.386, 0.0, -0.370, 0.562, -1.032, 0.695, 0.955, -0.1, 2.077, 0.0, 0.015, 0.015]
)
"""ManiSkill's ``rest`` keyframe (SAPIEN order); also MS-HAB's resting configuration."""

BASE_SPEED_LIMITS = (1.0, 3.14)
"""Forward speed (m/s) and yaw rate (rad/s) of ManiSkill's Fetch base controller at a normalised
action of 1 (its ``PDBaseForwardVelControllerConfig``)."""

CONTINUOUS_SAMPLE_RANGE = math.pi
"""Unlimited joints (base yaw, roll joints) are sampled in [-pi, pi]."""


@dataclass(frozen=True)
class ActionLayout:
    """Layout of the 13-D ``pd_joint_delta_pos`` action of ManiSkill's Fetch (all in [-1, 1]).

    ``arm`` drives the 7 arm joints (delta +-0.1 rad), ``gripper`` one absolute finger target
    (both fingers, mimic), ``body`` the deltas of head pan, head tilt and torso, ``base`` the
    forward velocity and the yaw rate of the base.
    """

    arm: slice = field(default_factory=lambda: slice(0, 7))
    gripper: slice = field(default_factory=lambda: slice(7, 8))
    body: slice = field(default_factory=lambda: slice(8, 11))
    base: slice = field(default_factory=lambda: slice(11, 13))
    arm_joints: tuple[str, ...] = ARM_JOINTS
    gripper_joints: tuple[str, ...] = FINGER_JOINTS
    body_joints: tuple[str, ...] = ("head_pan_joint", "head_tilt_joint", TORSO_JOINT)
    base_joints: tuple[str, ...] = BASE_JOINTS
    head_dims: tuple[int, ...] = (8, 9)
    """Dims that MS-HAB zeroes to keep the head still."""
    arm_step: float = 0.1
    """Largest arm joint delta per control step (rad) at action 1."""
    body_step: float = 0.1
    """Largest head / torso delta per control step (rad, m) at action 1."""

    @property
    def dim(self) -> int:
        return self.base.stop


ACTION_LAYOUT = ActionLayout()


@dataclass(frozen=True)
class JointSpec:
    """One joint as the URDF declares it (origin and axis in the parent/child frame)."""

    name: str
    type: str  # "revolute", "continuous", "prismatic", "fixed"
    parent: str
    child: str
    origin_xyz: tuple[float, float, float]
    origin_rpy: tuple[float, float, float]
    axis: tuple[float, float, float]
    lower: float
    upper: float

    @property
    def is_active(self) -> bool:
        return self.type != "fixed"


def _floats(text: str | None, default: str) -> tuple[float, ...]:
    return tuple(float(v) for v in (text or default).split())


def parse_urdf_joints(urdf: Path) -> dict[str, JointSpec]:
    """Read every joint of ``urdf``; raise :class:`RobotModelError` on a missing or corrupt file."""
    urdf = Path(urdf)
    if not urdf.is_file():
        raise RobotModelError(
            f"Fetch URDF not found: {urdf}. Run `make setup` (or reinstall mani-skill) to restore it."
        )
    try:
        root = ET.parse(urdf).getroot()
    except ET.ParseError as e:
        raise RobotModelError(
            f"Fetch URDF {urdf} is not valid XML ({e}). Restore the file or rerun `make setup`."
        ) from None
    if root.tag != "robot":
        raise RobotModelError(f"{urdf} is not a URDF: root element is <{root.tag}>, expected <robot>.")
    joints: dict[str, JointSpec] = {}
    for j in root.findall("joint"):
        try:
            name, jtype = j.attrib["name"], j.attrib["type"]
            origin = j.find("origin")
            axis = j.find("axis")
            limit = j.find("limit")
            lower, upper = -math.inf, math.inf
            if jtype in ("revolute", "prismatic") and limit is not None:
                lower, upper = float(limit.attrib["lower"]), float(limit.attrib["upper"])
            joints[name] = JointSpec(
                name=name,
                type=jtype,
                parent=j.find("parent").attrib["link"],  # type: ignore[union-attr]
                child=j.find("child").attrib["link"],  # type: ignore[union-attr]
                origin_xyz=_floats(origin.get("xyz") if origin is not None else None, "0 0 0"),  # type: ignore[arg-type]
                origin_rpy=_floats(origin.get("rpy") if origin is not None else None, "0 0 0"),  # type: ignore[arg-type]
                axis=_floats(axis.get("xyz") if axis is not None else None, "1 0 0"),  # type: ignore[arg-type]
                lower=lower,
                upper=upper,
            )
        except (KeyError, AttributeError, ValueError) as e:
            raise RobotModelError(
                f"Fetch URDF {urdf}: joint {j.attrib.get('name', '?')!r} is malformed ({type(e).__name__}: {e})."
            ) from None
    return joints


@dataclass(frozen=True)
class FetchSpec:
    """Joint names, orders, limits and conversions of the Fetch, read from one URDF."""

    urdf: Path
    joints: dict[str, JointSpec] = field(repr=False)

    # --- orders -------------------------------------------------------------------------
    @property
    def joint_names(self) -> tuple[str, ...]:
        """Active joints in the canonical (SAPIEN) order."""
        return SAPIEN_JOINT_ORDER

    @property
    def nq(self) -> int:
        return len(SAPIEN_JOINT_ORDER)

    def index(self, name: str) -> int:
        """Index of joint ``name`` in the canonical (SAPIEN) order."""
        try:
            return SAPIEN_JOINT_ORDER.index(name)
        except ValueError:
            raise ConfigurationError(f"unknown Fetch joint {name!r}; known: {', '.join(SAPIEN_JOINT_ORDER)}") from None

    def indices(self, names: tuple[str, ...] | list[str]) -> np.ndarray:
        return np.array([self.index(n) for n in names], dtype=np.int64)

    @functools.cached_property
    def sapien_to_drake_perm(self) -> np.ndarray:
        """``q_drake = q_sapien[..., perm]``."""
        return np.array([SAPIEN_JOINT_ORDER.index(n) for n in DRAKE_JOINT_ORDER], dtype=np.int64)

    @functools.cached_property
    def drake_to_sapien_perm(self) -> np.ndarray:
        """``q_sapien = q_drake[..., perm]``."""
        return np.array([DRAKE_JOINT_ORDER.index(n) for n in SAPIEN_JOINT_ORDER], dtype=np.int64)

    def to_drake(self, q_sapien: Any) -> Any:
        """Reorder the last axis from SAPIEN to Drake order (numpy arrays or torch tensors)."""
        return q_sapien[..., self.sapien_to_drake_perm]

    def to_sapien(self, q_drake: Any) -> Any:
        """Reorder the last axis from Drake to SAPIEN order (numpy arrays or torch tensors)."""
        return q_drake[..., self.drake_to_sapien_perm]

    # --- limits ---------------------------------------------------------------------------
    @functools.cached_property
    def lower(self) -> np.ndarray:
        """Lower position limits, SAPIEN order (-inf for continuous joints)."""
        return np.array([self.joints[n].lower for n in SAPIEN_JOINT_ORDER])

    @functools.cached_property
    def upper(self) -> np.ndarray:
        return np.array([self.joints[n].upper for n in SAPIEN_JOINT_ORDER])

    @functools.cached_property
    def continuous(self) -> np.ndarray:
        """Mask of unlimited joints (base yaw and the three roll joints)."""
        return ~(np.isfinite(self.lower) & np.isfinite(self.upper))

    @functools.cached_property
    def prismatic_mask(self) -> np.ndarray:
        """Mask of prismatic joints (base x, y, torso, fingers): their steps are in metres."""
        return np.array([self.joints[n].type == "prismatic" for n in SAPIEN_JOINT_ORDER])

    def sample_bounds(self, base_xy: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
        """Finite bounds for sampling: limits, [-pi, pi] for unlimited joints, +-base_xy for the base."""
        lo, hi = self.lower.copy(), self.upper.copy()
        lo[self.continuous], hi[self.continuous] = -CONTINUOUS_SAMPLE_RANGE, CONTINUOUS_SAMPLE_RANGE
        for n in BASE_JOINTS[:2]:
            i = self.index(n)
            lo[i], hi[i] = max(lo[i], -base_xy), min(hi[i], base_xy)
        return lo, hi

    def sample_uniform(self, rng: np.random.Generator, n: int, base_xy: float = 2.0) -> np.ndarray:
        """``n`` configurations drawn uniformly within :meth:`sample_bounds` (SAPIEN order)."""
        lo, hi = self.sample_bounds(base_xy)
        return rng.uniform(lo, hi, size=(n, self.nq))

    @property
    def rest_qpos(self) -> np.ndarray:
        """The rest keyframe in SAPIEN order (a copy)."""
        return REST_QPOS_SAPIEN.copy()

    # --- validation -------------------------------------------------------------------------
    def validate(self, q: Any, order: Order = "sapien", check_limits: bool = True, tol: float = 1e-6) -> np.ndarray:
        """Return ``q`` as float64 of shape (15,) or (N, 15), or raise :class:`ConfigurationError`.

        The message names the offending joint, the value and the limit.
        """
        names = SAPIEN_JOINT_ORDER if order == "sapien" else DRAKE_JOINT_ORDER
        try:
            arr = np.asarray(q, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise ConfigurationError(f"joint configuration is not numeric: {e}") from None
        if arr.ndim not in (1, 2) or arr.shape[-1] != self.nq:
            raise ConfigurationError(
                f"expected {self.nq} Fetch joint positions in {order} order ({', '.join(names)}), "
                f"got an array of shape {arr.shape}"
            )
        rows = arr.reshape(-1, self.nq)
        bad = ~np.isfinite(rows)
        if bad.any():
            r, c = np.argwhere(bad)[0]
            raise ConfigurationError(
                f"joint {names[c]!r} (index {c}, {order} order{', row ' + str(r) if arr.ndim == 2 else ''}) is {rows[r, c]}; "
                "every joint position must be a finite number"
            )
        if check_limits:
            perm = slice(None) if order == "sapien" else self.sapien_to_drake_perm
            lo, hi = self.lower[perm], self.upper[perm]
            out = (rows < lo - tol) | (rows > hi + tol)
            if out.any():
                r, c = np.argwhere(out)[0]
                raise ConfigurationError(
                    f"joint {names[c]!r} (index {c}, {order} order{', row ' + str(r) if arr.ndim == 2 else ''}) = "
                    f"{rows[r, c]:.6g} is outside its limits [{lo[c]:.6g}, {hi[c]:.6g}]"
                )
        return arr

    def check_against_urdf(self) -> None:
        """Raise :class:`RobotModelError` if the URDF lacks a joint this spec names."""
        missing = [n for n in SAPIEN_JOINT_ORDER if n not in self.joints or not self.joints[n].is_active]
        if missing:
            raise RobotModelError(f"URDF {self.urdf} lacks the active joints {missing}; is it a Fetch URDF?")


def load_fetch_spec(urdf: Path | str | None = None) -> FetchSpec:
    """Parse the Fetch spec from ``urdf`` (default: the URDF that mani-skill ships)."""
    if urdf is None:
        return _default_spec()
    spec = FetchSpec(urdf=Path(urdf), joints=parse_urdf_joints(Path(urdf)))
    spec.check_against_urdf()
    return spec


@functools.lru_cache(maxsize=1)
def _default_spec() -> FetchSpec:
    from mpahrl.paths import maniskill_fetch_urdf

    return load_fetch_spec(maniskill_fetch_urdf())
