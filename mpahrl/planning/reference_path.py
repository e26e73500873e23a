"""The planner's output: a reference path zeta, or a typed failure saying why there is none.

A :class:`ReferencePath` holds K+1 waypoints of the full Fetch configuration in SAPIEN joint
order (15 values; head and fingers stay at their start values) together with the arc length
of every waypoint over the 11 planning joints (base x, y, yaw + torso + 7 arm; metres and
radians mixed, the yaw difference wrapped), which is the ``s_traj`` / ``L_path`` of R_MP.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mpahrl.errors import MpahrlError
from mpahrl.geometry import wrap_angle

FORMAT = "mpahrl-path/2"
"""2: base stages rewritten by the fewest-turns search (base_motion.fewest_turns); /1 paths are stale."""


class PlanningError(MpahrlError):
    """Planning failed (raised only by callers that ask for an exception instead of a failure)."""


@dataclass
class PlannerStats:
    """What the planner did: timings (s), collision checks and stage outcomes."""

    planner: str = ""
    select_s: float = 0.0
    base_s: float = 0.0
    arm_s: float = 0.0
    simplify_s: float = 0.0
    verify_s: float = 0.0
    total_s: float = 0.0
    checks: int = 0
    search_work: float = 0.0
    """Drake-query equivalents the search spent (what ``PlannerConfig.check_budget`` bounds)."""
    prefilter_free: int = 0
    prefilter_blocked: int = 0
    verify_checks: int = 0
    base_direct: bool = False
    base_grid: bool = False
    """The base path follows the clearance grid's guide (OMPL bridging only where it collides),
    shortcut; no full OMPL search ran."""
    base_executable: bool = False
    """The base path is turn-in-place / straight-drive edges (executable by the Fetch's base)."""
    arm_direct: bool = False
    contact_zone: bool = False
    """The gripper's allowed contact held only near the goal's TCP (``PlannerConfig.contact_radius``)."""
    raw_length: float = 0.0
    straight_length: float = 0.0
    repairs: int = 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class PlanningFailure:
    """No valid path. ``reason`` is one of :data:`FAILURE_REASONS`."""

    reason: str
    message: str
    stats: PlannerStats = field(default_factory=PlannerStats)
    ok: bool = False

    def raise_error(self) -> None:
        raise PlanningError(f"planning failed ({self.reason}): {self.message}")


FAILURE_REASONS = ("invalid_start", "infeasible_goal", "timeout", "verification_failed")


def planning_distance(a: np.ndarray, b: np.ndarray, yaw_col: int = 2) -> np.ndarray:
    """Euclidean distance over planning coordinates with the yaw difference wrapped to (-pi, pi]."""
    d = np.asarray(b, dtype=np.float64) - np.asarray(a, dtype=np.float64)
    d[..., yaw_col] = wrap_angle(d[..., yaw_col])
    return np.linalg.norm(d, axis=-1)


@dataclass
class ReferencePath:
    """K+1 waypoints q(0..K) (SAPIEN order, 15-D) with arc lengths over the planning joints."""

    waypoints: np.ndarray  # (K+1, 15) float64
    planning_index: np.ndarray  # (11,) columns of the planning joints in SAPIEN order
    arc_length: np.ndarray = field(init=False)  # (K+1,) cumulative, arc_length[0] == 0
    stats: PlannerStats = field(default_factory=PlannerStats)
    meta: dict[str, Any] = field(default_factory=dict)
    ok: bool = True

    def __post_init__(self) -> None:
        self.waypoints = np.asarray(self.waypoints, dtype=np.float64)
        self.planning_index = np.asarray(self.planning_index, dtype=np.int64)
        if self.waypoints.ndim != 2 or len(self.waypoints) < 2 or not np.isfinite(self.waypoints).all():
            raise PlanningError(f"a reference path needs >= 2 finite waypoints, got shape {self.waypoints.shape}")
        qp = self.planning_q
        seg = planning_distance(qp[:-1], qp[1:])
        self.arc_length = np.concatenate([[0.0], np.cumsum(seg)])

    @property
    def planning_q(self) -> np.ndarray:
        """(K+1, 11) waypoints over the planning joints (base x, y, yaw, torso, 7 arm)."""
        return self.waypoints[:, self.planning_index]

    @property
    def length(self) -> float:
        """L_path: total arc length over the planning joints."""
        return float(self.arc_length[-1])

    @property
    def start(self) -> np.ndarray:
        return self.waypoints[0]

    @property
    def goal(self) -> np.ndarray:
        return self.waypoints[-1]

    def densify(self, step: float) -> "ReferencePath":
        """The same path with waypoints at most ``step`` apart (planning metric)."""
        out = [self.waypoints[:1]]
        for a, b in zip(self.waypoints[:-1], self.waypoints[1:]):
            n = max(1, math.ceil(float(planning_distance(a[self.planning_index], b[self.planning_index])) / step))
            t = np.linspace(0.0, 1.0, n + 1)[1:, None]
            out.append(interpolate(a, b, t, self.planning_index[2]))
        return ReferencePath(np.concatenate(out), self.planning_index, self.stats, dict(self.meta))

    # --- storage ------------------------------------------------------------------------------
    def save(self, path: Path | str, extra_meta: dict[str, Any] | None = None) -> None:
        """Write ``mpahrl-path/2`` (npz: waypoints, planning_index, meta JSON) atomically."""
        from mpahrl import atomic_io

        meta = {"format": FORMAT, "stats": self.stats.to_dict(), **self.meta, **(extra_meta or {})}
        with atomic_io.atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(
                    fh,
                    waypoints=self.waypoints,
                    planning_index=self.planning_index,
                    meta=np.array(json.dumps(meta, sort_keys=True, default=float)),
                )

    @classmethod
    def load(cls, path: Path | str) -> "ReferencePath":
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            if meta.get("format") != FORMAT:
                raise PlanningError(
                    f"{path}: format {meta.get('format')!r} is not {FORMAT!r}; rebuild it with `mpahrl build-paths`"
                )
            stats = PlannerStats(**meta.pop("stats", {}))
            return cls(z["waypoints"], z["planning_index"], stats, meta)


def interpolate(a: np.ndarray, b: np.ndarray, t: np.ndarray, yaw_col: int) -> np.ndarray:
    """Straight-line interpolation a -> b at fractions ``t`` ((n, 1)), yaw along the short way."""
    d = np.asarray(b, dtype=np.float64) - np.asarray(a, dtype=np.float64)
    d[yaw_col] = wrap_angle(d[yaw_col])
    return np.asarray(a, dtype=np.float64) + t * d
