"""Base paths a differential drive can execute: turn in place, drive straight, turn.

The Fetch base takes a forward velocity (either sign) and a yaw rate, so it cannot slide
sideways; the base stage's straight edges in (x, y, yaw) generally ask for that. Every edge is
rewritten as a turn in place onto the edge's direction (or its reverse: the base may drive
backwards), a straight drive, and, at the end, a turn onto the goal yaw; of these choices, over
the whole path, the collision-free one that turns least in all is taken (turning is the slow
part of a short base move). Yaw stays unwrapped and continuous.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable

import numpy as np
from mpahrl.geometry import wrap_angle
from mpahrl.robot.fetch_spec import BASE_SPEED_LIMITS

MERGE_DIST = 0.05
"""m: a waypoint this near the straight drive past it may be dropped (the drive is checked)."""
METRES_PER_RAD = BASE_SPEED_LIMITS[0] / BASE_SPEED_LIMITS[1]
"""Driving this far takes as long as turning one radian at the base's speed limits."""


def _near(angle: float, ref: float) -> float:
    """``angle`` moved by whole turns to within pi of ``ref``."""
    return ref + wrap_angle(angle - ref)


def _turns(cur: float, target: float) -> list[float]:
    """Yaws equivalent to ``target`` reached from ``cur`` turning either way, smaller turn first."""
    near = _near(target, cur)
    other = near - math.copysign(2 * math.pi, near - cur) if abs(near - cur) > 1e-9 else near
    return [near, other] if other != near else [near]


def steer(
    a: np.ndarray,
    b: np.ndarray,
    edge_ok: Callable[[np.ndarray, np.ndarray], bool] | None = None,
    min_move: float = 1e-4,
) -> list[np.ndarray] | None:
    """The differential drive's motion from base state ``a`` to ``b`` (x, y, unwrapped yaw): the
    states after ``a`` of a turn in place onto the line to b (or its reverse: the base may drive
    backwards), the straight drive, and a turn onto b's yaw; the first of these options, smallest
    turns first, whose every edge passes ``edge_ok`` (an edge's check, its end state included),
    None where none does. Without ``edge_ok``: the smallest turns. The end yaw is b's up to whole
    turns (a turn the long way round, where the short way hits something)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    d = b[:2] - a[:2]
    if float(np.hypot(*d)) <= min_move:
        options = [[np.array([b[0], b[1], y])] for y in _turns(a[2], float(b[2]))]
    else:
        heading = math.atan2(d[1], d[0])
        hs = sorted(_turns(a[2], heading) + _turns(a[2], heading + math.pi), key=lambda h: abs(h - a[2]))
        options = []
        for h in hs:
            pre = [np.array([a[0], a[1], h])] if abs(h - a[2]) > 1e-9 else []
            drive = np.array([b[0], b[1], h])
            for y in _turns(h, float(b[2])):
                options.append(pre + [drive] + ([np.array([b[0], b[1], y])] if abs(y - h) > 1e-9 else []))
    if edge_ok is None:
        return options[0]
    seen: dict = {}

    def ok(p: np.ndarray, q: np.ndarray) -> bool:  # options share their first turn and drive
        key = (tuple(p), tuple(q))
        if key not in seen:
            seen[key] = bool(edge_ok(p, q))
        return seen[key]

    for seq in options:
        pts = [a] + seq
        if all(ok(p, q) for p, q in zip(pts[:-1], pts[1:])):
            return seq
    return None


def _motion_key(p: np.ndarray, q: np.ndarray) -> tuple:
    """The same motion whatever whole turns its yaws carry (its check does not depend on them)."""
    return _float_motion_key(p.tolist(), q.tolist())  # Python floats: round() on numpy scalars is ~10x slower


def _float_motion_key(p: list, q: list) -> tuple:
    """:func:`_motion_key` of two (x, y, yaw) float sequences (equal floats, equal key)."""
    x, y, yaw = p
    return (
        round(x, 9),
        round(y, 9),
        round(wrap_angle(yaw), 9),
        round(q[0] - x, 9),
        round(q[1] - y, 9),
        round(q[2] - yaw, 9),
    )


def _off_segment(pts: list[np.ndarray], i: int, j: int) -> float:
    """Largest distance of the waypoints strictly between i and j from the segment i -> j."""
    if j <= i + 1:
        return 0.0
    a, d = pts[i], pts[j] - pts[i]
    rel = np.asarray(pts[i + 1 : j]) - a
    L2 = float(d @ d)
    t = np.clip(rel @ d / L2, 0.0, 1.0) if L2 > 0 else np.zeros(len(rel))
    return float(np.linalg.norm(rel - t[:, None] * d, axis=1).max())


def _memoized(edge_ok: Callable[[np.ndarray, np.ndarray], bool]) -> Callable[[np.ndarray, np.ndarray], bool]:
    seen: dict = {}

    def ok(a: np.ndarray, b: np.ndarray) -> bool:
        k = _motion_key(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))
        if k not in seen:
            seen[k] = bool(edge_ok(a, b))
        return seen[k]

    return ok


def fewest_turns(
    path: np.ndarray,
    edge_ok: Callable[[np.ndarray, np.ndarray], bool] | None = None,
    min_move: float = 1e-4,
    max_rejections: int = 32,
    merge_dist: float = MERGE_DIST,
    metres_per_rad: float = METRES_PER_RAD,
) -> list[np.ndarray] | None:
    """The states after ``path[0]`` of the fastest turn-drive-turn rewrite of ``path``: over
    every choice of driving each edge forwards or backwards, of turning either way round and of
    dropping waypoints that lie within ``merge_dist`` of the straight drive past them, the one
    of least cost (radians turned plus metres driven over ``metres_per_rad``) whose every turn
    and drive passes ``edge_ok``; None when none is found before ``max_rejections`` candidate
    motions failed their check.

    A search in (x, y, yaw) leaves short edges in every direction (a mostly-turning edge moves
    the base by millimetres), and rewriting each as its own turn, drive and turn makes the base
    spin on the spot (measured: a fridge Close, 5 rad of turning for a 0.95 m move). Lazy
    shortest path (nodes: a waypoint reached at an unwrapped yaw): the cheapest sequence is found
    ignoring collisions, its motions checked in order, the first that fails is removed and the
    search repeated, so a free optimum costs one check per motion."""
    path = np.asarray(path, dtype=np.float64)
    pts = [path[0, :2]]
    for p in path[1:]:
        if float(np.hypot(*(p[:2] - pts[-1]))) > min_move:
            pts.append(p[:2])
    if len(pts) > 1:
        pts[-1] = path[-1, :2]
    n, goal_yaw = len(pts), float(path[-1, 2])
    pts_f = [tuple(p.tolist()) for p in pts]
    skips = {i: [j for j in range(i + 1, n) if j == i + 1 or _off_segment(pts, i, j) <= merge_dist] for i in range(n)}
    check = _memoized(edge_ok) if edge_ok is not None else None
    key_id: dict = {}  # motion key -> small int: the searches test ints, not tuples of floats
    bad: set = set()  # ids of the motions that failed their check

    def moves(i: int, y: float) -> list[tuple[float, int, list[np.ndarray]]]:
        """(cost, next waypoint, states) of the moves out of waypoint i at yaw y (from the last:
        the turn onto the goal yaw, to the end node n)."""
        x = pts[i]
        if i == n - 1:
            end = [(abs(g - y), n, [np.array([path[-1, 0], path[-1, 1], g])]) for g in _turns(y, goal_yaw)]
            return [(0.0, n, [])] if n > 1 and end[0][0] <= 1e-9 else end  # already on the goal yaw
        out = []
        for j in skips[i]:
            d = pts[j] - x
            heading, dist = math.atan2(d[1], d[0]), float(np.hypot(*d))
            for back, base in ((0, heading), (1, heading + math.pi)):
                for h in _turns(y, base):
                    seq = ([np.array([x[0], x[1], h])] if abs(h - y) > 1e-9 else []) + [np.array([*pts[j], h])]
                    out.append((abs(h - y) + dist / metres_per_rad + 1e-6 * back, j, seq))  # forwards on a tie
        return out

    expanded: dict = {}  # node -> its out-moves [cost, next node, yaw there, states, motion keys]

    def out_of(node: tuple, y: float) -> list[list]:
        """A node's moves, built once for every search (only ``bad`` changes between them)."""
        if node not in expanded:
            rows = []
            for cost, j, seq in moves(node[0], y):
                y2 = float(seq[-1][2]) if seq else y
                rows.append([cost, (j, round(y2, 9)), y2, seq, None])
            expanded[node] = rows
        return expanded[node]

    def motion_ids(row: list, node: tuple, y: float) -> frozenset:
        """The ids of a move's motions (made on first need, kept in the row)."""
        x0, y0 = pts_f[node[0]]
        states = [(x0, y0, y)] + [s.tolist() for s in row[3]]
        row[4] = frozenset(
            key_id.setdefault(_float_motion_key(a, b), len(key_id)) for a, b in zip(states[:-1], states[1:])
        )
        return row[4]

    # A*: the drive still to come is at least the straight line to the last waypoint (every
    # move costs at least its drive), a consistent lower bound, so the first goal popped is
    # the cheapest, as without it, after fewer expansions
    last = pts[-1]
    togo = [float(np.hypot(*(last - p))) / metres_per_rad for p in pts] + [0.0]

    def cheapest() -> list[list[np.ndarray]] | None:
        heap, done, tie = [(togo[0], 0, 0.0, (0, round(float(path[0, 2]), 9)), float(path[0, 2]), None)], {}, 0
        while heap:
            _, _, c, node, y, parent = heapq.heappop(heap)
            if node in done:
                continue
            done[node] = parent
            if node[0] == n:  # past the turn onto the goal yaw
                chain = []
                while done[node] is not None:
                    node, seq = done[node]
                    chain.append(seq)
                return chain[::-1]
            for row in out_of(node, y):
                cost, nxt, y2, seq, ids = row
                if nxt in done:
                    continue
                if bad and not bad.isdisjoint(ids if ids is not None else motion_ids(row, node, y)):
                    continue  # one of the move's motions failed its check
                tie += 1
                heapq.heappush(heap, (c + cost + togo[nxt[0]], tie, c + cost, nxt, y2, (node, seq)))
        return None

    for _ in range(max_rejections + 1):
        chain = cheapest()
        if chain is None:
            return None
        states = [path[0]] + [s for seq in chain for s in seq]
        failed = None
        if check is not None:
            failed = next((_motion_key(a, b) for a, b in zip(states[:-1], states[1:]) if not check(a, b)), None)
        if failed is None:
            return states[1:]
        bad.add(key_id.setdefault(failed, len(key_id)))
    return None


def turn_drive_turn(
    path: np.ndarray,
    min_move: float = 1e-4,
    edge_ok: Callable[[np.ndarray, np.ndarray], bool] | None = None,
    repair: Callable[[np.ndarray, np.ndarray], list[np.ndarray] | None] | None = None,
) -> tuple[np.ndarray, bool]:
    """(n, 3) base path -> ((m, 3) path whose every edge is a pure rotation or a straight drive
    along the current heading, True when every new edge passes ``edge_ok``); same start and goal.

    The rewrite that turns least in total (:func:`fewest_turns`) is taken where one passes;
    else, edge by edge: the candidates are: drive forwards or backwards, reaching that heading by
    turning either way, smallest turn first. With ``edge_ok`` (a collision check of one edge
    and its end state: the corners are new states, which the search never checked),
    the first candidate whose turn and drive both pass is taken: near furniture the smallest
    turn can sweep the arm into it where the other way round, or driving the other way, does
    not. The last edge and the turn onto the goal yaw are chosen together (:func:`steer`): the
    smallest first turn can leave a long last turn that sweeps the arm into what pockets the
    goal. Where no candidate passes, ``repair(state, b)`` (if given) may return the states of a
    collision-free differential motion from the current state to the edge's end ``b`` (yaw
    included); else the smallest turn is taken and False returned."""
    path = np.asarray(path, dtype=np.float64)
    if edge_ok is not None:  # one check per motion, whichever search asks
        edge_ok = _memoized(edge_ok)
    best = fewest_turns(path, edge_ok, min_move)
    if best is not None:
        res = np.asarray([path[0]] + best)
        res[-1, 2] = path[-1, 2] + round((res[-1, 2] - path[-1, 2]) / (2 * math.pi)) * 2 * math.pi
        return res, True
    out = [path[0].copy()]
    ok = True

    def first_valid(options: list[list[np.ndarray]], end: np.ndarray) -> list[np.ndarray]:
        nonlocal ok
        if edge_ok is not None:
            for seq in options:
                pts = [out[-1]] + seq
                if all(edge_ok(p, q) for p, q in zip(pts[:-1], pts[1:])):
                    return seq
            fixed = repair(out[-1], end) if repair is not None else None
            if fixed is not None:
                return fixed
            ok = False
        return options[0]

    for i, b in enumerate(path[1:], start=1):
        cur = out[-1]
        if i == len(path) - 1 and edge_ok is not None:
            # the last edge with the turn onto the goal yaw, chosen together: the smallest first
            # turn may leave a long last turn that sweeps the arm into what pockets the goal
            seq = steer(cur, b, edge_ok, min_move)
            if seq is None and repair is not None:
                seq = repair(cur, b)
            if seq is not None:
                out += seq
                break
        d = b[:2] - cur[:2]
        if float(np.hypot(*d)) > min_move:
            heading = math.atan2(d[1], d[0])
            hs = sorted(_turns(cur[2], heading) + _turns(cur[2], heading + math.pi), key=lambda h: abs(h - cur[2]))
            options = [
                ([np.array([cur[0], cur[1], h])] if abs(h - cur[2]) > 1e-9 else []) + [np.array([b[0], b[1], h])]
                for h in hs
            ]
            out += first_valid(options, b)
    last = out[-1]
    goal_turns = [np.array([last[0], last[1], h]) for h in _turns(last[2], float(path[-1, 2]))]
    if abs(goal_turns[0][2] - last[2]) > 1e-9:
        out += first_valid([[g] for g in goal_turns], path[-1])
    res = np.asarray(out)
    res[-1, 2] = path[-1, 2] + round((res[-1, 2] - path[-1, 2]) / (2 * math.pi)) * 2 * math.pi  # the goal yaw exactly
    return res, ok


def split_long_turns(path: np.ndarray, yaw_col: int = 2, max_turn: float = math.pi / 2) -> np.ndarray:
    """``path`` with every edge whose yaw changes by more than ``max_turn`` cut into equal
    pieces along the same straight line. The planner checks an edge by moving linearly in yaw
    (and turn_drive_turn turns the long way round where the short way hits something), while
    verification, R_MP's time-indexed zeta(t) and the expert interpolate along the short way:
    with every yaw step under pi both readings are the same motion."""
    path = np.asarray(path, dtype=np.float64)
    out = [path[0]]
    for a, b in zip(path[:-1], path[1:]):
        n = max(1, math.ceil(abs(float(b[yaw_col] - a[yaw_col])) / max_turn - 1e-12))
        for k in range(1, n + 1):
            out.append(a + (b - a) * (k / n))
    return np.asarray(out)


def is_differential(path: np.ndarray, tol: float = 1e-6) -> bool:
    """True when every edge of (n, 3) ``path`` is a pure rotation or a drive along its heading."""
    for a, b in zip(path[:-1], path[1:]):
        d = b[:2] - a[:2]
        moved = float(np.hypot(*d)) > tol
        turned = abs(b[2] - a[2]) > tol
        if moved and turned:
            return False
        if moved and abs(math.sin(math.atan2(d[1], d[0]) - a[2])) > 1e-6:
            return False
    return True
