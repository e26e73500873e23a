"""State validity for planning: a subset of the Fetch's joints varies, the rest stay at a
template configuration; a state is valid when the robot (and what it holds) touches neither
the scene nor itself in the Drake twin.

The base stage passes 2-D prefilters: a :class:`~mpahrl.planning.clearance.ClearanceField`
with discs covering the robot at its fixed arm configuration (states where every disc is
clear are valid without a Drake query: self-collision does not change while only the base
moves, and the start is checked by Drake), and the exact upright-box slices at the base's
height (a base disc meeting one is in collision at any yaw).
"""

from __future__ import annotations

import math

import numpy as np

from mpahrl.planning.budget import WorkCounter


class ConfigValidity:
    """Callable ``valid(x) -> bool`` over the ``active`` joints (SAPIEN indices).

    Base stage only (``active`` starts with base x, y, yaw): ``discs`` (K, 3) cover the robot's
    footprint in the base frame; a state whose every disc clears the ``clearance`` field is
    valid without Drake, and one whose base disc meets an upright box of ``blocked`` (rows of
    ``DrakeSceneTwin.upright_box_slices`` at the base's height) is invalid without Drake.
    """

    def __init__(
        self,
        twin,
        template: np.ndarray,
        active: np.ndarray,
        clearance=None,
        discs: np.ndarray | None = None,
        blocked: np.ndarray | None = None,
        blocked_radius: float = 0.25,
        counter=None,
    ) -> None:
        self.twin = twin
        self.template = np.asarray(template, dtype=np.float64).copy()
        self.active = np.asarray(active, dtype=np.int64)
        self.clearance = clearance
        self.discs = None if discs is None else np.asarray(discs, dtype=np.float64)
        self._disc_list = (
            [] if discs is None else [tuple(map(float, d)) for d in self.discs[np.argsort(-self.discs[:, 2])]]
        )
        self.blocked = None
        if blocked is not None:
            if clearance is None:
                raise ValueError("the blocked-base prefilter is rasterised on the clearance field's grid")
            self.blocked = clearance.blocked_layer(np.asarray(blocked, dtype=np.float64).reshape(-1, 5), blocked_radius)
        if (clearance is not None or blocked is not None) and list(self.active[:3]) != [0, 1, 2]:
            raise ValueError("the 2-D prefilters need base x, y, yaw as the first active joints")
        if clearance is not None and self.discs is None:
            raise ValueError("the clearance prefilter needs the robot's footprint discs")
        self.counter = counter if counter is not None else WorkCounter()
        """The :class:`~mpahrl.planning.budget.WorkCounter` every check is also counted in (a
        plan's budget shares one across its validities)."""
        self.n_drake = 0
        self.n_prefilter = 0
        self.n_blocked = 0

    def full(self, x) -> np.ndarray:
        """The 15-D configuration (SAPIEN order) of an active-joint vector."""
        q = self.template.copy()
        q[self.active] = x
        return q

    def drake_valid(self, q: np.ndarray) -> bool:
        self.n_drake += 1
        self.counter.drake += 1
        self.twin.set_robot_q(q, validate=False)
        return not self.twin.has_collisions()

    def proven_free(self, x: np.ndarray) -> bool:
        # scalar loop, largest disc first: most states that are not provably free fail at once
        cf = self.clearance
        dist, (ox, oy), res, (nx, ny) = cf.dist, cf.origin_xy, cf.res, cf.shape
        slack = cf.lookup_slack  # Python floats throughout: round() of a numpy scalar is ~8x slower
        px, py = float(x[0]), float(x[1])
        c, s = math.cos(float(x[2])), math.sin(float(x[2]))
        for dx, dy, r in self._disc_list:
            i = int(round((px + c * dx - s * dy - ox) / res))
            j = int(round((py + s * dx + c * dy - oy) / res))
            if not (0 <= i < nx and 0 <= j < ny) or dist[i, j] - slack <= r:
                return False
        return True

    def proven_blocked(self, x: np.ndarray) -> bool:
        return bool(self.clearance.lookup(self.blocked, float(x[0]), float(x[1]), False))

    def __call__(self, x) -> bool:
        x = np.asarray(x, dtype=np.float64)
        if self.blocked is not None and self.proven_blocked(x):
            self.n_blocked += 1
            self.counter.prefilter += 1
            return False
        if self.clearance is not None and self.proven_free(x):
            self.n_prefilter += 1
            self.counter.prefilter += 1
            return True
        return self.drake_valid(self.full(x))

    @property
    def checks(self) -> int:
        return self.n_drake + self.n_prefilter + self.n_blocked
