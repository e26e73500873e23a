"""The region goal G_r: a map over base poses (x, y, yaw) of where the next manipulation is
kinematically feasible, with batched membership, distance and sampling (numpy and torch).

Every member cell centre carries the whole-body configuration that Drake confirmed there
(TCP within tolerance of the target, joint limits respected, collision-free in the twin).
A pose belongs to G_r when it falls in a member cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class RegionGrid:
    """Cells of ``res`` m over a square window of half-size ``half_size`` m around ``center``,
    and ``n_yaw`` yaw bins over [-pi, pi)."""

    center: tuple[float, float]
    half_size: float = 2.0
    res: float = 0.05
    n_yaw: int = 36

    @property
    def n_xy(self) -> int:
        return int(round(2 * self.half_size / self.res))

    @property
    def origin(self) -> tuple[float, float]:
        return self.center[0] - self.half_size, self.center[1] - self.half_size

    @property
    def yaw_res(self) -> float:
        return 2 * math.pi / self.n_yaw

    def xs(self) -> np.ndarray:
        return self.origin[0] + (np.arange(self.n_xy) + 0.5) * self.res

    def ys(self) -> np.ndarray:
        return self.origin[1] + (np.arange(self.n_xy) + 0.5) * self.res

    def yaws(self) -> np.ndarray:
        return -math.pi + (np.arange(self.n_yaw) + 0.5) * self.yaw_res

    def all_poses(self) -> np.ndarray:
        """(n_xy * n_xy * n_yaw, 3) cell-centre poses in C order of the (ix, iy, iyaw) grid."""
        X, Y, T = np.meshgrid(self.xs(), self.ys(), self.yaws(), indexing="ij")
        return np.stack([X.ravel(), Y.ravel(), T.ravel()], axis=1)

    def to_dict(self) -> dict[str, Any]:
        return {"center": list(self.center), "half_size": self.half_size, "res": self.res, "n_yaw": self.n_yaw}


def _lib(x):
    if type(x).__module__.startswith("torch"):
        import torch

        return torch
    return np


@dataclass
class RegionGoal:
    """G_r for one target: ``mask[ix, iy, iyaw]`` and the confirmed configurations of members."""

    grid: RegionGrid
    mask: np.ndarray  # (n, n, n_yaw) bool
    q: np.ndarray  # (M, 15) float32, SAPIEN order, members in flat C order of mask
    target: dict[str, Any]
    reason: str = ""
    """Why the region is empty (or a note on how it was built)."""
    meta: dict[str, Any] = field(default_factory=dict)
    trace: Any = field(default=None, repr=False)
    """What each pose's membership depends on (``builder.ProofTrace``), for incremental
    updates; None: unknown (an update then re-proves every pose near the change)."""
    _dist: np.ndarray | None = field(default=None, repr=False)

    @property
    def n_poses(self) -> int:
        return int(self.mask.sum())

    @property
    def empty(self) -> bool:
        return self.n_poses == 0

    # --- indexing ---------------------------------------------------------------------------
    def _index(self, poses):
        """Cell indices and an in-window flag for (N, 3) poses (numpy array or torch tensor)."""
        L = _lib(poses)
        g = self.grid
        ix = L.floor((poses[..., 0] - g.origin[0]) / g.res)
        iy = L.floor((poses[..., 1] - g.origin[1]) / g.res)
        yaw = (poses[..., 2] + math.pi) % (2 * math.pi)
        ik = L.floor(yaw / g.yaw_res)
        inside = (ix >= 0) & (ix < g.n_xy) & (iy >= 0) & (iy < g.n_xy)
        n = g.n_xy
        clip = (lambda a, hi: a.clip(0, hi)) if L is np else (lambda a, hi: a.clamp(0, hi))
        ix, iy, ik = clip(ix, n - 1), clip(iy, n - 1), clip(ik, g.n_yaw - 1)
        if L is np:
            return ix.astype(np.int64), iy.astype(np.int64), ik.astype(np.int64), inside
        return ix.long(), iy.long(), ik.long(), inside

    def contains(self, poses):
        """Boolean membership of (N, 3) base poses; numpy in, numpy out; torch in, torch out."""
        ix, iy, ik, inside = self._index(poses)
        L = _lib(poses)
        mask = self.mask if L is np else self._torch("mask", poses.device)
        return inside & mask[ix, iy, ik]

    def _torch(self, name: str, device):
        import torch

        cache = self.__dict__.setdefault("_torch_cache", {})
        key = (name, str(device))
        if key not in cache:
            arr = self.mask if name == "mask" else self.distance_grid()
            cache[key] = torch.as_tensor(arr, device=device)
        return cache[key]

    # --- distance ---------------------------------------------------------------------------
    def distance_grid(self, yaw_weight: float = 0.3) -> np.ndarray:
        """Per cell: distance (m) to the nearest member cell in the metric
        sqrt(dx^2 + dy^2 + (yaw_weight * dyaw)^2), yaw wrapping around; 0 inside G_r."""
        if self._dist is None:
            from scipy.ndimage import distance_transform_edt

            g = self.grid
            if self.empty:
                self._dist = np.full(self.mask.shape, np.inf, dtype=np.float32)
            else:
                tiled = np.concatenate([self.mask] * 3, axis=2)  # wrap yaw
                d = distance_transform_edt(~tiled, sampling=(g.res, g.res, g.yaw_res * yaw_weight))
                self._dist = d[:, :, g.n_yaw : 2 * g.n_yaw].astype(np.float32)
        return self._dist

    def distance(self, poses):
        """Distance of (N, 3) poses to G_r (0 inside); outside the window the distance to the
        window is added. numpy or torch, batched."""
        return self.contains_and_distance(poses)[1]

    def contains_and_distance(self, poses):
        """``(contains(poses), distance(poses))`` from one cell lookup (the per-step Navigate
        check needs both)."""
        L = _lib(poses)
        ix, iy, ik, inside = self._index(poses)
        mask = self.mask if L is np else self._torch("mask", poses.device)
        grid = self.distance_grid() if L is np else self._torch("dist", poses.device)
        member = inside & mask[ix, iy, ik]
        d = grid[ix, iy, ik]
        g = self.grid
        lo_x, lo_y = g.origin
        hi_x, hi_y = lo_x + 2 * g.half_size, lo_y + 2 * g.half_size
        zero = 0.0
        if L is np:
            ox = np.maximum(np.maximum(lo_x - poses[..., 0], poses[..., 0] - hi_x), zero)
            oy = np.maximum(np.maximum(lo_y - poses[..., 1], poses[..., 1] - hi_y), zero)
            return member, d + np.hypot(ox, oy)
        ox = (poses[..., 0] - hi_x).clamp(min=0) + (lo_x - poses[..., 0]).clamp(min=0)
        oy = (poses[..., 1] - hi_y).clamp(min=0) + (lo_y - poses[..., 1]).clamp(min=0)
        return member, d + L.sqrt(ox * ox + oy * oy)

    # --- sampling ---------------------------------------------------------------------------
    def member_poses(self) -> np.ndarray:
        """(M, 3) cell-centre poses of the members, aligned with ``q``."""
        g = self.grid
        ix, iy, ik = np.nonzero(self.mask)
        return np.stack([g.xs()[ix], g.ys()[iy], g.yaws()[ik]], axis=1)

    def sample(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``n`` members drawn uniformly: (poses (n, 3), confirmed configurations (n, 15))."""
        if self.empty:
            from mpahrl.errors import MpahrlError

            raise MpahrlError(f"cannot sample from an empty region goal: {self.reason}")
        k = rng.integers(0, self.n_poses, size=n)
        return self.member_poses()[k], self.q[k].astype(np.float64)

    def digest(self) -> str:
        """16 hex digits of SHA-256 over the grid, the members and their configurations and
        the target: what a spawn set or a reference path drawn from this region is keyed by."""
        import hashlib
        import json

        h = hashlib.sha256(json.dumps({"grid": self.grid.to_dict(), "target": self.target}, sort_keys=True).encode())
        h.update(np.packbits(np.asarray(self.mask, dtype=bool)).tobytes())
        h.update(np.ascontiguousarray(self.q, dtype=np.float32).tobytes())
        return h.hexdigest()[:16]

    def subset(self, keep: np.ndarray, note: str = "") -> "RegionGoal":
        """The region of the members where ``keep`` (M,) is True (e.g. those that suit the grasp
        the robot really holds); the grid, the target and the meta stay."""
        keep = np.asarray(keep, dtype=bool)
        if keep.shape != (self.n_poses,):
            raise ValueError(f"keep must be one flag per member ({self.n_poses}), got shape {keep.shape}")
        mask = np.zeros_like(self.mask)
        ix, iy, ik = np.nonzero(self.mask)
        mask[ix[keep], iy[keep], ik[keep]] = True
        return RegionGoal(self.grid, mask, self.q[keep], self.target, note or self.reason, dict(self.meta))

    def interior(self) -> np.ndarray:
        """(M,) bool: members whose neighbouring cells (one step in x, in y and in yaw, yaw
        wrapping round) are members too. A base that ends a few centimetres or degrees off such
        a member is still in G_r; off a member at the edge it may not be."""
        m = self.mask
        inner = m.copy()
        inner[1:] &= m[:-1]
        inner[:-1] &= m[1:]
        inner[0] = inner[-1] = False
        inner[:, 1:] &= m[:, :-1]
        inner[:, :-1] &= m[:, 1:]
        inner[:, 0] = inner[:, -1] = False
        inner &= np.roll(m, 1, axis=2) & np.roll(m, -1, axis=2)
        return inner[m]

    def yaw_fraction(self) -> np.ndarray:
        """(n, n) fraction of feasible yaws per xy cell (for pictures)."""
        return self.mask.mean(axis=2)
