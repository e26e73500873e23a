"""The scripted expert's phases, what it derives from zeta at reset (``ExpertPlan``) and what
changes step by step (``ExpertState``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np


class Phase(str, Enum):
    """One stage of a subtask's script (its value is the name the bench and traces print)."""

    STOW = "stow"
    """Navigate retry: the arm to rest before driving."""
    BASE = "base"
    """Drive along zeta's base waypoints, the arm as zeta drives it."""
    ARM = "arm"
    """Pursue zeta's arm waypoints up to 10 cm short of the target."""
    PRE = "pre"
    """Servo the TCP to the pre-grasp stand-off (Open: turn onto the handle grasp)."""
    ALIGN = "align"
    """Servo along the approach onto the grasp."""
    GRIP = "grip"
    """Close the fingers (Pick, Open) or open them (Place)."""
    PUSH = "push"
    """Move the handle along its joint's path, holding the grasp, the base following."""
    AROUND = "around"
    """Open of a door ajar: a fist around its free edge onto its inner face."""
    RELEASE = "release"
    """Open the fingers."""
    LIFT = "lift"
    """Back off along the gripper axis (Place: up off the object)."""
    RETRACT = "retract"
    """Back to rest: along zeta's arm waypoints (Pick, Place) or straight (handles)."""
    HOLD = "hold"
    """At rest: keep the arm there, gently, until the episode ends."""


@dataclass
class ExpertPlan:
    """What the expert takes from zeta at reset (world-independent: base waypoints in the world,
    arm waypoints and orientations in the base frame)."""

    base_wp: np.ndarray
    """(n, 3) base x, y, yaw: the positions where zeta drives, and its final yaw."""
    base_carry: np.ndarray
    """(n,) m the base may carry its speed past each waypoint (0 at sharp bends and cusps)."""
    arm_wp: np.ndarray
    """(m, 8) torso + arm waypoints pursued (grown by the grasp configuration once made)."""
    approach_R: np.ndarray
    """Zeta's final TCP orientation in the base frame (x: the approach)."""
    zeta_end: np.ndarray | None
    """Pick / Place: zeta's final torso + arm, the shape the servo keeps near."""
    rest_arm: np.ndarray
    drive_arm: np.ndarray
    """The torso + arm zeta's base stage was checked with."""
    pre_back: float
    """m the pre-grasp stands off the target along the approach."""
    align_back: float
    """m the grasp stands off the target (the finger pads reach past the TCP)."""
    grasp_obj: object | None = None
    """Pick: the object's spec (the grasp point follows the object)."""


@dataclass
class ExpertState:
    """The expert's step-to-step memory."""

    phase: Phase
    yaw_seen: float
    """The base yaw joint as read last step (wrapped)."""
    yaw_u: float
    """The base yaw unwrapped, continuous like zeta's."""
    grip: float
    """Gripper command: 1 open, -1 closed."""
    count: int = 0
    """Steps in the current phase (or at the current waypoint)."""
    bi: int = 1
    """Base waypoint pursued."""
    ai: int = 0
    """Arm waypoint pursued."""
    e_sum: np.ndarray = field(default_factory=lambda: np.zeros(8))
    """Summed joint error of the integral action (per phase)."""
    e_phase: Phase | None = None
    """The phase e_sum belongs to."""
    regrasps: int = 0
    slipped: int = 0
    """Consecutive steps a handle was not held while pulling."""
    shut: int = 0
    """Close: consecutive steps the articulation has been shut and still."""
    sweeping: bool = False
    """Open of a door: pushing its inner face, not pulling the handle."""
    sweep_i: int = 0
    orbit: bool = False
    """The base follows the door by orbiting its hinge."""
    grasp_in_link: np.ndarray | None = None
    """The handle grasp in the handle link's frame, once made."""
    handle_a_base: np.ndarray | None = None
    """The handle grasp's approach in the base frame, chosen per attempt."""
    handle_in_base: np.ndarray | None = None
    """(distance, bearing) from the base of the point the base keeps in place while pushing."""
    pre_q: np.ndarray | None = None
    lift_T: np.ndarray | None = None
    """After a handle or a Place: the TCP pose to back off to."""
    lift_q: np.ndarray | None = None
    """Close of a drawer: torso + arm at lift_T (one joint-space move)."""
