"""R_MP = R_IK + 0.5 * s_traj / L_path, with R_IK = 2 * (1 - tanh(2 * d_t)) (paper Sec. 4.3).

Definitions (batched over envs, planning joints: base x, y, yaw + torso + 7 arm; yaw
differences wrapped):

* the reference path zeta is resampled to waypoints w_0..w_K at most ``spacing`` apart, with
  arc lengths s_0 = 0 .. s_K = L_path;
* **progress** k_t is the index of the furthest waypoint the robot has come within
  ``tolerance`` of, searched only up to ``lookahead`` waypoints ahead of k_{t-1}; it never
  decreases. ``s_traj = s_{k_t}``. Because k_t is a running maximum over waypoints actually
  reached in order, moving back and forth cannot raise it: only reaching new waypoints does;
* the **target** q*_t = w_{min(k_t + 1, K)}, the next waypoint not yet reached, and
  ``d_t = ||q_t - q*_t||``. On zeta, d_t is at most one spacing; any deviation from zeta
  increases it.

Episodes without a path (planning failed) get R_MP = 0 and are flagged by ``has_path``.
"""

from __future__ import annotations

import math

import torch

R_MP_MAX = 2.5
"""Upper bound of R_MP (R_IK <= 2, progress term <= 0.5): used to normalise rewards."""


def _wrapped_diff(a: torch.Tensor, b: torch.Tensor, yaw_col: int = 2) -> torch.Tensor:
    d = a - b
    y = d[..., yaw_col]
    d = d.clone()
    d[..., yaw_col] = torch.remainder(y + math.pi, 2 * math.pi) - math.pi
    return d


class PathTracker:
    """Per-env reference paths and progress; ``step(q)`` returns R_MP for (N, 11) configurations."""

    def __init__(self, num_envs: int, device, spacing: float = 0.05, tolerance: float = 0.15, lookahead: int = 20) -> None:
        self.n, self.device = num_envs, torch.device(device)
        self.spacing, self.tolerance, self.lookahead = spacing, tolerance, lookahead
        self.waypoints = torch.zeros((num_envs, 2, 11), device=self.device)
        self.arc = torch.zeros((num_envs, 2), device=self.device)
        self.last = torch.zeros(num_envs, dtype=torch.long, device=self.device)  # K per env
        self.length = torch.ones(num_envs, device=self.device)
        self.progress = torch.zeros(num_envs, dtype=torch.long, device=self.device)
        self.has_path = torch.zeros(num_envs, dtype=torch.bool, device=self.device)

    def set_paths(self, env_idx: torch.Tensor, paths: list) -> None:
        """Install one ReferencePath (or None: no path) per env in ``env_idx``."""
        dense = [None if p is None else p.densify(self.spacing) for p in paths]
        k_max = max([self.waypoints.shape[1]] + [len(d.waypoints) for d in dense if d is not None])
        if k_max > self.waypoints.shape[1]:  # grow the padded buffers
            pad = k_max - self.waypoints.shape[1]
            self.waypoints = torch.cat([self.waypoints, self.waypoints[:, -1:].repeat(1, pad, 1)], dim=1)
            self.arc = torch.cat([self.arc, self.arc[:, -1:].repeat(1, pad)], dim=1)
        for e, d in zip(env_idx.tolist(), dense):
            self.progress[e] = 0
            if d is None:
                self.has_path[e] = False
                continue
            w = torch.as_tensor(d.planning_q, dtype=torch.float32, device=self.device)
            a = torch.as_tensor(d.arc_length, dtype=torch.float32, device=self.device)
            K = len(w)
            self.waypoints[e, :K], self.waypoints[e, K:] = w, w[-1]
            self.arc[e, :K], self.arc[e, K:] = a, a[-1]
            self.last[e] = K - 1
            self.length[e] = max(float(a[-1]), 1e-6)
            self.has_path[e] = True

    def update_progress(self, q: torch.Tensor) -> None:
        """Advance k_t to the furthest waypoint within tolerance in the look-ahead window."""
        idx = self.progress[:, None] + torch.arange(self.lookahead + 1, device=self.device)[None]
        idx = torch.minimum(idx, self.last[:, None])
        w = torch.gather(self.waypoints, 1, idx[..., None].expand(-1, -1, self.waypoints.shape[2]))
        d = torch.linalg.norm(_wrapped_diff(q[:, None, :], w), dim=-1)
        reached = d <= self.tolerance
        far = torch.where(reached, idx, torch.full_like(idx, -1)).max(dim=1).values
        self.progress = torch.where(self.has_path, torch.maximum(self.progress, far), self.progress)

    def target(self) -> torch.Tensor:
        """q*_t: (N, 11) next waypoint not yet reached."""
        nxt = torch.minimum(self.progress + 1, self.last)
        return self.waypoints[torch.arange(self.n, device=self.device), nxt]

    def distance(self, q: torch.Tensor) -> torch.Tensor:
        return torch.linalg.norm(_wrapped_diff(q, self.target()), dim=-1)

    def s_traj(self) -> torch.Tensor:
        return self.arc[torch.arange(self.n, device=self.device), self.progress]

    def step(self, q: torch.Tensor) -> torch.Tensor:
        """Update progress with (N, 11) ``q`` and return R_MP (0 where there is no path)."""
        q = q.to(self.waypoints.dtype)
        self.update_progress(q)
        r_ik = 2.0 * (1.0 - torch.tanh(2.0 * self.distance(q)))
        r = r_ik + 0.5 * self.s_traj() / self.length
        return torch.where(self.has_path, r, torch.zeros_like(r))

    def peek(self, q: torch.Tensor) -> torch.Tensor:
        """R_MP for ``q`` as if stepped now, without changing progress (for tests and plots)."""
        saved = self.progress.clone()
        try:
            return self.step(q)
        finally:
            self.progress = saved
