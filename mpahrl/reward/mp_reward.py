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
_TWO_PI = 2.0 * math.pi
R_MP_MAX = 2.5
"""Upper bound of R_MP (R_IK <= 2, progress term <= 0.5): used to normalise rewards."""


class PathTracker:
    """Per-env reference paths and progress; ``step(q)`` returns R_MP for (N, 11) configurations.

    Buffers (set at reset, so that the per-step function is about fifteen tensor ops: on the cpu
    backend their count, not their size, sets its cost): waypoints padded past each path's end
    with ``lookahead + 2`` copies of its last one (a window never needs clamping and never
    reaches the next env's rows: a padded waypoint is the goal again), the yaw column stored
    shifted by +pi (the wrapped yaw difference is then one in-place remainder), and
    2 + 0.5 * s_k / L_path per waypoint (R_MP = that - 2 tanh(2 d_t)). Progress is held as a
    flat index into the N * K waypoint rows, so that each env's look-ahead window is one row of
    an overlapping, zero-copy ``unfold`` view, fetched by one ``index_select``. Constants are 0-d
    tensors on the env's device (a Python scalar is converted again at every op). An env without
    a path gets waypoints at ``_FAR`` and the constant 2: its d_t is huge, tanh is 1, R_MP is 0
    and progress never moves, with no per-step masking.

    On the cpu backend the step runs the same function fused in C (native_kernel.py), one call
    instead of the ops; ``native=False`` forces the torch ops (the reference, and the gpu path),
    ``native=True`` requires the kernel.
    """

    def __init__(self, num_envs: int, device, spacing: float = 0.05, tolerance: float = 0.15, lookahead: int = 20,
                 native: bool | None = None) -> None:
        self.n, self.device = num_envs, torch.device(device)
        self._native = None
        if native is not False and self.device.type == "cpu":
            from mpahrl.reward.native_kernel import mp_step_kernel

            self._native = mp_step_kernel()
        if native and self._native is None:
            from mpahrl.errors import EnvironmentSetupError

            raise EnvironmentSetupError("PathTracker(native=True) needs the cpu backend and a C compiler (cc, or set CC) "
                                     "for the fused kernel; use native=None to fall back to torch ops")
        self.spacing, self.tolerance, self.lookahead = spacing, tolerance, lookahead
        self._pad = lookahead + 2
        self.has_path = torch.zeros(num_envs, dtype=torch.bool, device=self.device)
        self._rows = torch.arange(num_envs, device=self.device)
        self._dist_rows = self._rows * (lookahead + 2) + 1  # flat index of w_{j+1} in the (N, W + 2) distances, minus j
        self._const = tuple(torch.tensor(v, device=self.device) for v in (_TWO_PI, math.pi, float(tolerance), 2.0))
        self._k = 0
        self._resize(1 + self._pad)
        self._dense: dict[int, tuple] = {}  # id(path) -> (path, waypoints, arc): densified once per path (paths repeat across resets)

    def _resize(self, k: int) -> None:
        """Give every env ``k`` padded waypoint rows, keeping paths and progress."""
        wp = torch.full((self.n, k, 11), _FAR, device=self.device)  # yaw column + pi
        arc = torch.zeros((self.n, k), device=self.device)
        pt = torch.full((self.n, k), 2.0, device=self.device)  # 2 + 0.5 * arc / length
        progress = torch.zeros(self.n, dtype=torch.long, device=self.device)
        if self._k:  # growing: the padding repeats each env's last waypoint
            k0, progress = self._k, self.progress
            wp[:, :k0], wp[:, k0:] = self.waypoints, self.waypoints[:, -1:]
            arc[:, :k0], arc[:, k0:] = self.arc, self.arc[:, -1:]
            pt[:, :k0], pt[:, k0:] = self._progress_term, self._progress_term[:, -1:]
        self.waypoints, self.arc, self._progress_term, self._k = wp, arc, pt, k
        self._flat = progress + self._rows * k
        self._windows = wp.view(self.n * k, 11).unfold(0, self.lookahead + 2, 1)  # (N K - W - 1, 11, W + 2), a view
        self._pt_flat, self._arc_flat = pt.view(-1), arc.view(-1)

    @property
    def progress(self) -> torch.Tensor:
        """(N,) index k_t of the furthest waypoint reached."""
        return self._flat - self._rows * self._k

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
        k_max = max([self._k] + [len(d[0]) + self._pad for d in dense if d is not None])
        if k_max > self._k:
            self._resize(k_max)
        for e, d in zip(env_idx.tolist(), dense):
            self._flat[e] = e * self._k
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
        if self._native is not None:
            q = q.to(torch.float32).contiguous()
            r = torch.empty(self.n)
            self._native(self.waypoints.data_ptr(), self._pt_flat.data_ptr(), self._flat.data_ptr(), q.data_ptr(),
                         r.data_ptr(), self.n, self._pad, self.tolerance)
            return r
        r, self._flat = _mp_step(self._windows, self._pt_flat, self._flat, q.to(self.waypoints.dtype),
                                 self._dist_rows, self._const)
        return r

    def s_traj(self) -> torch.Tensor:
        return self._arc_flat[self._flat]

    def peek(self, q: torch.Tensor) -> torch.Tensor:
        """R_MP for ``q`` as if stepped now, without changing progress (for tests and plots)."""
        saved = self._flat.clone()
        try:
            return self.step(q)
        finally:
            self._flat = saved


def _mp_step(windows: torch.Tensor, progress_term: torch.Tensor, flat: torch.Tensor, q: torch.Tensor,
             dist_rows: torch.Tensor, const: tuple):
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
