"""Build G_r densely and analytically: a canonical reachability table, inverted per target,
then every candidate pose confirmed by Drake.

Why it is fast: with the shoulder-pan joint at 0, the arm reaches a target at distance rho
from the pan axis, at height z, with the approach families of :mod:`mpahrl.ik.targets`.
Turning the pan joint by theta turns that solution rigidly about the (vertical) pan axis, so
for *any* base pose the question "can the arm reach the target" reduces to a lookup at
(rho, z) plus "is theta within the pan limits" (and, for handles, "is the approach azimuth
within the allowed range"). The table is solved once per target height by batched IK
(:mod:`mpahrl.ik.batched_ik`, 1 cm in rho, so the lookup is off by <= 5 mm). Each candidate
pose is then confirmed by Drake: the full 15-D configuration is set in the scene twin, the
grasped point (the TCP, or a point ahead of it for a family with a standoff) must be within
``tol_pos`` / ``tol_ang`` of the target and the robot collision-free (the fingers may touch
the target body, the palm graze it). Only confirmed poses enter G_r.

Before Drake, a sound batched test drops the (pose, solution) pairs whose arm certainly
collides (balls inside the link hulls vs an upper bound on the distance to the obstacles,
:class:`~mpahrl.region_goal.ball_test.BallTest`): most candidate pairs drive the arm through furniture, and without the test
they used up the Drake queries and the per-pose budget of ``max_solutions`` tries.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
import weakref
from dataclasses import asdict, dataclass, field

import numpy as np

from mpahrl import atomic_io
from mpahrl.artifact_cache import ArtifactKind
from mpahrl.ik import batched_ik
from mpahrl.ik.arm_kinematics import ArmChain
from mpahrl.ik.targets import ApproachFamily, GraspTarget
from mpahrl.region_goal.ball_test import BallTest, arm_spheres  # noqa: F401  (re-exported)
from mpahrl.region_goal.candidates import (
    PAN,
    ROLL,
    Candidates,
    enumerate_candidates,
    forget_candidates,
    grid_candidates,
)
from mpahrl.region_goal.free_proof import FreeProof, forget_trees
from mpahrl.region_goal.proof_kernels import proof_kernel
from mpahrl.region_goal.region import RegionGoal, RegionGrid
from mpahrl.region_goal.storage import StaleRegionMapError
from mpahrl.scene.footprint import BASE_INSCRIBED_RADIUS, BASE_SLICE_Z, base_blocked_runs  # noqa: F401  (re-exported)

HANDLE_BETAS = np.deg2rad([-60.0, -30.0, 0.0, 30.0, 60.0])
"""Approach azimuths (relative to the arm's pan direction) tabulated for handle families."""
BEARING_STEPS = np.deg2rad([8.0, 16.0, 24.0, 36.0, 50.0, 65.0])
"""Target bearings (about the pan axis, relative to the arm's pan direction) tabulated: the
arm can reach sideways (upper-arm roll + elbow), which matters near the pan limits and when
the straight-ahead solution collides."""


@dataclass(frozen=True)
class RegionBuildConfig:
    half_size: float = 2.0
    res: float = 0.05
    n_yaw: int = 36
    rho_step: float = 0.01
    rho_min: float = 0.05
    rho_max: float = 1.25
    n_seeds: int = 4
    bearing_branches: int = 1
    """IK branches (seeds solved straight ahead) continued sideways in the bearing offset, the
    ones solved first; each continued branch adds a solution slot per bearing step."""
    frontier_substeps: int = 3
    """Where the sideways continuation of a cell stops (solved at one bearing step, not at the
    next), that many bearings between the two are tried in turn; the farthest solved one is kept
    in a frontier slot of per-cell bearing. The widest sideways reach decides what lies beyond
    the pan limit. 0: no frontier slots."""
    inward_window: int = 3
    """rho cells: each bearing step's solutions are continued inwards, towards the body, this
    many cells per round (where straight ahead is out of reach, sideways is not). 0: off."""
    edge_slack: float = 0.005
    """m: a table cell no solution reaches exactly may take one that reaches this much short of
    (or beyond) its rho; with the lookup's <= rho_step / 2 and table_tol_pos it can still land
    within ``tol_pos``, which Drake confirms. 0: exact cells only."""
    fill_rounds: int = 3
    ik_iters: int = 80
    tol_pos: float = 0.01
    tol_ang: float = math.radians(5.0)
    max_solutions: int = 4
    finger_opening: float = 0.045
    approach_tilts_deg: tuple[float, ...] = (0.0, 4.0)
    """Top-down and side solutions are tabulated at each of these approach tilts (top-down:
    outwards > 0, inwards < 0; side: downwards > 0, upwards < 0); a tilt plus the table's
    ``table_tol_ang_deg`` stays inside ``tol_ang`` (5 deg). Near the edges of the workspace the
    tilt is what makes a grasp possible, and brute force finds those. (Inward / upward tilts
    were tried: they found no extra poses on the benchmark targets and, by spending the
    per-pose tries, lost some.)"""
    table_tol_ang_deg: float = 0.75
    table_tol_pos: float = 0.004
    """Largest TCP error of a table solution: with the rho lookup's <= rho_step / 2 it stays
    inside ``tol_pos``; solutions converge to 1 mm wherever the target is reachable, the slack
    matters only at the edge of the reach."""
    collision_prefilter: bool = True
    prefilter_res: float = 0.015
    prefilter_margin: float = 0.2
    """m: the prefilter's distance grid spans the target +- (rho_max + this) in x and y; arm balls
    outside it are not tested (no proof, so never a wrong one). The arm's balls stay within
    about rho_max + 0.2 of the target (pan axis offset, torso link); a wider grid costs
    distance-transform time (0.5: 1.5x the voxels) and proved nothing more on the bench targets."""
    seed: int = 0

    def grid(self, center) -> RegionGrid:
        return RegionGrid((float(center[0]), float(center[1])), self.half_size, self.res, self.n_yaw)


@dataclass
class _Table:
    """Canonical solutions: q[rho, beta, k] (8,) with pan = 0, ok[rho, beta, k]; beta: the handle
    approach azimuth (handles) or the approach tilt (top-down, side); delta[rho, beta, k]: the
    bearing offset each solution reaches (one per slot, except the frontier slots)."""

    family: ApproachFamily
    rho: np.ndarray
    q: np.ndarray  # (n_rho, n_beta, S, 8), S = seeds x bearing offsets
    ok: np.ndarray  # (n_rho, n_beta, S)
    beta: np.ndarray  # (n_beta,)
    delta: np.ndarray  # (n_rho, n_beta, S) bearing offset of each solution
    slots: dict = field(default_factory=dict, repr=False)
    """(beta index, slot) -> (canonical solutions with the closing roll, their link frames):
    the same for every target the table serves, so computed once."""


_TABLES: dict[tuple, _Table] = {}
"""Tables per (family, height, build parameters) in this process."""
_SOLVED: dict[str, tuple] = {}
"""Solved table arrays per solve key digest (families with the same mode and standoff share them)."""

TABLE_FORMAT = "mpahrl-table/2"
TABLES = ArtifactKind(
    "reachability table", "MPAHRL_TABLE_DIR", "region_tables", "mpahrl build-regions", StaleRegionMapError
)
"""The canonical tables on disk (``outputs/region_tables``), shared by every target, layout and
process: keyed by the robot model's hash, the family's mode and standoff, the height and the
build parameters the solve depends on."""


def forget_tables() -> None:
    """Drop this process's tables, candidates and cover trees (the disk cache stays): the next
    build reads or solves them."""
    _TABLES.clear()
    _SOLVED.clear()
    forget_candidates()
    forget_trees()


def _solve_key(family: ApproachFamily, z: float, cfg: RegionBuildConfig) -> dict:
    from mpahrl.region_goal.storage import robot_model_hash

    return {
        "format": TABLE_FORMAT,
        "robot_hash": robot_model_hash(),
        "mode": family.mode,
        "standoff": family.standoff,
        "z": round(z, 4),
        **{
            k: getattr(cfg, k)
            for k in (
                "rho_step",
                "rho_min",
                "rho_max",
                "n_seeds",
                "bearing_branches",
                "frontier_substeps",
                "inward_window",
                "edge_slack",
                "fill_rounds",
                "ik_iters",
                "seed",
                "table_tol_ang_deg",
                "table_tol_pos",
            )
        },
        "approach_tilts_deg": list(cfg.approach_tilts_deg),
    }


def _table_arrays(chain: ArmChain, family: ApproachFamily, z: float, cfg: RegionBuildConfig) -> tuple:
    """(rho, q, ok, beta, delta) of the table: from this process, else from disk, else solved
    and stored (a stale or damaged file is solved again)."""
    key = _solve_key(family, z, cfg)
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:20]
    if digest in _SOLVED:
        return _SOLVED[digest]
    path = TABLES.root() / f"{family.mode}_{digest}.npz"
    names = ("rho", "q", "ok", "beta", "delta")

    def load(p):
        with np.load(p, allow_pickle=False) as zf:
            TABLES.check(p, json.loads(str(zf["meta"])), key)
            return tuple(zf[n] for n in names)

    def solve():
        t = _solve_table(chain, family, z, cfg)
        return t.rho, t.q, t.ok, t.beta, t.delta

    def save(p, arrays):
        with atomic_io.atomic_path(p, suffix=".npz") as tmp:
            with open(tmp, "wb") as f:
                np.savez(f, meta=np.array(json.dumps(key, sort_keys=True)), **dict(zip(names, arrays)))

    _SOLVED[digest] = TABLES.load_or_build(path, load, solve, save)
    return _SOLVED[digest]


def build_table(chain: ArmChain, family: ApproachFamily, z: float, cfg: RegionBuildConfig) -> _Table:
    """The canonical reachability table of ``family`` at height ``z`` (base frame), memoised
    per process and cached on disk: targets at the same height (objects on one table) share it,
    and so do rim grasps of any closing azimuth (the roll is set per candidate)."""
    family = dataclasses.replace(family, closing_azimuth=0.0)
    key = (
        family,
        round(z, 4),
        cfg.rho_step,
        cfg.rho_min,
        cfg.rho_max,
        cfg.n_seeds,
        cfg.bearing_branches,
        cfg.frontier_substeps,
        cfg.inward_window,
        cfg.edge_slack,
        cfg.fill_rounds,
        cfg.ik_iters,
        cfg.seed,
        cfg.approach_tilts_deg,
        cfg.table_tol_ang_deg,
        cfg.table_tol_pos,
    )
    if key not in _TABLES:
        rho, q, ok, beta, delta = _table_arrays(chain, family, z, cfg)
        _TABLES[key] = _Table(family, rho, q, ok, beta, delta)
    return _TABLES[key]


def _solve_table(chain: ArmChain, family: ApproachFamily, z: float, cfg: RegionBuildConfig) -> _Table:
    """Cells (rho, beta): for handles beta is the approach azimuth relative to the arm's
    direction, for top-down and side grasps the approach tilt (``cfg.approach_tilts_deg``)."""
    rng = np.random.default_rng([cfg.seed, int(round(z * 1000))])
    rest = chain.spec.rest_qpos[chain.index_in_q]
    lo = np.where(np.isfinite(chain.lower), chain.lower, -math.pi)
    hi = np.where(np.isfinite(chain.upper), chain.upper, math.pi)
    seeds = np.stack([rest] + [rng.uniform(lo, hi) for _ in range(cfg.n_seeds - 1)])
    ipan, iroll = chain.names.index(PAN), chain.names.index(ROLL)
    seeds[:, ipan] = 0.0
    seeds[:, iroll] = 0.0
    free = np.ones(len(chain.names), dtype=bool)
    free[[ipan, iroll]] = False
    rho = np.arange(cfg.rho_min, cfg.rho_max + 1e-9, cfg.rho_step)
    if family.mode == "azimuth":
        betas = HANDLE_BETAS
    else:
        betas = np.radians(np.asarray(cfg.approach_tilts_deg, dtype=np.float64))
    sx, sy = chain.pan_axis_xy()
    nr, nb = len(rho), len(betas)
    mode = {"down": "dir", "horizontal": "horizontal", "azimuth": "dir"}[family.mode]

    def problems(delta, cells: np.ndarray, n_per_cell: int, shift: float = 0.0):
        """Targets at bearing ``delta`` (scalar or one per cell) for every (rho, beta) cell,
        ``shift`` (m) farther out than the cell's rho."""
        r, b = cells[:, 0], cells[:, 1]
        delta = np.broadcast_to(np.asarray(delta, dtype=np.float64), (len(cells),))
        P = np.zeros((len(cells), 3))
        P[:, 0] = sx + (rho[r] + shift) * np.cos(delta)
        P[:, 1] = sy + (rho[r] + shift) * np.sin(delta)
        P[:, 2] = z
        P = np.repeat(P, n_per_cell, axis=0)
        d, tb = np.repeat(delta, n_per_cell), np.repeat(betas[b], n_per_cell)
        if family.mode == "down":  # tilted by the cell's tilt: outwards (> 0) or inwards (< 0)
            return P, np.stack([np.sin(tb) * np.cos(d), np.sin(tb) * np.sin(d), -np.cos(tb)], axis=1), 0.0
        if family.mode == "horizontal":  # pointing down (> 0) or up (< 0) by the cell's tilt
            return P, None, -tb
        ang = tb + d
        return P, np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], axis=1), 0.0

    def solve(delta, cells, Q0, n_per_cell, shift=0.0):
        P, D, elevation = problems(delta, cells, n_per_cell, shift)
        return batched_ik.solve(
            chain,
            P,
            mode,
            Q0,
            D,
            free=free,
            iters=cfg.ik_iters,
            tol_pos=cfg.table_tol_pos,
            tol_ang=math.radians(cfg.table_tol_ang_deg),
            elevation=elevation,
            standoff=family.standoff,
        )

    cells = np.array([(r, b) for r in range(nr) for b in range(nb)])
    S0 = len(seeds)
    res = solve(0.0, cells, np.tile(seeds, (len(cells), 1)), S0)
    q0 = res.q.reshape(nr, nb, S0, -1)
    ok0 = res.ok.reshape(nr, nb, S0)
    # continuation in rho: failed cells restart from the nearest solved cell's solution
    for _ in range(cfg.fill_rounds):
        todo, seeds_f = _seeds_from_nearest_solved(q0, ok0)
        if todo is None:
            break
        rf = solve(0.0, todo, seeds_f, 1)
        if not rf.ok.any():
            break
        for (r, b), qq, k in zip(todo, rf.q, rf.ok):
            if k:
                q0[r, b, 0], ok0[r, b, 0] = qq, True
    # the edges of the reach: a cell still unsolved may take a solution that falls short of its
    # rho (or overshoots it) by ``edge_slack``, as Drake accepts the TCP within ``tol_pos``
    if cfg.edge_slack > 0:
        for shift in (-cfg.edge_slack, cfg.edge_slack):
            todo, seeds_f = _seeds_from_nearest_solved(q0, ok0)
            if todo is None:
                break
            rf = solve(0.0, todo, seeds_f, 1, shift)
            for (r, b), qq, k in zip(todo, rf.q, rf.ok):
                if k:
                    q0[r, b, 0], ok0[r, b, 0] = qq, True
    # continuation in the bearing offset: reach sideways, step by step from straight ahead
    # (both sides in one batch), for each of the first ``bearing_branches`` IK branches
    # (straight-ahead seeds in the order they solved a cell)
    nbr = max(1, min(cfg.bearing_branches, S0))
    order = np.argsort(~ok0, axis=2, kind="stable")[:, :, :nbr]  # solved seeds first
    branch_q = np.take_along_axis(q0, order[..., None], axis=2)  # (nr, nb, nbr, 8)
    branch_ok = np.take_along_axis(ok0, order, axis=2)
    prev_q = np.concatenate([branch_q, branch_q]).reshape(2 * nr * nb * nbr, -1)
    prev_ok = np.concatenate([branch_ok, branch_ok])  # (2 nr, nb, nbr)
    two = np.repeat(np.concatenate([cells, cells]), nbr, axis=0)
    plus, minus = [], []  # per bearing step: (q (nr, nb, nbr, 8), ok (nr, nb, nbr))
    for d in BEARING_STEPS:
        r = solve(np.repeat([d, -d], len(cells) * nbr), two, prev_q, 1)
        ok = r.ok.reshape(2 * nr, nb, nbr) & prev_ok
        q = r.q.reshape(2 * nr, nb, nbr, -1)
        if cfg.inward_window > 0:
            _fill_inwards(solve, cells, d, q, ok, cfg.inward_window)
        plus.append((q[:nr], ok[:nr]))
        minus.append((q[nr:], ok[nr:]))
        prev_q, prev_ok = q.reshape(-1, q.shape[-1]), ok
    slots_q = [q0] + [q for q, _ in plus] + [q for q, _ in minus]
    slots_ok = [ok0] + [ok for _, ok in plus] + [ok for _, ok in minus]
    slots_delta = [np.zeros(S0), np.repeat(BEARING_STEPS, nbr), -np.repeat(BEARING_STEPS, nbr)]
    shape = (nr, nb)
    slots_delta = [np.broadcast_to(d, (*shape, len(d))) for d in slots_delta]
    if cfg.frontier_substeps > 0:
        for sign, side in ((1.0, plus), (-1.0, minus)):
            fq, fok, fd = _frontier(solve, cells, nbr, side, sign, cfg.frontier_substeps, q0.shape[-1])
            slots_q.append(fq)
            slots_ok.append(fok)
            slots_delta.append(fd)
    return _Table(
        family,
        rho,
        np.concatenate(slots_q, axis=2),
        np.concatenate(slots_ok, axis=2),
        betas,
        np.concatenate(slots_delta, axis=2),
    )


def _seeds_from_nearest_solved(q0: np.ndarray, ok0: np.ndarray):
    """(unsolved (rho, beta) cells (k, 2), a seed for each: the first solution of the solved
    cell nearest in rho, of the same bearing where one is solved), or (None, None) when no
    cell or every cell is solved."""
    any_ok = ok0.any(axis=2)
    todo, solved = np.argwhere(~any_ok), np.argwhere(any_ok)
    if len(todo) == 0 or len(solved) == 0:
        return None, None
    seeds = []
    for r, b in todo:
        pool = solved[solved[:, 1] == b] if np.any(solved[:, 1] == b) else solved
        nr_i, nb_i = pool[np.argmin(np.abs(pool[:, 0] - r))]
        seeds.append(q0[nr_i, nb_i, np.argmax(ok0[nr_i, nb_i])])
    return todo, np.stack(seeds)


def _fill_inwards(solve, cells: np.ndarray, d: float, q: np.ndarray, ok: np.ndarray, window: int) -> None:
    """Continue one bearing step's solutions inwards in rho, in place: close to the body the
    straight-ahead solution (and so the sideways continuation) fails, while a sideways one
    with the elbow folded exists. Per side, tilt and branch, the ``window`` cells inside the
    innermost solved one start from its solution, until a round solves none. ``q`` / ``ok``:
    (2 nr, nb, nbr, nq) / (2 nr, nb, nbr), rows the +d cells, then the -d cells."""
    nr2, nb, nbr = ok.shape
    nr = nr2 // 2
    while True:
        todo, seed_rows, signs = [], [], []
        for side in range(2):
            blk = ok[side * nr : (side + 1) * nr]
            for b, k in zip(*np.nonzero(blk.any(axis=0))):
                r0 = int(np.argmax(blk[:, b, k]))
                for r in range(max(0, r0 - window), r0):
                    todo.append((side * nr + r, b, k))
                    seed_rows.append(side * nr + r0)
                    signs.append(1.0 - 2.0 * side)
        if not todo:
            return
        todo = np.array(todo)
        rows, b, k = todo.T
        seeds = q[np.array(seed_rows), b, k]
        res = solve(np.array(signs) * d, cells[(rows % nr) * nb + b], seeds, 1)
        if not res.ok.any():
            return
        rows, b, k = todo[res.ok].T
        q[rows, b, k], ok[rows, b, k] = res.q[res.ok], True


def _frontier(solve, cells: np.ndarray, nbr: int, side: list, sign: float, substeps: int, nq: int):
    """Frontier slots of one side: per cell and branch, the farthest bearing between the last
    solved step and the first failed one that the continuation from the last solved step still
    solves ((nr, nb, nbr, nq) solutions, ok, bearings; not ok where the continuation never
    started or never stopped)."""
    nr, nb = side[0][1].shape[:2]
    ok_steps = np.stack([ok for _, ok in side])  # (n_steps, nr, nb, nbr)
    n_ok = np.cumprod(ok_steps, axis=0).sum(axis=0)  # solved steps before the first failure
    q = np.zeros((nr, nb, nbr, nq))
    ok = np.zeros((nr, nb, nbr), dtype=bool)
    delta = np.zeros((nr, nb, nbr))
    todo = np.argwhere((n_ok >= 1) & (n_ok < len(side)))  # (m, 3): r, b, branch
    if len(todo) == 0:
        return q, ok, delta
    last = n_ok[tuple(todo.T)] - 1
    d0, d1 = BEARING_STEPS[last], BEARING_STEPS[last + 1]
    cur = np.stack([side[i][0][r, b, k] for i, (r, b, k) in zip(last, todo)])
    cell_rows = todo[:, 0] * nb + todo[:, 1]
    alive = np.ones(len(todo), dtype=bool)
    for j in range(1, substeps + 1):
        d = d0 + (d1 - d0) * j / (substeps + 1)
        idx = np.flatnonzero(alive)
        if idx.size == 0:
            break
        res = solve(sign * d[idx], cells[cell_rows[idx]], cur[idx], 1)
        good = idx[res.ok]
        cur[good] = res.q[res.ok]
        r, b, k = todo[good].T
        q[r, b, k], ok[r, b, k], delta[r, b, k] = cur[good], True, sign * d[good]
        alive[idx[~res.ok]] = False
    return q, ok, delta


UNSEEN, BLOCKED, MISSES, COLLIDES, COLLIDES_BASE, COLLIDES_ARM, FREE = -1, 0, 1, 2, 3, 4, 5
"""What the membership proof found for a candidate (``SolvedPoses.codes``): not examined;
proven colliding by the link balls (not a try); off the target (kinematics); colliding in
Drake (whether the base takes part unknown, known to, known not to); collision-free."""


@dataclass
class SolvedPoses:
    """Per-pose results of the membership proof over some poses."""

    mask: np.ndarray  # (n,) bool
    q: dict  # pose index -> confirmed 15-D configuration
    reachable: np.ndarray  # (n,) bool: some table solution reaches the target from a free base
    n_proven: int  # candidate configurations proven colliding (ball test)
    n_checked: int  # Drake collision queries
    grid: object = None  # the prefilter's ObstacleDistanceGrid (None: no prefilter)
    n_free: int = 0  # members proven collision-free without Drake (free proof)
    decided: np.ndarray = None
    """(n,) how many of each pose's first candidates (in :class:`Candidates` order) its result
    depends on: a change of the scene that none of them comes near leaves it."""
    codes: np.ndarray = None
    """(n_candidates,) int8 outcome of each candidate (UNSEEN ... FREE); only those of ranks
    below ``decided`` are kept as facts (the ball test runs ahead in windows)."""


@dataclass
class ProofTrace:
    """What a region map's membership depends on, for :func:`incremental.update_region`: per
    grid pose the ``decided`` count, per candidate of :func:`candidates.grid_candidates` the
    outcome code in the state the map was built or updated for."""

    decided: np.ndarray  # (n_poses,) int32
    codes: np.ndarray  # (n_candidates,) int8


def tables_for(chain: ArmChain, target: GraspTarget, cfg: RegionBuildConfig, base_height: float) -> list:
    z = float(target.position[2]) - base_height
    return [build_table(chain, f, z, cfg) for f in target.families]


def solve_poses(
    twin,
    target: GraspTarget,
    cfg: RegionBuildConfig,
    base_height: float,
    chain: ArmChain,
    poses: np.ndarray,
    grid=None,
    free_proof: bool | None = None,
    cands: Candidates | None = None,
    known: np.ndarray | None = None,
    ball_first: np.ndarray | None = None,
) -> SolvedPoses:
    """Membership of each base pose in ``poses`` in the twin's current state. Each pose's
    result depends on that pose alone, so any subset of a grid gives the full build's answer
    for those poses (what the incremental update relies on). ``grid``: the prefilter's
    distance grid of this state when the caller has it (else it is built). ``free_proof``:
    candidates the robot's cover spheres prove collision-free skip Drake's broad check
    (:mod:`mpahrl.region_goal.free_proof`; the same map); None: where its compiled walk is
    available (in numpy it costs more than the Drake queries it saves).
    ``cands``: :func:`enumerate_candidates` of ``poses`` when the caller has them; ``known``:
    outcome codes already known to hold in this state (UNSEEN: find out), ``ball_first``:
    known colliding candidates to put through the ball test first (it may now block them)."""
    spec = twin.spec
    if free_proof is None:
        free_proof = proof_kernel("proven_free") is not None
    # the base cannot stand where its inscribed disc meets an obstacle (exact, conservative)
    free_base = ~base_blocked_runs(poses[:, :2], twin.upright_box_slices(BASE_SLICE_Z + base_height))
    if cands is None:
        cands = enumerate_candidates(chain, tables_for(chain, target, cfg, base_height), target, poses)
    codes = np.full(len(cands.pose), UNSEEN, np.int8) if known is None else np.array(known, dtype=np.int8)
    # a blocked base decides its pose before any candidate: that outcome is the first one's
    decided = np.where(cands.count > 0, 1, 0).astype(np.int32)
    keep = free_base[cands.pose]
    reachable = np.zeros(len(poses), dtype=bool)
    reachable[cands.pose[keep]] = True
    balls = BallTest(twin, chain, target, cfg, base_height, grid) if cfg.collision_prefilter else None
    mask = np.zeros(len(poses), dtype=bool)
    q_members: dict[int, np.ndarray] = {}
    n_proven = n_checked = n_free = 0  # ball-test drops, Drake collision queries, free proofs
    if keep.any():
        kj = np.flatnonzero(keep)
        pose_idx, dpan_all, rank = cands.pose[kj], cands.dpan[kj], cands.rank[kj]
        qa_all = cands.arm_q(kj)
        cur = codes[kj]
        bf = np.zeros(len(kj), bool) if ball_first is None else np.asarray(ball_first, bool)[kj]
        row_all = None
        if balls is not None:
            first = np.zeros(len(cands.slots), dtype=np.int64)
            for k in np.unique(cands.slot[kj]):
                first[k] = balls.add_slot(cands.slots[k].qc, cands.slots[k].frames)
            row_all = first[cands.slot[kj]] + cands.cell[kj]
        settled = np.unique(pose_idx)
        decided[settled] = cands.count[settled]  # all, unless one decides earlier
        q_full = spec.rest_qpos.copy()
        proof = FreeProof(twin, chain, target, cfg.rho_max, cfg.finger_opening, base_height) if free_proof else None
        proven = np.zeros(len(kj), dtype=bool)
        tries = np.zeros(len(poses), dtype=np.int64)
        done = np.zeros(len(poses), dtype=bool)  # member found, or out of tries
        ix, iy, iyaw = (spec.index(j) for j in ("root_x_axis_joint", "root_y_axis_joint", "root_z_rotation_joint"))
        fingers = spec.indices(("l_gripper_finger_joint", "r_gripper_finger_joint"))
        base_group = twin.base_group_bodies()

        def set_robot(pi: int, j: int) -> np.ndarray:
            q = q_full.copy()
            q[[ix, iy, iyaw]] = poses[pi]
            q[chain.index_in_q] = qa_all[j]
            q[fingers] = cfg.finger_opening
            twin.set_robot_q(q, validate=False)
            return q

        base_free = np.zeros(len(poses), dtype=bool)  # the base proven clear of the scene
        base_known = np.full(len(poses), proof is None)

        def prove_bases(pis: np.ndarray) -> None:
            pis = pis[~base_known[pis]]
            if pis.size:
                base_free[pis], base_known[pis] = proof.base_clear(poses[pis]), True

        def base_collides(pi: int) -> bool:
            prove_bases(np.array([pi]))
            if base_free[pi]:
                return False
            return any(kind == "robot-scene" and a in base_group for kind, a, _, _ in twin.penetrations())

        # Each pose tries its candidates in order until one is confirmed or max_solutions have
        # failed in Drake (the ball test's drops do not count). The candidates go in windows of
        # rank 0, 1, 2-3, 4-7, ... so that the ball test sees only those of unsettled poses.
        lo, width, last = 0, 1, int(rank.max())
        with twin.allow_gripper_contact(target.ignore_bodies):
            while lo <= last:
                win = np.flatnonzero((rank >= lo) & (rank < lo + width))
                win = win[~done[pose_idx[win]]]
                lo, width = lo + width, 2 * width
                if win.size == 0:
                    continue
                if balls is not None:
                    t = win[(cur[win] == UNSEEN) | bf[win]]
                    if t.size:
                        hit = balls.blocked(row_all[t], dpan_all[t], poses[pose_idx[t]])
                        n_proven += int(hit.sum())
                        cur[t[hit]] = BLOCKED
                ev = win[cur[win] == UNSEEN]
                if ev.size:
                    p_W, R_W = chain.forward_world(qa_all[ev], poses[pose_idx[ev]], base_height)
                    cur[ev[~target.reached_many(p_W, R_W, cfg.tol_pos, cfg.tol_ang)]] = MISSES
                    if proof is not None:
                        ev = ev[cur[ev] == UNSEEN]
                        proven[ev] = proof.proven_free(poses[pose_idx[ev]], qa_all[ev])
                if proof is not None:  # a first try that collides asks whether the base does
                    ask = win[(cur[win] != BLOCKED) & (cur[win] != MISSES) & (cur[win] != FREE)]
                    prove_bases(np.unique(pose_idx[ask[tries[pose_idx[ask]] == 0]]))
                for j in win.tolist():
                    pi = int(pose_idx[j])
                    c = int(cur[j])
                    if done[pi] or c == BLOCKED:
                        continue
                    tries[pi] += 1
                    if tries[pi] >= cfg.max_solutions:
                        done[pi] = True  # this is its last try
                        decided[pi] = rank[j] + 1
                    if c == MISSES:
                        continue
                    if c == UNSEEN:  # reaches the target: Drake decides
                        q = set_robot(pi, j)
                        if proven[j]:  # the broad check would find nothing: only the palm's allowance is open
                            collides = twin.gripper_allowance_exceeded()
                            n_free += int(not collides)
                        else:
                            n_checked += 1
                            collides = twin.has_collisions()
                        c = cur[j] = COLLIDES if collides else FREE
                        if c == COLLIDES and tries[pi] == 1:
                            c = cur[j] = COLLIDES_BASE if base_collides(pi) else COLLIDES_ARM
                    elif c == FREE:
                        q = set_robot(pi, j)
                    elif c == COLLIDES and tries[pi] == 1:  # known to collide; the base's part matters now
                        set_robot(pi, j)
                        c = cur[j] = COLLIDES_BASE if base_collides(pi) else COLLIDES_ARM
                    if c == FREE:
                        mask[pi] = done[pi] = True
                        decided[pi] = rank[j] + 1
                        q_members[pi] = q
                    elif c == COLLIDES_BASE and tries[pi] == 1:
                        done[pi] = True  # the base itself collides: no arm solution can help
                        decided[pi] = rank[j] + 1
        codes[kj] = cur
    grid = balls.grid if balls is not None else None
    return SolvedPoses(mask, q_members, reachable, n_proven, n_checked, grid, n_free, decided, codes)


def target_record(target: GraspTarget) -> dict:
    """The target as a region map stores it (and an update compares it)."""
    return {
        "name": target.name,
        "kind": target.kind,
        "position": list(target.position),
        "families": [asdict(f) for f in target.families],
        "ignore_bodies": list(target.ignore_bodies),
    }


def build_region(
    twin,
    target: GraspTarget,
    cfg: RegionBuildConfig = RegionBuildConfig(),
    base_height: float = 0.0,
    chain: ArmChain | None = None,
    free_proof: bool | None = None,
) -> RegionGoal:
    """G_r of ``target`` in the twin's current state (articulations, held object);
    ``free_proof``: see :func:`solve_poses`."""
    t0 = time.perf_counter()
    chain = chain or ArmChain(twin.spec)
    spec = twin.spec
    grid = cfg.grid(target.position[:2])
    z = float(target.position[2]) - base_height
    tables = tables_for(chain, target, cfg, base_height)
    t_table = time.perf_counter() - t0
    cands = grid_candidates(chain, tables, target, cfg, base_height)
    res = solve_poses(twin, target, cfg, base_height, chain, grid.all_poses(), free_proof=free_proof, cands=cands)
    fingerprint = twin.scene_fingerprint()
    keep_prefilter_grid(twin, fingerprint, target, cfg, res.grid)
    members = np.flatnonzero(res.mask)
    q_arr = (
        np.stack([res.q[i] for i in members]).astype(np.float32) if len(members) else np.zeros((0, spec.nq), np.float32)
    )
    reason = ""
    if not len(members):
        if not res.reachable.any():
            reason = (
                f"target {target.name} at {np.round(target.p, 3).tolist()} is out of the arm's reach from every base "
                f"pose in the {2 * cfg.half_size:.0f} m window (no IK solution at height {z:.2f} m)"
            )
        else:
            reason = (
                f"target {target.name}: all {int(res.reachable.sum())} kinematically reachable base poses are in "
                f"collision ({res.n_proven} arm configurations proven colliding by the link balls, {res.n_checked} "
                "checked by Drake; target inside or behind an obstacle?)"
            )
    meta = {
        "seconds": {"table": t_table, "total": time.perf_counter() - t0},
        "n_candidates": int(res.reachable.sum()),
        "n_drake_checks": res.n_checked,
        "n_proven_colliding": res.n_proven,
        "n_proven_free": res.n_free,
        "config": asdict(cfg),
        "scene_fingerprint": fingerprint,
    }
    shape = (grid.n_xy, grid.n_xy, grid.n_yaw)
    return RegionGoal(
        grid,
        res.mask.reshape(shape),
        q_arr,
        target_record(target),
        reason,
        meta,
        trace=ProofTrace(res.decided, res.codes),
    )


PREFILTER_GRIDS_KEPT = 2
"""Prefilter distance grids kept per twin (~30 MB each at the default resolution) for
incremental updates of the maps built with them."""
_GRIDS: "weakref.WeakKeyDictionary[object, dict]" = weakref.WeakKeyDictionary()


def _grid_key(twin, fingerprint: str, target: GraspTarget, cfg: RegionBuildConfig) -> tuple:
    return (
        fingerprint,
        twin.attached[0] if twin.attached else None,
        tuple(np.round(target.position[:2], 6)),
        cfg.rho_max,
        cfg.prefilter_res,
        cfg.prefilter_margin,
        tuple(target.ignore_bodies),
    )


def keep_prefilter_grid(twin, fingerprint: str, target: GraspTarget, cfg: RegionBuildConfig, grid) -> None:
    if grid is None:
        return
    per = _GRIDS.setdefault(twin, {})
    per[_grid_key(twin, fingerprint, target, cfg)] = grid
    while len(per) > PREFILTER_GRIDS_KEPT:
        del per[next(iter(per))]


def prefilter_grid(twin, fingerprint: str, target: GraspTarget, cfg: RegionBuildConfig):
    """The prefilter grid a map of ``target`` was built with in the state ``fingerprint``
    (None when it is no longer kept)."""
    return _GRIDS.get(twin, {}).get(_grid_key(twin, fingerprint, target, cfg))
