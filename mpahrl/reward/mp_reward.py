"""R_MP = R_IK + 0.5 * s_traj / L_path, with R_IK = 2 * (1 - tanh(2 * d_t)) (paper Sec. 4.3).

Definitions (batched over envs, planning joints: base x, y, yaw + torso + 7 arm; yaw
differences wrapped):

* the reference path zeta is resampled to waypoints w_0..w_K at most ``spacing`` apart, with
  arc lengths s_0 = 0 .. s_K = L_path;
* the **nearest waypoint** j_t is the waypoint closest to q_t among w_{k_{t-1}} ..
  w_{k_{t-1} + lookahead} (never behind the progress, never far ahead);
* **progress** k_t = max(k_{t-1}, j_t) when q_t is within ``tolerance`` of w_{j_t}, else
  k_{t-1}; ``s_traj = s_{k_t}``. k_t is a running maximum over waypoints actually reached, so
  moving back and forth cannot raise it: only reaching new waypoints does;
* the **target** q*_t = w_{min(j_t + 1, K)}, the waypoint just after the nearest one, and
  ``d_t = ||q_t - q*_t||``: on zeta d_t is one spacing (R_IK close to its maximum 2), any
  deviation from zeta increases it, and the target always lies ahead along zeta.

Readings of q*_t the paper leaves open (``MPRewardConfig.q_star``): "window" is the one
above; "time" is zeta at the time t of the episode, zeta(t), zeta timed at ``speed_fraction``
of the controller's joint speed limits (standing still falls behind the reference, so it
stops paying); "goal" is zeta's end (the IK goal configuration). The progress term is the
same in all three.

After the subtask's manipulation condition (the hand-off: grasped, released on the goal, the
fixture moved) success needs the arm back at rest, so a second segment, the way back to rest,
is tracked from then on (``return_path``): zeta's arm stage reversed at the base pose of the
hand-off, with s_traj / L_path continuing over both segments.

Episodes without a path (planning failed) get R_MP = 0 and are flagged by ``has_path``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from mpahrl.errors import ConfigurationError
from mpahrl.geometry import wrap_angle

_FAR = 1.0e6
"""Waypoint coordinate of envs without a path (see PathTracker)."""
_TWO_PI = 2.0 * math.pi
R_MP_MAX = 2.5
"""Upper bound of R_MP (R_IK <= 2, progress term <= 0.5): used to normalise rewards."""


Q_STAR = ("window", "time", "goal")
NORMALIZATIONS = ("inside", "added")
JOINT_STEP = np.array([0.05, 0.05, 0.157, 0.1] + [0.1] * 7)
"""Largest change per control step of each planning joint under ``pd_joint_delta_pos`` at 20 Hz:
base 1 m/s and 3.14 rad/s, torso and arm deltas of 0.1."""


@dataclass(frozen=True)
class MPRewardConfig:
    """How R_MP enters the reward.

    Defaults (q* "time", "added", w = 1) from ``bench/rmp_pilot.py --steps 30000`` (PPO on Pick,
    one seed, closest TCP-object approach of the deterministic policy): time/added 0.32 m,
    no R_MP 0.34, window/inside (the first reading) 0.44, time/inside 0.49, window/added 0.58.
    Under "inside" R_MP is 1-2 % of the reward and changes little; "added" with the window
    reading pays standing still on zeta (44 % of the reward) and its policy moved least; timed
    q* with "added" (25 %) got closest and is the one that moved along zeta at all."""

    enabled: bool = True
    """Add R_MP (False: the baseline without it)."""
    weight: float = 1.0
    """w in r = r_task + w * R_MP (see ``normalization``)."""
    normalization: str = "added"
    """"inside": (dense + w R_MP) / (N + w R_MP_MAX), so the normalised reward stays in [0, 1]
    and R_MP is at most w * 2.5 / (N + 2.5) of it (~5-8 %); "added": the paper's Alg. 1 read on
    MS-HAB's training reward, dense / N + w R_MP (R_MP is then ~70 % of the scale at w = 1)."""
    q_star: str = "time"
    """The reference configuration q*_t of R_IK: "time", "window" or "goal" (module docstring)."""
    speed_fraction: float = 0.5
    """"time": zeta is timed at this fraction of the joint speed limits (JOINT_STEP)."""
    return_to_rest: bool = True
    """After the hand-off track the way back to rest (False: keep rewarding zeta's end)."""
    spacing: float = 0.05
    tolerance: float = 0.15
    lookahead: int = 20

    def __post_init__(self) -> None:
        if self.q_star not in Q_STAR:
            raise ConfigurationError(f"q_star {self.q_star!r} is unknown; choose one of {', '.join(Q_STAR)}")
        if self.normalization not in NORMALIZATIONS:
            raise ConfigurationError(
                f"normalization {self.normalization!r} is unknown; choose one of {', '.join(NORMALIZATIONS)}"
            )
        if not (self.weight >= 0 and 0 < self.speed_fraction <= 1 and self.spacing > 0 and self.tolerance > 0):
            raise ConfigurationError("R_MP config: weight >= 0, 0 < speed_fraction <= 1, spacing > 0 and tolerance > 0")
        if not (isinstance(self.lookahead, int) and self.lookahead >= 1):
            raise ConfigurationError(f"lookahead must be a positive integer, got {self.lookahead!r}")


def return_path(zeta, base_q: np.ndarray):
    """The way back to rest after the hand-off: zeta's arm stage (the waypoints after its base
    reached the goal pose) reversed, with the base at ``base_q`` (x, y, yaw) throughout."""
    from mpahrl.planning.reference_path import ReferencePath

    w = zeta.waypoints
    b = zeta.planning_index[:3]
    still = np.all(np.abs(w[:, b] - w[-1, b]) <= 1e-9, axis=1)
    first = len(w) - 1
    while first > 0 and still[first - 1]:
        first -= 1
    arm = w[first:][::-1].copy()
    if len(arm) < 2:
        arm = np.repeat(w[-1:], 2, axis=0)
    arm[:, b] = base_q
    return ReferencePath(arm, zeta.planning_index)


def _timing(planning_q: np.ndarray, speed_fraction: float) -> np.ndarray:
    """(K,) control step at which each waypoint is due when zeta is timed at ``speed_fraction``
    of the joint speed limits."""
    d = np.abs(np.diff(planning_q, axis=0))
    d[:, 2] = np.abs(wrap_angle(d[:, 2]))
    dt = (d / (JOINT_STEP * speed_fraction)).max(axis=1)
    return np.concatenate([[0.0], np.cumsum(dt)])


class PathTracker:
    """Per-env reference paths and progress; ``step(q)`` returns R_MP for (N, 11) configurations.

    Buffers (set at reset, so that the per-step function is a handful of tensor ops: on the cpu
    backend their count, not their size, sets its cost): per env, zeta's waypoints padded with
    ``lookahead + 2`` copies of its end, then (when given) the way back to rest padded the same
    way, so that a window never needs clamping and never sees the other segment or the next
    env's rows; the yaw column stored shifted by +pi (the wrapped yaw difference is then one
    in-place remainder); 2 + 0.5 * s_k / L per waypoint (L over both segments; R_MP = that -
    2 tanh(2 d_t)); for q* = "time", the row due at each control step of each segment.
    Progress is a flat index into the N * K waypoint rows, so that each env's look-ahead window
    is one row of an overlapping, zero-copy ``unfold`` view, fetched by one ``index_select``. An
    env without a path gets waypoints at ``_FAR`` and the constant 2: its d_t is huge, tanh is 1,
    R_MP is 0 and progress never moves, with no per-step masking.

    On the cpu backend the window step runs fused in C (native_kernel.py), one call instead of
    the ops; ``native=False`` forces the torch ops (the reference, and the gpu path),
    ``native=True`` requires the kernel.
    """

    def __init__(
        self,
        num_envs: int,
        device,
        spacing: float = 0.05,
        tolerance: float = 0.15,
        lookahead: int = 20,
        native: bool | None = None,
        q_star: str = "window",
        speed_fraction: float = 0.5,
        time_steps: int = 1000,
    ) -> None:
        if q_star not in Q_STAR:
            raise ConfigurationError(f"q_star {q_star!r} is unknown; choose one of {', '.join(Q_STAR)}")
        self.n, self.device = num_envs, torch.device(device)
        self._native = None
        if native is not False and self.device.type == "cpu":
            from mpahrl.reward.native_kernel import mp_step_kernel

            self._native = mp_step_kernel()
        if native and self._native is None:
            from mpahrl.errors import EnvironmentSetupError

            raise EnvironmentSetupError(
                "PathTracker(native=True) needs the cpu backend and a C compiler (cc, or set CC) "
                "for the fused kernel; use native=None to fall back to torch ops"
            )
        self.spacing, self.tolerance, self.lookahead = spacing, tolerance, lookahead
        self.q_star, self.speed_fraction, self.time_steps = q_star, speed_fraction, int(time_steps)
        self._pad = lookahead + 2
        self.has_path = torch.zeros(num_envs, dtype=torch.bool, device=self.device)
        self.has_return = torch.zeros(num_envs, dtype=torch.bool, device=self.device)
        self.returning = torch.zeros(num_envs, dtype=torch.bool, device=self.device)
        """(N,) the env tracks the way back to rest (after its hand-off)."""
        self.steps = torch.zeros(num_envs, dtype=torch.long, device=self.device)
        """(N,) control steps since the current segment started."""
        self.return_base = torch.zeros((num_envs, 3), device=self.device)
        """(N, 3) the base pose of the hand-off (the way back to rest is tracked there)."""
        self._rows = torch.arange(num_envs, device=self.device)
        self._dist_rows = self._rows * (lookahead + 2) + 1  # flat index of w_{j+1} in the (N, W + 2) distances, minus j
        self._const = tuple(torch.tensor(v, device=self.device) for v in (_TWO_PI, math.pi, float(tolerance), 2.0))
        self._ret_start = torch.zeros(num_envs, dtype=torch.long, device=self.device)  # local row of the return segment
        self._ends = torch.zeros((num_envs, 2), dtype=torch.long, device=self.device)  # local row of each segment's end
        self._due = torch.zeros((num_envs, 2, self.time_steps), dtype=torch.long, device=self.device)
        self._k = 0
        self._resize(1 + self._pad)
        self._dense: dict[
            int, tuple
        ] = {}  # id(path) -> (path, waypoints, arc, due): once per path (paths repeat across resets)

    @classmethod
    def from_config(cls, num_envs: int, device, cfg: "MPRewardConfig", time_steps: int = 1000) -> "PathTracker":
        return cls(
            num_envs,
            device,
            cfg.spacing,
            cfg.tolerance,
            cfg.lookahead,
            q_star=cfg.q_star,
            speed_fraction=cfg.speed_fraction,
            time_steps=time_steps,
        )

    def _resize(self, k: int) -> None:
        """Give every env ``k`` waypoint rows (contents are reinstalled by set_paths)."""
        progress = self.progress if self._k else torch.zeros(self.n, dtype=torch.long, device=self.device)
        wp = torch.full((self.n, k, 11), _FAR, device=self.device)  # yaw column + pi
        arc = torch.zeros((self.n, k), device=self.device)
        pt = torch.full((self.n, k), 2.0, device=self.device)  # 2 + 0.5 * arc / length
        if self._k:  # growing: the padding repeats each env's last row
            k0 = self._k
            wp[:, :k0], wp[:, k0:] = self.waypoints, self.waypoints[:, -1:]
            arc[:, :k0], arc[:, k0:] = self.arc, self.arc[:, -1:]
            pt[:, :k0], pt[:, k0:] = self._progress_term, self._progress_term[:, -1:]
        self.waypoints, self.arc, self._progress_term, self._k = wp, arc, pt, k
        self._flat = progress + self._rows * k
        self._windows = wp.view(self.n * k, 11).unfold(0, self.lookahead + 2, 1)  # (N K - W - 1, 11, W + 2), a view
        self._wp_flat, self._pt_flat, self._arc_flat = wp.view(-1, 11), pt.view(-1), arc.view(-1)

    @property
    def progress(self) -> torch.Tensor:
        """(N,) index k_t of the furthest waypoint reached (local row)."""
        return self._flat - self._rows * self._k

    def _densified(self, p):
        cache = self._dense
        if id(p) not in cache:
            d = p.densify(self.spacing)
            w = torch.as_tensor(d.planning_q, dtype=torch.float32, device=self.device)
            a = torch.as_tensor(d.arc_length, dtype=torch.float32, device=self.device)
            t = _timing(d.planning_q, self.speed_fraction)
            due = np.searchsorted(t, np.arange(self.time_steps), side="left").clip(0, len(t) - 1)
            cache[id(p)] = (
                p,
                w,
                a,
                torch.as_tensor(due, dtype=torch.long, device=self.device),
            )  # p kept: its id stays unique
        return cache[id(p)][1:]

    def set_paths(self, env_idx: torch.Tensor, paths: list, returns: list | None = None) -> None:
        """Install one ReferencePath (or None: no path) per env in ``env_idx``, each with an
        optional way back to rest (``returns``, see ``return_path``) tracked after ``handoff``."""
        returns = returns if returns is not None else [None] * len(paths)
        segs = []
        for p, r in zip(paths, returns):
            segs.append(None if p is None else (self._densified(p), None if r is None else self._densified(r)))
        rows = [
            len(s[0][0]) + self._pad + (0 if s[1] is None else len(s[1][0]) + self._pad) for s in segs if s is not None
        ]
        k_max = max([self._k] + rows)
        if k_max > self._k:
            self._resize(k_max)
        for e, s in zip(env_idx.tolist(), segs):
            self._flat[e] = e * self._k
            self.steps[e], self.returning[e] = 0, False
            if s is None:
                self.has_path[e] = self.has_return[e] = False
                self.waypoints[e], self._progress_term[e], self.arc[e] = _FAR, 2.0, 0.0
                self._ends[e], self._ret_start[e], self._due[e] = 0, 0, 0
                continue
            (w, a, due), ret = s
            total = float(a[-1]) + (float(ret[1][-1]) if ret is not None else 0.0)
            K = len(w)
            self.waypoints[e, :K], self.waypoints[e, K:] = w, w[-1]
            self.arc[e, :K], self.arc[e, K:] = a, a[-1]
            self._ends[e, 0], self._due[e, 0] = K - 1, due
            self._ends[e, 1], self._due[e, 1] = K - 1, K - 1
            if ret is not None:
                w2, a2, due2 = ret
                r0, K2 = K + self._pad, len(w2)
                self.waypoints[e, r0 : r0 + K2], self.waypoints[e, r0 + K2 :] = w2, w2[-1]
                self.arc[e, r0 : r0 + K2], self.arc[e, r0 + K2 :] = a2 + a[-1], a2[-1] + a[-1]
                self._ret_start[e], self._ends[e, 1], self._due[e, 1] = r0, r0 + K2 - 1, due2 + r0
            self.waypoints[e, :, 2] += math.pi
            self._progress_term[e] = 2.0 + 0.5 * self.arc[e] / max(total, 1e-6)
            self.has_path[e], self.has_return[e] = True, ret is not None

    def handoff(self, mask: torch.Tensor, base_q: torch.Tensor) -> None:
        """Envs in ``mask`` (N,) that have a way back to rest and are not on it yet start
        tracking it, with its base set to ``base_q`` (N, 3), the base pose now."""
        sw = mask & self.has_return & ~self.returning
        if not bool(sw.any()):
            return
        e = torch.nonzero(sw).squeeze(1)
        self.return_base[e] = base_q[e].to(self.waypoints.dtype)
        self._put_return_base(e)
        self._flat[e] = self._ret_start[e] + e * self._k
        self.steps[e], self.returning[e] = 0, True

    def _put_return_base(self, e: torch.Tensor) -> None:
        """Write ``return_base`` of envs ``e`` into the base columns of their return segment."""
        local = torch.arange(self._k, device=self.device)
        seg2 = local[None] >= self._ret_start[e, None]  # (m, K)
        base = self.return_base[e].clone()
        base[:, 2] = base[:, 2] + math.pi
        w = self.waypoints[e]
        w[:, :, :3] = torch.where(seg2[..., None], base[:, None, :], w[:, :, :3])
        self.waypoints[e] = w

    def step(self, q: torch.Tensor) -> torch.Tensor:
        """Update progress with (N, 11) ``q`` and return R_MP (0 where there is no path)."""
        q = q.to(torch.float32)
        if self._native is not None:
            q = q.contiguous()
            r = torch.empty(self.n)
            self._native(
                self.waypoints.data_ptr(),
                self._pt_flat.data_ptr(),
                self._flat.data_ptr(),
                q.data_ptr(),
                r.data_ptr(),
                self.n,
                self._pad,
                self.tolerance,
            )
        else:
            r, self._flat = _mp_step(self._windows, self._pt_flat, self._flat, q, self._dist_rows, self._const)
        if self.q_star != "window":
            seg = self.returning.long()
            if self.q_star == "time":
                t = self.steps.clamp(max=self.time_steps - 1)
                row = self._due[self._rows, seg, t]
            else:
                row = self._ends[self._rows, seg]
            d = self._wp_flat.index_select(0, row + self._rows * self._k) - q
            d[:, 2] = d[:, 2].remainder(_TWO_PI) - math.pi
            r = self._pt_flat.index_select(0, self._flat) - 2.0 * torch.tanh(2.0 * torch.linalg.vector_norm(d, dim=1))
        self.steps += 1
        return r

    def due(self, ahead: int = 0) -> torch.Tensor:
        """(N, 11) the configuration that the timed reading of zeta (q* "time") names ``ahead``
        control steps after the current one, on the segment tracked (zeta, or the way back to
        rest after the hand-off); past a segment's end, its end. Rows of envs without a path
        are meaningless (see ``has_path``)."""
        t = (self.steps + int(ahead)).clamp(max=self.time_steps - 1)
        row = self._due[self._rows, self.returning.long(), t]
        w = self._wp_flat.index_select(0, row + self._rows * self._k)
        w[:, 2] -= math.pi  # (index_select copies)
        return w

    def s_traj(self) -> torch.Tensor:
        return self._arc_flat[self._flat]

    def state_dict(self) -> dict:
        """Progress, segment, clock and hand-off base of every env (the paths themselves are
        reinstalled by their owner before ``load_state_dict``)."""
        return {
            "progress": self.progress.clone(),
            "steps": self.steps.clone(),
            "returning": self.returning.clone(),
            "return_base": self.return_base.clone(),
        }

    def load_state_dict(self, d: dict) -> None:
        self._flat = d["progress"].to(self.device) + self._rows * self._k
        self.steps, self.returning = d["steps"].clone().to(self.device), d["returning"].clone().to(self.device)
        self.return_base = d["return_base"].clone().to(self.device)
        e = torch.nonzero(self.returning).squeeze(1)
        if len(e):
            self._put_return_base(e)

    def peek(self, q: torch.Tensor) -> torch.Tensor:
        """R_MP for ``q`` as if stepped now, without changing progress (for tests and plots)."""
        saved, steps = self._flat.clone(), self.steps.clone()
        try:
            return self.step(q)
        finally:
            self._flat, self.steps = saved, steps


def _mp_step(
    windows: torch.Tensor,
    progress_term: torch.Tensor,
    flat: torch.Tensor,
    q: torch.Tensor,
    dist_rows: torch.Tensor,
    const: tuple,
):
    """One batched R_MP step (see the module docstring); returns (R_MP, new flat progress).

    ``windows[f]`` holds the lookahead + 2 waypoints from flat waypoint index f: the nearest
    waypoint j is searched among the first lookahead + 1 (never behind the progress, so
    j >= k_{t-1}), and the entry after it is the target w_{j+1} (past the end, a padded copy of
    the goal). The yaw row is stored +pi, so ``remainder(w_yaw + pi - q_yaw, 2 pi) - pi`` is the
    wrapped yaw difference."""
    two_pi, pi, tol, two = const
    d = windows.index_select(0, flat).sub_(q.unsqueeze(-1))  # (N, 11, W + 2)
    d[:, 2].remainder_(two_pi).sub_(pi)
    dist = torch.linalg.vector_norm(d, dim=1)  # (N, W + 2)
    dmin, arg = dist[:, :-1].min(dim=1)
    flat = torch.where(dmin <= tol, flat + arg, flat)  # a running maximum: j >= progress
    d_t = dist.view(-1).index_select(0, arg + dist_rows)
    return progress_term.index_select(0, flat).sub_(d_t.mul_(two).tanh_(), alpha=2.0), flat
