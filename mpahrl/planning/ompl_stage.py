"""One planning stage: a path between two configurations of some joints in a box, with OMPL.

The stage first tries the straight edge; only when that collides does it run an OMPL
planner. Termination is by the stage's :class:`~mpahrl.planning.budget.Budget` (Drake queries,
with a wall-clock safety net) or, for anytime planners, a path at most ``cost_ratio`` times the
straight-line length. Sampling is seeded (OMPL's global seed is reset before every stage) and
the budget counts work, not time, so a stage is reproducible unless the safety net cuts it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mpahrl.planning.budget import Budget
from mpahrl.planning.config import PlannerConfig

ANYTIME = ("rrtstar", "informed_rrtstar", "bitstar", "prmstar")
CHUNK_WORK = 50.0
"""Drake queries an anytime planner spends between two looks at its best path's length."""


@dataclass
class StageResult:
    path: np.ndarray | None  # (n, D) states, start first, goal last
    reason: str = ""  # "" | "checks" (the budget's queries are spent) | "clock" (its safety net)
    direct: bool = False
    proposed: bool = False
    """The path follows the proposal (e.g. the base's grid path), OMPL bridging only where its
    edges collide, then shortcut."""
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


def edge_valid(valid, a: np.ndarray, b: np.ndarray, step: float, budget: Budget | None = None) -> bool:
    """Every state between a and b at most ``step`` apart is valid (False, too, once ``budget``
    is exhausted: the edge is then not known to be valid)."""
    for x in edge_states(a, b, step):
        if not valid(x) or (budget is not None and budget.exhausted()):
            return False
    return True


def path_length(p: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def shortcut(
    valid, path: np.ndarray, step: float, rounds: int, rng: np.random.Generator, budget: Budget | None = None
) -> np.ndarray:
    """Greedy vertex reduction (skip to the farthest directly reachable vertex), then random
    shortcuts between points on the path; both keep the path valid at ``step``. The random
    rounds stop early when ``budget`` is exhausted: the path is valid after every round."""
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
        if len(p) < 3 or (budget is not None and budget.exhausted()):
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


def _follow(valid, guide: np.ndarray, lo, hi, cfg: PlannerConfig, budget: Budget, seed: int) -> np.ndarray | None:
    """A valid path along ``guide`` (start first, goal last, both valid): its valid waypoints,
    joined by its own edges where those are valid and by a short OMPL search where not (a tight
    start to back out of, a corridor the guide misses by a centimetre); None when a search
    spends ``budget``."""
    ok = [True] + [bool(valid(p)) for p in guide[1:-1]] + [True]
    out, k = [guide[0]], 0
    while k < len(guide) - 1:
        if budget.exhausted():
            return None
        if ok[k + 1] and edge_valid(valid, guide[k], guide[k + 1], cfg.resolution, budget):
            out.append(guide[k + 1])
            k += 1
            continue
        j = next(j for j in range(k + 1, len(guide)) if ok[j])
        seg = _ompl(valid, lo, hi, guide[k], guide[j], cfg, budget, seed + k)
        if seg is None:
            return None
        out.extend(seg[1:])
        k = j
    return np.asarray(out)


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
    budget: Budget,
    seed: int,
    plan_budget: Budget | None = None,
    propose: Callable[[], np.ndarray | None] | None = None,
) -> StageResult:
    """A valid path start -> goal inside [lo, hi] (start and goal are valid), or none when the
    search spent ``budget``; ``plan_budget`` (the whole plan's) ends the shortcutting. Tried in
    turn: the straight edge, the guide ``propose()`` returns (waypoints, start first, goal last;
    None: no guide) followed with OMPL bridging its colliding stretches (within half the
    budget), an OMPL search from start to goal. Every search grows its box to hold its start and goal: a live
    start read from the float32 simulation can lie a hair past a joint limit (measured: the
    torso 2e-9 m above its upper limit), and OMPL gives up at once on a start out of bounds."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    if edge_valid(valid, start, goal, cfg.resolution, budget):
        p = np.stack([start, goal])
        return StageResult(p, direct=True, raw_length=path_length(p), seconds=time.perf_counter() - t0)
    proposal = propose() if propose is not None else None
    if proposal is not None:
        proposal = np.asarray(proposal, dtype=np.float64).copy()
        proposal[0], proposal[-1] = start, goal
    raw = None
    if proposal is not None and len(proposal) >= 2:
        raw = _follow(valid, proposal, lo, hi, cfg, budget.share(0.5), seed)
    proposed = raw is not None
    if raw is None:
        raw = _ompl(valid, lo, hi, start, goal, cfg, budget, seed)
    t1 = time.perf_counter()
    if raw is None:
        return StageResult(None, "clock" if budget.out_of_time() else "checks", seconds=t1 - t0)
    p = shortcut(valid, raw, cfg.resolution, cfg.shortcut_rounds, rng, plan_budget) if cfg.shortcut_rounds > 0 else raw
    t2 = time.perf_counter()
    return StageResult(p, proposed=proposed, raw_length=path_length(raw), seconds=t2 - t0, simplify_s=t2 - t1)


def _ompl(valid, lo, hi, start, goal, cfg: PlannerConfig, budget: Budget, seed: int) -> np.ndarray | None:
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    D = len(start)
    lo = np.minimum(lo, np.minimum(start, goal))  # OMPL gives up at once on a start out of bounds
    hi = np.maximum(hi, np.maximum(start, goal))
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
            while not budget.exhausted():
                chunk, before = budget.chunk(CHUNK_WORK), budget.counter.work
                ss.solve(ob.PlannerTerminationCondition(chunk.exhausted))
                if ss.haveExactSolutionPath() and ss.getSolutionPath().length() <= cfg.cost_ratio * straight:
                    break
                if budget.counter.work == before:  # the planner gave up without a check (nothing to search)
                    break
        else:
            ss.solve(ob.PlannerTerminationCondition(budget.exhausted))
        if ss.haveExactSolutionPath():
            p = ss.getSolutionPath()
            out = np.array([p.getState(i)[0:D] for i in range(p.getStateCount())], dtype=np.float64)
            out[0], out[-1] = start, goal
    finally:
        del ss, planner, si, space, bounds, a, b  # locals only: no nanobind leak warnings at exit
    return out
