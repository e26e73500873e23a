"""Base paths a differential drive can execute: turn in place, drive straight, turn.

The Fetch base takes a forward velocity (either sign) and a yaw rate, so it cannot slide
sideways; the base stage's straight edges in (x, y, yaw) generally ask for that. Every edge is
rewritten as a turn in place onto the edge's direction (or its reverse: the base may drive
backwards), a straight drive, and, at the end, a turn onto the goal yaw; the smallest turn that
is collision-free is taken. Yaw stays unwrapped and continuous.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from mpahrl.geometry import wrap_angle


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


def turn_drive_turn(
    path: np.ndarray,
    min_move: float = 1e-4,
    edge_ok: Callable[[np.ndarray, np.ndarray], bool] | None = None,
    repair: Callable[[np.ndarray, np.ndarray], list[np.ndarray] | None] | None = None,
) -> tuple[np.ndarray, bool]:
    """(n, 3) base path -> ((m, 3) path whose every edge is a pure rotation or a straight drive
    along the current heading, True when every new edge passes ``edge_ok``); same start and goal.

    For each edge the candidates are: drive forwards or backwards, reaching that heading by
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
