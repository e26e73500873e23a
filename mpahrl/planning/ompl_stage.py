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


def edge_valid(
    valid, a: np.ndarray, b: np.ndarray, step: float, budget: Budget | None = None, end: bool = False
) -> bool:
    """Every state between a and b at most ``step`` apart is valid (False, too, once ``budget``
    is exhausted: the edge is then not known to be valid). The end states are the caller's
    (a search's are valid); ``end``: b is checked too, for an edge to a state made up after the
    search (a turn-drive-turn corner)."""
    for x in edge_states(a, b, step):
        if not valid(x) or (budget is not None and budget.exhausted()):
            return False
    return not end or bool(valid(b))


def path_length(p: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def shortcut(
    valid,
    path: np.ndarray,
    step: float,
    rounds: int,
    rng: np.random.Generator,
    budget: Budget | None = None,
    edge: Callable[[np.ndarray, np.ndarray], bool] | None = None,
    min_gain: float = 0.0,
) -> np.ndarray:
    """Greedy vertex reduction (skip to the farthest directly reachable vertex), then random
    shortcuts between points on the path; both keep the path valid at ``step``. The random
    rounds stop early when ``budget`` is exhausted: the path is valid after every round. A round
    whose shortcut would gain less than ``min_gain`` times the path's length checks nothing.
    ``edge``: the motion between two states where it is not the straight line (the base's
    turn-drive-turn); a shortcut then checks its three new edges, the pieces of the old edges
    to and from its ends included (they end at a new yaw)."""
    straight = edge is None
    edge = edge or (lambda a, b: edge_valid(valid, a, b, step))
    p = [path[0]]
    i = 0
    while i < len(path) - 1:
        j = len(path) - 1
        while j > i + 1 and not edge(path[i], path[j]):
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
        if np.linalg.norm(b - a) + max(1e-9, min_gain * s[-1]) >= t1 - t0:
            continue
        if valid(a) and valid(b) and edge(a, b) and (straight or (edge(p[i0], a) and edge(b, p[i1 + 1]))):
            p = np.concatenate([p[: i0 + 1], [a, b], p[i1 + 1 :]])
    return p


def _follow(
    valid, guide: np.ndarray, lo, hi, cfg: PlannerConfig, budget: Budget, seed: int, edge=None
) -> np.ndarray | None:
    """A valid path along ``guide`` (start first, goal last, both valid): its valid waypoints,
    joined by its own edges where those are valid and by a short OMPL search where not (a tight
    start to back out of, a corridor the guide misses by a centimetre); None when a search
    spends ``budget``."""
    ok = [True] + [bool(valid(p)) for p in guide[1:-1]] + [True]
    out, k = [guide[0]], 0
    while k < len(guide) - 1:
        if budget.exhausted():
            return None
        if ok[k + 1] and _edge_ok(valid, guide[k], guide[k + 1], cfg.resolution, budget, edge):
            out.append(guide[k + 1])
            k += 1
            continue
        j = next(j for j in range(k + 1, len(guide)) if ok[j])
        seg = _ompl(valid, lo, hi, guide[k], guide[j], cfg, budget, seed + k, edge)
        if seg is None:
            return None
        out.extend(seg[1:])
        k = j
    return np.asarray(out)


def _edge_ok(valid, a, b, step: float, budget: Budget, edge=None) -> bool:
    """The motion a -> b is valid (``edge``, else the straight line at ``step``) and ``budget``
    is not exhausted."""
    if edge is None:
        return edge_valid(valid, a, b, step, budget)
    return edge(a, b) and not budget.exhausted()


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
    edge: Callable[[np.ndarray, np.ndarray], bool] | None = None,
) -> StageResult:
    """A valid path start -> goal inside [lo, hi] (start and goal are valid), or none when the
    search spent ``budget``; ``plan_budget`` (the whole plan's) ends the shortcutting. Tried in
    turn: the straight edge, the guide ``propose()`` returns (waypoints, start first, goal last;
    None: no guide) followed with OMPL bridging its colliding stretches (within half the
    budget), an OMPL search from start to goal. Every search grows its box to hold its start and goal: a live
    start read from the float32 simulation can lie a hair past a joint limit (measured: the
    torso 2e-9 m above its upper limit), and OMPL gives up at once on a start out of bounds.
    ``edge(a, b)``: the validity of the motion between two states (the end state included) where
    it is not the straight line; the search, the guide and the shortcuts all use it."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    if _edge_ok(valid, start, goal, cfg.resolution, budget, edge):
        p = np.stack([start, goal])
        return StageResult(p, direct=True, raw_length=path_length(p), seconds=time.perf_counter() - t0)
    proposal = propose() if propose is not None else None
    if proposal is not None:
        proposal = np.asarray(proposal, dtype=np.float64).copy()
        proposal[0], proposal[-1] = start, goal
    raw = None
    if proposal is not None and len(proposal) >= 2:
        raw = _follow(valid, proposal, lo, hi, cfg, budget.share(0.5), seed, edge)
    proposed = raw is not None
    if raw is None:
        raw = _ompl(valid, lo, hi, start, goal, cfg, budget, seed, edge)
    t1 = time.perf_counter()
    if raw is None:
        return StageResult(None, "clock" if budget.out_of_time() else "checks", seconds=t1 - t0)
    rounds = cfg.shortcut_rounds
    p = (
        shortcut(valid, raw, cfg.resolution, rounds, rng, plan_budget, edge, cfg.shortcut_min_gain)
        if rounds > 0
        else raw
    )
    t2 = time.perf_counter()
    return StageResult(p, proposed=proposed, raw_length=path_length(raw), seconds=t2 - t0, simplify_s=t2 - t1)


def _ompl(valid, lo, hi, start, goal, cfg: PlannerConfig, budget: Budget, seed: int, edge=None) -> np.ndarray | None:
    """An OMPL path start -> goal in [lo, hi] within ``budget``, or None. ``edge(a, b)``: the
    motion check where it is not the straight line (OMPL's motion validator). With
    ``cfg.restart_work`` > 0 (off by default), a search without a solution after that many
    queries restarts with a fresh tree and another seed,
    each attempt twice as long as the one before, the last taking what is left (the time a
    seeded RRT-Connect takes to cross a narrow passage is heavy-tailed: one fridge Close's arm
    stage took 1.7 k to over 10 k queries over six seeds; restarts cut the tail, as Wedge and
    Branicky found for RRTs in 2008). An anytime planner that has a solution keeps its tree and
    improves it to the end of the budget. Its one tree grows from the end with less free space
    around it: a tree grows out of a pocket (a base pose tucked between a table and a wall)
    towards open space easily, and into one rarely, by goal-biased samples whose straight
    extension must happen to clear its mouth; path length and validity are the same either way."""
    if cfg.planner in ANYTIME and _free_share(valid, goal, lo, hi, seed) < _free_share(valid, start, lo, hi, seed):
        back = None if edge is None else (lambda a, b: edge(b, a))  # the tree's motions, run backwards
        path = _restarts(valid, lo, hi, goal, start, cfg, budget, seed, back)  # rooted in the tighter end
        return None if path is None else path[::-1].copy()
    return _restarts(valid, lo, hi, start, goal, cfg, budget, seed, edge)


FREE_SHARE_SAMPLES = 16
"""States sampled around each end of an anytime planner's stage to find the tighter one."""
FREE_SHARE_RADIUS = 0.15
"""Half-width (planning metric: m and rad per joint) of the box those states are drawn from."""


def _free_share(valid, x: np.ndarray, lo, hi, seed: int) -> float:
    """Share of valid states in a small box around ``x`` (seeded; clipped to [lo, hi])."""
    rng = np.random.default_rng(seed)
    xs = np.clip(x + rng.uniform(-FREE_SHARE_RADIUS, FREE_SHARE_RADIUS, (FREE_SHARE_SAMPLES, len(x))), lo, hi)
    return float(np.mean([bool(valid(q)) for q in xs]))


def _restarts(valid, lo, hi, start, goal, cfg: PlannerConfig, budget: Budget, seed: int, edge) -> np.ndarray | None:
    """``_ompl_attempt`` with restarts (see _ompl)."""
    if cfg.restart_work <= 0:
        return _ompl_attempt(valid, lo, hi, start, goal, cfg, budget, seed, None, edge)
    work, k = float(cfg.restart_work), 0
    while not budget.exhausted():
        before = budget.counter.work
        first_by = before + work
        last = first_by >= budget.limit
        out = _ompl_attempt(
            valid, lo, hi, start, goal, cfg, budget, seed + RESTART_SEED_STEP * k, None if last else first_by, edge
        )
        if out is not None or last or budget.counter.work == before:
            return out
        work, k = 2.0 * work, k + 1
    return None


RESTART_SEED_STEP = 7919
"""Seed offset between two restarts of one search (a prime: away from the per-stage and
per-retry seed offsets of 1)."""


def _ompl_attempt(
    valid, lo, hi, start, goal, cfg: PlannerConfig, budget: Budget, seed: int, first_by: float | None, edge=None
) -> np.ndarray | None:
    """One OMPL search within ``budget``; None also when it has no solution once the budget's
    work counter reaches ``first_by`` (None: no such limit). ``edge``: OMPL's motion validator
    (else its straight-line checks at ``cfg.resolution``)."""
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
    motions = None
    if edge is not None:
        motions = _MotionValidator(si, edge, D)
        si.setMotionValidator(motions)
    a, b = space.allocState(), space.allocState()
    a[0:D] = [float(v) for v in start]
    b[0:D] = [float(v) for v in goal]
    ss.setStartAndGoalStates(a, b)
    planner = _make_planner(cfg.planner, si)
    step = cfg.anytime_max_step if cfg.planner in ANYTIME and cfg.anytime_max_step > 0 else cfg.max_step
    if step > 0 and hasattr(planner, "setRange"):
        planner.setRange(float(step))
    ss.setPlanner(planner)
    straight = float(np.linalg.norm(goal - start))
    out = None
    try:
        if cfg.planner in ANYTIME:
            best, best_at = math.inf, 0.0  # best length so far, and the work when it last improved enough
            while not budget.exhausted():
                if first_by is not None and budget.counter.work >= first_by and not ss.haveExactSolutionPath():
                    break  # no first solution by ``first_by``: the caller restarts
                chunk, before = budget.chunk(CHUNK_WORK), budget.counter.work
                ss.solve(ob.PlannerTerminationCondition(chunk.exhausted))
                if budget.counter.work == before:  # the planner gave up without a check (nothing to search)
                    break
                if not ss.haveExactSolutionPath():
                    continue
                length = ss.getSolutionPath().length()
                if length <= cfg.cost_ratio * straight:
                    break
                if length < (1.0 - cfg.anytime_min_gain) * best:
                    best, best_at = length, budget.counter.work
                elif cfg.anytime_patience > 0 and budget.counter.work - best_at >= cfg.anytime_patience:
                    break  # converged: leave the rest to the next stage, the repair and the shortcutting
        else:
            cut = first_by if first_by is not None else math.inf
            ss.solve(ob.PlannerTerminationCondition(lambda: budget.exhausted() or budget.counter.work >= cut))
        if ss.haveExactSolutionPath():
            p = ss.getSolutionPath()
            out = np.array([p.getState(i)[0:D] for i in range(p.getStateCount())], dtype=np.float64)
            out[0], out[-1] = start, goal
    finally:
        del ss, planner, si, space, bounds, a, b, motions  # locals only: no nanobind leak warnings at exit
    return out


def _motion_validator_class():
    from ompl import base as ob

    class MotionValidator(ob.MotionValidator):
        """OMPL's motion checks by ``edge(a, b)`` (the end state included, as OMPL expects)."""

        def __init__(self, si, edge, dim: int) -> None:
            super().__init__(si)
            self.edge, self.dim = edge, dim

        def checkMotion(self, s1, s2, *last_valid) -> bool:  # noqa: N802 (OMPL's name)
            a, b = np.array(s1[0 : self.dim]), np.array(s2[0 : self.dim])
            return bool(self.edge(a, b))

    return MotionValidator


def _MotionValidator(si, edge, dim: int):  # noqa: N802 (a class, built on first use: OMPL is imported late)
    global _MV_CLASS
    if _MV_CLASS is None:
        _MV_CLASS = _motion_validator_class()
    return _MV_CLASS(si, edge, dim)


_MV_CLASS = None
