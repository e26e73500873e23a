"""R_base + R_col + R_cond of every subtask (paper App. A; MS-HAB's dense terms and
normalisation), as pure torch functions of a :class:`SubtaskState` batch.

Each ``*_reward`` returns (dense, normaliser): the env divides dense (+ R_MP) by the
normaliser (+ R_MP_MAX when R_MP is on), so both variants lie in about [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

COL_MULT, COL_MIN = 0.001, 0.2
"""Collision shaping of MS-HAB's shipped configs: w * (1 - tanh(3 * (max(mult * F, min) - min)))."""


@dataclass
class SubtaskState:
    """Everything the rewards read, batched over N envs (torch, one device)."""

    qpos: torch.Tensor  # (N, 15) SAPIEN order
    qvel: torch.Tensor  # (N, 15)
    rest: torch.Tensor  # (15,) rest keyframe
    torso_range: tuple[float, float]
    tcp: torch.Tensor  # (N, 3) finger midpoint
    tcp_vel: torch.Tensor  # (N, 3) gripper_link linear velocity
    ee_rest: torch.Tensor  # (N, 3) the ee-rest point in world
    grasped: torch.Tensor  # (N,) bool
    success: torch.Tensor  # (N,) bool
    step_force: torch.Tensor  # (N,) this step's summed robot-link contact force (N)
    cum_force: torch.Tensor  # (N,)
    force_limit: float
    ee_at_rest: torch.Tensor  # (N,) bool
    robot_at_rest: torch.Tensor  # (N,) bool
    obj: torch.Tensor | None = None  # (N, 3)
    obj_vel: torch.Tensor | None = None  # (N,) |lin| + |ang|
    goal: torch.Tensor | None = None  # (N, 3) place goal / handle point
    obj_at_goal: torch.Tensor | None = None
    art_q: torch.Tensor | None = None  # (N,) articulation joint position
    art_qvel: torch.Tensor | None = None
    art_range: tuple[float, float] | None = None
    art_target: float | None = None
    ideal_speed: float = 1.0
    closed_near: torch.Tensor | None = None
    nav_distance: torch.Tensor | None = None  # (N,) distance to the navigation goal (region or point)
    nav_at_goal: torch.Tensor | None = None
    carrying: bool = False

    @property
    def r_arm(self) -> torch.Tensor:
        return torch.linalg.norm(self.qpos[:, 3:13] - self.rest[3:13], dim=1)

    @property
    def d_rest(self) -> torch.Tensor:
        return torch.linalg.norm(self.tcp - self.ee_rest, dim=1)

    @property
    def v_base(self) -> torch.Tensor:
        return torch.linalg.norm(self.qvel[:, :3], dim=1)

    @property
    def qvel_all(self) -> torch.Tensor:
        return torch.linalg.norm(self.qvel[:, :13], dim=1)

    @property
    def torso_frac(self) -> torch.Tensor:
        lo, hi = self.torso_range
        return torch.abs((self.qpos[:, 3] - lo) / (hi - lo))


def _t(x: torch.Tensor) -> torch.Tensor:
    return x.to(torch.float32)


def r_col(s: SubtaskState, w: float = 3.0, mult: float = COL_MULT) -> torch.Tensor:
    """R_col: instantaneous-force penalty plus the bonus for staying under the cumulative limit."""
    return w * (1 - torch.tanh(3 * (torch.clamp(mult * s.step_force, min=COL_MIN) - COL_MIN))) + 2 * _t(
        s.cum_force < s.force_limit
    )


def pick_reward(s: SubtaskState) -> tuple[torch.Tensor, float]:
    g, rest = _t(s.grasped), _t(s.grasped & s.ee_at_rest & s.robot_at_rest)
    d_to = torch.linalg.norm(s.obj - s.tcp, dim=1)
    arm_rest = 1 - torch.tanh(s.r_arm / 5)
    base = (
        5 * (1 - torch.tanh(3 * d_to))
        + (1 - torch.tanh(torch.linalg.norm(s.tcp_vel, dim=1) / 5))
        + 2 * g
        + 3 * _t(s.success)
    )
    torso_still = torch.where(d_to < 0.3, torch.ones_like(d_to), 1 - torch.tanh(5 * torch.abs(s.qvel[:, 3])))
    r_pre = torso_still + (1 - torch.tanh(5 * torch.linalg.norm(s.obj[:, :2] - s.tcp[:, :2], dim=1)))
    r_post = 2 + 5 * (1 - torch.tanh(3 * s.d_rest)) + (1 - torch.tanh(s.v_base)) + arm_rest
    r_stable = 2 + (1 - torch.tanh(s.qvel_all))
    cond = (1 - g) * r_pre + g * r_post + rest * r_stable
    return base + arm_rest + r_col(s) + cond, 28.0


def place_reward(s: SubtaskState) -> tuple[torch.Tensor, float]:
    g, at = _t(s.grasped), _t(s.obj_at_goal)
    rest = at * _t(s.ee_at_rest & s.robot_at_rest)
    d_og = torch.linalg.norm(s.obj - s.goal, dim=1)
    d_tg = torch.linalg.norm(s.tcp - s.goal, dim=1)
    base = (
        (1 - torch.tanh(torch.linalg.norm(s.tcp_vel, dim=1) / 5))
        + 3 * (1 - g) * (1 - torch.tanh(s.obj_vel / 5))
        + 6 * _t(s.success)
    )
    zt = s.goal[:, 2] + 0.05
    height = 4 * (1 - torch.tanh((torch.abs(s.obj[:, 2] - zt) + torch.abs(s.tcp[:, 2] - zt)) / 2))
    r_trans = (
        2 * g
        + (1 - torch.tanh(5 * torch.abs(torch.clamp(s.qvel[:, 3], max=0))))
        + 6 * (1 - (torch.tanh(d_og) + torch.tanh(d_tg)) / 2)
        + height
    )
    r_post = (
        13
        + 5 * (1 - torch.tanh(3 * s.d_rest))
        + 4 * (1 - torch.tanh(s.r_arm))
        + 2 * s.torso_frac
        + (1 - torch.tanh(s.v_base))
    )
    r_stable = 2 + (1 - torch.tanh(s.qvel_all)) + (1 - torch.tanh(s.v_base))
    cond = (1 - at) * r_trans + at * r_post + rest * r_stable
    return base + r_col(s) + cond, 44.0


def open_reward(s: SubtaskState) -> tuple[torch.Tensor, float]:
    lo, hi = s.art_range
    target = s.art_target
    is_open = s.art_q > target
    d_h = torch.linalg.norm(s.tcp - s.goal, dim=1)
    reach = torch.where(
        is_open, torch.full_like(d_h, 6.0), torch.where(s.grasped, torch.full_like(d_h, 5.0), 3 * (1 - torch.tanh(d_h)))
    )
    left = torch.clamp((target - s.art_q) / (target - lo), min=0)
    opening = 6 * (1 - left) + 3 * _t(s.art_q > lo + 0.01)
    slow = 3 * _t(s.art_qvel <= s.ideal_speed)
    o = _t(is_open)
    r_rest = o * (2 * (1 - torch.tanh(s.r_arm)) + s.torso_frac + 2 * (1 - torch.tanh(s.d_rest))) + o * _t(
        s.ee_at_rest & s.robot_at_rest
    ) * (1 - torch.tanh(s.qvel_all))
    return reach + opening + slow + r_rest + 3 * _t(s.success), 27.0


def close_reward(s: SubtaskState) -> tuple[torch.Tensor, float]:
    lo, hi = s.art_range
    target = s.art_target
    near = s.closed_near
    d_h = torch.linalg.norm(s.tcp - s.goal, dim=1)
    reach = torch.where(
        near, torch.full_like(d_h, 8.0), torch.where(s.grasped, torch.full_like(d_h, 7.5), 7 * (1 - torch.tanh(d_h)))
    )
    closing = 5 * (1 - torch.clamp((s.art_q - target) / (hi - target), min=0))
    slow = 5 * _t(torch.abs(s.art_qvel) <= s.ideal_speed)
    n = _t(near)
    arm = (1 - (torch.tanh(s.r_arm) + torch.tanh(s.r_arm / 5)) / 2) * (1 + 9 * n)
    r_rest = n * (s.torso_frac + (2 - (torch.tanh(s.d_rest) + torch.tanh(3 * s.d_rest)))) + n * _t(
        s.ee_at_rest & s.robot_at_rest
    ) * 2 * (1 - torch.tanh(s.qvel_all))
    return reach + closing + slow + arm + r_rest + 3 * _t(s.success & near), 37.0


NAV_DIST, NAV_SCALE, NAV_SUCC, NAV_SLACK = 8.0, 5.0, 12.0, 0.1
"""App. A.5 constants: lambda_dist, the distance scale, lambda_succ and the per-step lambda_slack."""


def navigate_reward(s: SubtaskState) -> tuple[torch.Tensor, float]:
    at = _t(s.nav_at_goal)
    ee_still = 1 - torch.tanh(torch.linalg.norm(s.tcp_vel, dim=1) / 5)
    arm_rest = 2 * (1 - torch.tanh(s.r_arm / 5))
    base = (
        NAV_DIST * (1 - torch.tanh(s.nav_distance / NAV_SCALE))
        + 4 * _t(s.grasped) * float(s.carrying)
        + NAV_SUCC * at
        + ee_still
        + arm_rest
        - NAV_SLACK
    )
    r_post = 3 + 5 * (1 - torch.tanh(3 * s.d_rest)) + arm_rest + (1 - torch.tanh(s.v_base)) + ee_still
    r_stable = 2 + (1 - torch.tanh(s.qvel_all))
    cond = at * r_post + at * _t(s.ee_at_rest & s.robot_at_rest) * r_stable
    norm = NAV_DIST + 4 * float(s.carrying) + NAV_SUCC + 1 + 2 + (3 + 5 + 2 + 1 + 1) + 3 + 5
    return base + r_col(s) + cond, norm


REWARDS = {
    "pick": pick_reward,
    "place": place_reward,
    "open": open_reward,
    "close": close_reward,
    "navigate": navigate_reward,
}
