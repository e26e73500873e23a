"""One planning stage: a path between two configurations of some joints in a box, with OMPL.

The stage first tries the straight edge; only when that collides does it run an OMPL
planner. Termination is by a deadline or (for anytime planners) a path at most
``cost_ratio`` times the straight-line length. Sampling is seeded (OMPL's global seed is reset
before every stage), so a stage that is not cut off by the deadline is reproducible.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from mpahrl.planning.config import PlannerConfig

ANYTIME = ("rrtstar", "informed_rrtstar", "bitstar", "prmstar")
_CHUNK_S = 0.02


@dataclass
class StageResult:
    path: np.ndarray | None  # (n, D) states, start first, goal last
    reason: str = ""  # "" | "timeout"
    direct: bool = False
    raw_length: float = 0.0
    seconds: float = 0.0
    simplify_s: float = 0.0


def edge_states(a: np.ndarray, b: np.ndarray, step: float) -> np.ndarray:
    """States strictly between a and b, at most ``step`` apart (Euclidean), in bisection order
    (midpoint first) so that a blocked edge is usually found with few checks."""
    n = max(1, math.ceil(float(np.linalg.norm(b - a)) / step))
    if n == 1:
        return np.zeros((0, len(a)))
    order, seen = [], set()
    k = 1
    while len(order) < n - 1:
        for i in range(1, 2 * k, 2):
            j = round(i * n / (2 * k))
            if 0 < j < n and j not in seen:
                seen.add(j)
                order.append(j)
        k *= 2
    t = np.asarray(order, dtype=np.float64)[:, None] / n
    return a + t * (b - a)


def edge_valid(valid, a: np.ndarray, b: np.ndarray, step: float) -> bool:
    return all(valid(x) for x in edge_states(a, b, step))


def path_length(p: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def shortcut(
    valid, path: np.ndarray, step: float, rounds: int, rng: np.random.Generator, stop_at: float | None = None
) -> np.ndarray:
    """Greedy vertex reduction (skip to the farthest directly reachable vertex), then random
    shortcuts between points on the path; both keep the path valid at ``step``. The random
    rounds stop early at time ``stop_at`` (perf_counter): the path is valid after every round."""
    p = [path[0]]
    i = 0
    while i < len(path) - 1:
        j = len(path) - 1
        while j > i + 1 and not edge_valid(valid, path[i], path[j], step):
            j -= 1
        p.append(path[j])
        i = j
    p = np.asarray(p)
    for _ in range(rounds):
        if len(p) < 3 or (stop_at is not None and time.perf_counter() > stop_at):
            break
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        t0, t1 = np.sort(rng.uniform(0, s[-1], 2))
        i0, i1 = np.searchsorted(s, t0, "right") - 1, np.searchsorted(s, t1, "right") - 1
        if i1 <= i0:
            continue
        a = p[i0] + (t0 - s[i0]) / max(s[i0 + 1] - s[i0], 1e-12) * (p[i0 + 1] - p[i0])
        b = p[i1] + (t1 - s[i1]) / max(s[i1 + 1] - s[i1], 1e-12) * (p[i1 + 1] - p[i1])
        if np.linalg.norm(b - a) + 1e-9 >= t1 - t0:
            continue
        if valid(a) and valid(b) and edge_valid(valid, a, b, step):
            p = np.concatenate([p[: i0 + 1], [a, b], p[i1 + 1 :]])
    return p


def _make_planner(name: str, si):
    from ompl import geometric as og

    cls = {
        "rrtconnect": og.RRTConnect,
        "rrtstar": og.RRTstar,
        "informed_rrtstar": og.InformedRRTstar,
        "bitstar": og.BITstar,
        "aorrtc": og.AORRTC,
        "prmstar": og.PRMstar,
    }[name]
    return cls(si)


def plan_stage(
    valid,
    lo: np.ndarray,
    hi: np.ndarray,
    start: np.ndarray,
    goal: np.ndarray,
    cfg: PlannerConfig,
    deadline: float,
    seed: int,
    hard_deadline: float | None = None,
) -> StageResult:
    """A valid path start -> goal inside [lo, hi] (start and goal are valid), or a timeout.
    ``deadline`` ends the search; ``hard_deadline`` (the whole plan's) ends the shortcutting,
    past which the plan is a timeout anyway. The box is grown to hold start and goal: a live
    start read from the float32 simulation can lie a hair past a joint limit (measured: the
    torso 2e-9 m above its upper limit), and OMPL gives up at once on a start out of bounds."""
    t0 = time.perf_counter()
    lo = np.minimum(lo, np.minimum(start, goal))
    hi = np.maximum(hi, np.maximum(start, goal))
    rng = np.random.default_rng(seed)
    if edge_valid(valid, start, goal, cfg.resolution):
        p = np.stack([start, goal])
        return StageResult(p, direct=True, raw_length=path_length(p), seconds=time.perf_counter() - t0)
    raw = _ompl(valid, lo, hi, start, goal, cfg, deadline, seed)
    t1 = time.perf_counter()
    if raw is None:
        return StageResult(None, "timeout", seconds=t1 - t0)
    p = (
        shortcut(valid, raw, cfg.resolution, cfg.shortcut_rounds, rng, hard_deadline)
        if cfg.shortcut_rounds > 0
        else raw
    )
    t2 = time.perf_counter()
    return StageResult(p, raw_length=path_length(raw), seconds=t2 - t0, simplify_s=t2 - t1)


def _ompl(valid, lo, hi, start, goal, cfg: PlannerConfig, deadline: float, seed: int) -> np.ndarray | None:
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    D = len(start)
    ou.setLogLevel(ou.LogLevel.LOG_NONE)  # OMPL warns when the seed is reset; that is intended here
    ou.RNG.setSeed(int(seed) % (2**31 - 1) + 1)
    space = ob.RealVectorStateSpace(D)
    bounds = ob.RealVectorBounds(D)
    for k in range(D):
        bounds.setLow(k, float(lo[k]))
        bounds.setHigh(k, float(hi[k]))
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    ss.setStateValidityChecker(lambda s: bool(valid(np.array(s[0:D]))))
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(min(0.5, cfg.resolution / space.getMaximumExtent()))
    a, b = space.allocState(), space.allocState()
    a[0:D] = [float(v) for v in start]
    b[0:D] = [float(v) for v in goal]
    ss.setStartAndGoalStates(a, b)
    planner = _make_planner(cfg.planner, si)
    if cfg.max_step > 0 and hasattr(planner, "setRange"):
        planner.setRange(float(cfg.max_step))
    ss.setPlanner(planner)
    straight = float(np.linalg.norm(goal - start))
    out = None
    try:
        if cfg.planner in ANYTIME:
            while time.perf_counter() < deadline:
                chunk_end = min(deadline, time.perf_counter() + _CHUNK_S)
                ss.solve(ob.PlannerTerminationCondition(lambda: time.perf_counter() >= chunk_end))
                if ss.haveExactSolutionPath() and ss.getSolutionPath().length() <= cfg.cost_ratio * straight:
                    break
        else:
            ss.solve(ob.PlannerTerminationCondition(lambda: time.perf_counter() >= deadline))
        if ss.haveExactSolutionPath():
            p = ss.getSolutionPath()
            out = np.array([p.getState(i)[0:D] for i in range(p.getStateCount())], dtype=np.float64)
            out[0], out[-1] = start, goal
    finally:
        del ss, planner, si, space, bounds, a, b  # locals only: no nanobind leak warnings at exit
    return out
