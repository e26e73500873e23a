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

Episodes without a path (planning failed) get R_MP = 0 and are flagged by ``has_path``.
"""

from __future__ import annotations

import math

import torch

_FAR = 1.0e6
"""Waypoint coordinate of envs without a path (see PathTracker)."""
R_MP_MAX = 2.5
"""Upper bound of R_MP (R_IK <= 2, progress term <= 0.5): used to normalise rewards."""


class PathTracker:
    """Per-env reference paths and progress; ``step(q)`` returns R_MP for (N, 11) configurations.

    Buffers (set at reset, so that the per-step function is a dozen tensor ops): waypoints
    padded past each path's end with ``lookahead + 2`` copies of its last one (the window never
    needs clamping: a padded waypoint is the goal again), the yaw column stored shifted by +pi
    (the wrapped yaw difference is then one in-place remainder), and 2 + 0.5 * s_k / L_path per
    waypoint (so R_MP = that - 2 tanh(2 d_t) is one lookup and one fused op). An env without a
    path gets waypoints at ``_FAR`` and the constant 2: its d_t is huge, tanh is 1, R_MP is 0
    and progress never moves, with no per-step masking.
    """

    def __init__(self, num_envs: int, device, spacing: float = 0.05, tolerance: float = 0.15, lookahead: int = 20) -> None:
        self.n, self.device = num_envs, torch.device(device)
        self.spacing, self.tolerance, self.lookahead = spacing, tolerance, lookahead
        self._pad = lookahead + 2
        self.waypoints = torch.full((num_envs, 1 + self._pad, 11), _FAR, device=self.device)  # yaw column + pi
        self.arc = torch.zeros((num_envs, 1 + self._pad), device=self.device)
        self._progress_term = torch.full((num_envs, 1 + self._pad), 2.0, device=self.device)  # 2 + 0.5 * arc / length
        self.progress = torch.zeros(num_envs, dtype=torch.long, device=self.device)
        self.has_path = torch.zeros(num_envs, dtype=torch.bool, device=self.device)
        self._rows = torch.arange(num_envs, device=self.device)
        self._window = torch.arange(lookahead + 2, device=self.device)[None]  # + 1: the target after the window's last
        self._dense: dict[int, tuple] = {}  # id(path) -> (path, waypoints, arc): densified once per path (paths repeat across resets)

    def set_paths(self, env_idx: torch.Tensor, paths: list) -> None:
        """Install one ReferencePath (or None: no path) per env in ``env_idx``."""
        cache = self._dense
        dense = []
        for p in paths:
            if p is not None and id(p) not in cache:
                d = p.densify(self.spacing)
                w = torch.as_tensor(d.planning_q, dtype=torch.float32, device=self.device)
                a = torch.as_tensor(d.arc_length, dtype=torch.float32, device=self.device)
                cache[id(p)] = (p, w, a)  # the path is kept so that its id stays unique
            dense.append(None if p is None else cache[id(p)][1:])
        k_max = max([self.waypoints.shape[1]] + [len(d[0]) + self._pad for d in dense if d is not None])
        if k_max > self.waypoints.shape[1]:  # grow the padded buffers
            pad = k_max - self.waypoints.shape[1]
            self.waypoints = torch.cat([self.waypoints, self.waypoints[:, -1:].repeat(1, pad, 1)], dim=1)
            self.arc = torch.cat([self.arc, self.arc[:, -1:].repeat(1, pad)], dim=1)
            self._progress_term = torch.cat([self._progress_term, self._progress_term[:, -1:].repeat(1, pad)], dim=1)
        for e, d in zip(env_idx.tolist(), dense):
            self.progress[e] = 0
            if d is None:
                self.has_path[e] = False
                self.waypoints[e], self._progress_term[e] = _FAR, 2.0
                continue
            w, a = d
            K = len(w)
            self.waypoints[e, :K], self.waypoints[e, K:] = w, w[-1]
            self.waypoints[e, :, 2] += math.pi
            self.arc[e, :K], self.arc[e, K:] = a, a[-1]
            self._progress_term[e] = 2.0 + 0.5 * self.arc[e] / max(float(a[-1]), 1e-6)
            self.has_path[e] = True

    def step(self, q: torch.Tensor) -> torch.Tensor:
        """Update progress with (N, 11) ``q`` and return R_MP (0 where there is no path)."""
        r, self.progress = _mp_step(self.waypoints, self._progress_term, self.progress, q.to(self.waypoints.dtype),
                                    self._window, float(self.tolerance))
        return r

    def s_traj(self) -> torch.Tensor:
        return self.arc[self._rows, self.progress]

    def peek(self, q: torch.Tensor) -> torch.Tensor:
        """R_MP for ``q`` as if stepped now, without changing progress (for tests and plots)."""
        saved = self.progress.clone()
        try:
            return self.step(q)
        finally:
            self.progress = saved


_TWO_PI = 2.0 * math.pi


def _mp_step(wp: torch.Tensor, progress_term: torch.Tensor, progress: torch.Tensor, q: torch.Tensor,
             window: torch.Tensor, tol: float):
    """One batched R_MP step (see the module docstring); returns (R_MP, new progress).

    ``window`` holds lookahead + 2 offsets: the nearest waypoint j is searched among the first
    lookahead + 1 (never behind the progress, so j >= k_{t-1}), and the entry after it is the
    target w_{j+1} (past the end, a padded copy of the goal). ``wp``'s yaw column is stored
    +pi, so ``remainder(w_yaw + pi - q_yaw, 2 pi) - pi`` is the wrapped yaw difference."""
    idx = progress[:, None] + window  # (N, W + 2)
    d = torch.gather(wp, 1, idx.unsqueeze(-1).expand(-1, -1, wp.shape[-1])).sub_(q[:, None])
    d[..., 2].remainder_(_TWO_PI).sub_(math.pi)
    dist = torch.linalg.vector_norm(d, dim=-1)
    dmin, arg = dist[:, :-1].min(dim=1, keepdim=True)
    progress = torch.where(dmin <= tol, idx.gather(1, arg), progress[:, None])  # a running maximum: j >= progress
    r = torch.add(progress_term.gather(1, progress), torch.tanh(dist.gather(1, arg + 1).mul_(2.0)), alpha=-2.0)
    return r.squeeze(1), progress.squeeze(1)
