"""Planner settings (a dataclass; YAML files under configs/ set any subset of its fields)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

from mpahrl.errors import MpahrlError

PLANNERS = ("rrtconnect", "rrtstar", "informed_rrtstar", "bitstar", "aorrtc", "prmstar")


class PlannerConfigError(MpahrlError):
    """A planner configuration (file or keyword) is malformed."""


GOAL_DISTANCES = ("geodesic", "straight")


@dataclass(frozen=True)
class PlannerConfig:
    planner: str = "rrtconnect"
    """OMPL planner of both stages (one of PLANNERS). The default plans to the first solution
    and shortcuts it; ``rrtstar`` is the paper's anytime planner."""
    check_budget: int = 12000
    """Drake collision queries the search may spend (target selection, both stages,
    shortcutting; a 2-D prefilter decision counts as ``budget.PREFILTER_COST`` of one). Work,
    not time, ends a search, so a seeded plan is the same on an idle and on a loaded machine.
    Typical plans spend a few hundred (median 150 on the planning bench); 12000 is about 3 s
    on these 2-core machines, and bounds the rare narrow-passage cases."""
    time_budget: float = 20.0
    """Wall-clock safety net (s) for the whole plan, verification included; a plan cut by it is
    a timeout that depends on the machine's speed, so it is set far above what
    ``check_budget`` takes (~0.25 ms per query)."""
    cost_ratio: float = 1.2
    """Anytime planners stop once a stage's path is at most this times its straight-line length."""
    resolution: float = 0.03
    """Largest step (planning metric: metres and radians) between states checked while planning."""
    verify_step: float = 0.01
    """Largest base translation (m) and torso step (m) between verified states."""
    verify_step_angle: float = math.radians(1.0)
    """Largest step of any revolute joint (base yaw included) between verified states."""
    verify_clearance_skip: bool = True
    """Base-only edges: states proven free by a checked state's clearance are not queried
    (planning/verify.py; the same verdict, fewer queries). False queries every state."""
    verify_tolerance: float = 1e-4
    """m: the verification accepts a path whose states penetrate the scene at most this deep. A
    path checked at the planning resolution may graze a surface between its samples (measured:
    an estop 2e-7 m into an open fridge door, an edge sliding along it), which the re-plan at the
    verification resolution grazes again elsewhere; a tenth of a millimetre is far below
    PhysX's contact offset. 0: any contact fails the path."""
    segment_repairs: int = 3
    """Edges that fail the fine verification re-planned alone at its resolution (their two
    ends are valid states of the path), before the whole plan is re-planned at it once."""
    max_step: float = 1.0
    """Extension length of the tree planners (planning metric); 0 keeps OMPL's default (a fifth
    of the space's extent), which extends blindly across narrow passages such as a fridge
    Close's arm stage and searches much longer there (figures in 4b9252d's message)."""
    anytime_max_step: float = 0.3
    """Extension length of the anytime planners (planning metric; 0: ``max_step``). RRT* checks
    each new state's edges to its k nearest whole, so a long extension near furniture is
    mostly spent on edges that collide (layout 4: 38 of 40 problems planned with 0.3, 35 with
    OMPL's default)."""
    anytime_patience: float = 1000.0
    """Drake queries an anytime planner may spend without shortening its best path by
    ``anytime_min_gain`` before it stops (0: it spends its whole share, as before): a
    converged base stage left the arm stage and the repair of its verification too little."""
    anytime_min_gain: float = 0.01
    """Relative shortening of the best path that counts as progress for ``anytime_patience``."""
    restart_work: float = 0.0
    """Drake queries a search may spend without a solution before it restarts with a fresh tree
    and another seed; each further attempt gets twice the one before, the last whatever is left
    of the stage's share (anytime planners restart only until their first solution). 0 (the
    default): one attempt. 1500 planned 2 more of the planning bench's 421 problems (0.990 vs
    0.988; a fridge Close's arm stage took 1.7 k to over 10 k queries over six seeds), but it
    changed the plans of layout 9's fridge Open, whose failed first attempt the chain's retries
    then no longer recovered (SetTable on layouts 8-9: 16 of 20 with recovery; with 0, the
    traced seeds 1 and 3 complete again)."""
    shortcut_rounds: int = 40
    """Random shortcut attempts per stage (0 disables shortcutting)."""
    shortcut_min_gain: float = 0.002
    """A random shortcut is checked only when it would shorten the path by at least this share
    of its length (0: any gain): on a path that is already nearly straight most shortcuts gain
    a thousandth or less, each at the price of a whole edge's checks."""
    arm_retries: int = 2
    """Further arm-stage searches, each with another seed, while the arm path's joint travel (the
    sum over its edges of the largest joint change: what sets how long the arm takes) exceeds
    ``arm_detour_ratio`` times the straight line's; the least travel is kept. A search that
    takes a detour around an obstacle keeps it through shortcutting, and the arm's time goes
    with it."""
    arm_detour_ratio: float = 1.5
    goal_candidates: int = 256
    """Best-scoring goal configurations tried before the goal is declared infeasible. Two Drake
    queries each (the goal, and the goal base with the start arm), spent only while the better
    ones fail: the best-scoring members cluster, and by a fridge the start arm can hit the
    wall at all of the 40 best (layout 7's Close, planned from member 41 onwards)."""
    score_weight: float = 0.1
    """w of the paper's target score s = d + w * ||dq||^2 (the paper leaves w open)."""
    handle_score_weight: float = 0.3
    """w for an Open or Close (``PlanningProblem.handle``): the arm goes to the handle, moves
    it, and must be back at rest within the horizon, at ~0.6 rad/s per joint; a member at the
    edge of reach (the wrist flexed 2.4 rad from rest rather than 1.6) leaves no time for the
    way back, and 0.1 takes it for a few centimetres less base travel."""
    goal_clearance: float = 0.0
    """m between the scene and the robot's links (the hand excepted) preferred at the goal: of
    the ``goal_candidates`` best-scoring goals, the best one this clear is taken, else the best
    collision-free one (0: off, the default). Region members are collision-free but often within
    millimetres of a fridge's wall (median 1.4 mm for the apple's Pick); with 0.02 the scripted
    expert's success over 8 subtask cases was unchanged within noise, so it is an option."""
    arm_way_candidates: int = 8
    """Navigate to an Open's handle (``PlanningProblem.prefer_arm_way``): of the best-scoring
    collision-free members, this many are tried for one the arm reaches from its start in a
    straight joint-space line (clear until the TCP is within ``contact_radius`` of the grasp),
    taken first; none: the best-scoring. The score counts the arm's joint travel as if
    straight, and a member whose arm must go round the door (over it or under it) cost a
    layout-9 fridge Open its 200 steps. 0: off. With 8 the layout-9 fridge Opens that needed a
    retry pass at the first attempt; the Navigate after them, by the open door, needs the
    local differential repair of base edges (``differential_repair_share``): without it that
    Navigate's zeta was not executable and all its attempts timed out."""
    differential_repair_share: float = 0.25
    """Navigate (base-only problems): share of the budget left that re-plans one base edge whose
    turn-drive-turn rewrite collides, with the differential drive's own motion as the search's
    edges (hierarchical._differential_repair); 0: such edges stay holonomic (reward-only), as
    they do in the manipulations' short base moves."""
    base_grid: bool = True
    """Navigate (base-only problems): follow the cheapest grid path over the clearance field
    (planning.grid_path), OMPL bridging where it collides, before a full OMPL search; off: the
    straight edge, then OMPL. Manipulation subtasks' short base moves always use OMPL: a guide
    that drives along its heading turns the robot, holding an object by a table, for 5 cm."""
    goal_distance: str = "straight"
    """Navigate (base-only problems): the distance d of the goal score, "straight" (the line;
    manipulation problems always use it: their base moves are short) or "geodesic" (the way
    over free floor from the start, where it exceeds the line by more than
    ``geodesic_slack``: a member behind a wall or an open door is far). Not the default: in
    the live SetTable chain of layout 9 the geodesic took, for the Navigate to the drawer
    Close, a member from which that Close timed out at every attempt (seeds 0 and 3), where
    the straight line's member completes the chain."""
    geodesic_slack: float = 0.3
    """m: see ``goal_distance``."""
    contact_radius: float = 0.1
    """m: where the problem lets the gripper touch scene bodies (a handle's link, the object to
    pick), that contact counts only while the TCP is within this distance of the selected
    goal's TCP; elsewhere on the path it is a collision (a door handle's link is the whole
    panel, which the hand must not sweep on its way to the handle). 0: anywhere (the old rule;
    also used where the start or the goal base's start arm already touches them)."""
    base_margin: float = 2.0
    """Base-stage bounds: the box around start and goal grown by this much (m), and by
    doubling margins while it holds no way round the walls (see ClearanceField.box_connecting)."""
    seed: int = 0

    def __post_init__(self) -> None:
        if self.planner not in PLANNERS:
            raise PlannerConfigError(f"planner {self.planner!r} is unknown; choose one of {', '.join(PLANNERS)}")
        for name in (
            "goal_clearance",
            "contact_radius",
            "verify_tolerance",
            "restart_work",
            "anytime_max_step",
            "anytime_patience",
            "anytime_min_gain",
            "shortcut_min_gain",
            "differential_repair_share",
            "geodesic_slack",
            "score_weight",
            "handle_score_weight",
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise PlannerConfigError(f"planner config {name} must be a number >= 0, got {v!r}")
        for name in (
            "check_budget",
            "time_budget",
            "resolution",
            "verify_step",
            "verify_step_angle",
            "cost_ratio",
            "arm_detour_ratio",
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise PlannerConfigError(f"planner config {name} must be a positive number, got {v!r}")
        if isinstance(self.check_budget, bool) or not isinstance(self.check_budget, int):
            raise PlannerConfigError(f"planner config check_budget must be a whole number, got {self.check_budget!r}")
        for name in ("arm_way_candidates", "segment_repairs", "arm_retries"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise PlannerConfigError(f"planner config {name} must be a whole number >= 0, got {v!r}")
        if not isinstance(self.verify_clearance_skip, bool):
            raise PlannerConfigError(
                f"planner config verify_clearance_skip must be true or false, got {self.verify_clearance_skip!r}"
            )
        if self.differential_repair_share > 1.0:
            raise PlannerConfigError(
                f"planner config differential_repair_share must be a share in [0, 1], got {self.differential_repair_share}"
            )
        if self.goal_distance not in GOAL_DISTANCES:
            raise PlannerConfigError(
                f"planner config goal_distance must be one of {', '.join(GOAL_DISTANCES)}, got {self.goal_distance!r}"
            )
        if self.cost_ratio < 1.0:
            raise PlannerConfigError(f"planner config cost_ratio must be >= 1, got {self.cost_ratio}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def for_retry(self, attempt: int) -> "PlannerConfig":
        """The config of the ``attempt``-th retry of a subtask (0: this one): budgets (queries
        and safety net) ``1 + attempt`` times as large and another seed. Planning is seeded and
        its budget counts work, so the same problem with the same seed and budget fails the
        same way again (a retry after a planning failure re-plans from the same state)."""
        if attempt <= 0:
            return self
        return replace(
            self,
            check_budget=self.check_budget * (1 + attempt),
            time_budget=self.time_budget * (1 + attempt),
            seed=self.seed + attempt,
        )

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "planner config") -> "PlannerConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise PlannerConfigError(f"{source}: unknown field(s) {unknown}; known: {sorted(known)}")
        try:
            return cls(**d)
        except TypeError as e:
            raise PlannerConfigError(f"{source}: {e}") from None

    @classmethod
    def from_yaml(cls, path: Path | str) -> "PlannerConfig":
        import yaml

        try:
            d = yaml.safe_load(Path(path).read_text()) or {}
        except (OSError, yaml.YAMLError) as e:
            raise PlannerConfigError(f"cannot read planner config {path}: {e}") from None
        if not isinstance(d, dict):
            raise PlannerConfigError(f"{path}: expected a mapping of PlannerConfig fields, got {type(d).__name__}")
        return cls.from_dict(d, str(path))
