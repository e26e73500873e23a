"""State validity for planning: a subset of the Fetch's joints varies, the rest stay at a
template configuration; a state is valid when the robot (and what it holds) touches neither
the scene nor itself in the Drake twin.

The base stage can pass a :class:`~mpahrl.planning.clearance.ClearanceField` and the robot's
horizontal radius at the fixed arm configuration: states whose base is farther than that
radius from every scene footprint are valid without a Drake query (self-collision does not
change while only the base moves, and the start is checked by Drake).
"""

from __future__ import annotations

import numpy as np


class ConfigValidity:
    """Callable ``valid(x) -> bool`` over the ``active`` joints (SAPIEN indices)."""

    def __init__(self, twin, template: np.ndarray, active: np.ndarray, clearance=None, robot_radius: float | None = None) -> None:
        self.twin = twin
        self.template = np.asarray(template, dtype=np.float64).copy()
        self.active = np.asarray(active, dtype=np.int64)
        self.clearance = clearance
        self.robot_radius = robot_radius
        if clearance is not None and (robot_radius is None or list(self.active[:2]) != [0, 1]):
            raise ValueError("the clearance prefilter needs the base x, y as the first active joints and a robot radius")
        self.n_drake = 0
        self.n_prefilter = 0

    def full(self, x) -> np.ndarray:
        """The 15-D configuration (SAPIEN order) of an active-joint vector."""
        q = self.template.copy()
        q[self.active] = x
        return q

    def drake_valid(self, q: np.ndarray) -> bool:
        self.n_drake += 1
        self.twin.set_robot_q(q, validate=False)
        return not self.twin.has_collisions()

    def __call__(self, x) -> bool:
        x = np.asarray(x, dtype=np.float64)
        if self.clearance is not None and float(self.clearance.clearance(x[None, :2])[0]) > self.robot_radius:
            self.n_prefilter += 1
            return True
        return self.drake_valid(self.full(x))

    @property
    def checks(self) -> int:
        return self.n_drake + self.n_prefilter
