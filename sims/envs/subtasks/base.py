"""What every subtask's rules share: limits and thresholds as a dataclass, the rest and static
checks, and the interface the subtask env (and the sequential env over a whole task) calls.

A rules object owns the subtask's bodies in the live scene (the object, the articulation and
its handle) and reads their state from the simulation at every step; it never assumes the
state the task planned.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from mpahrl.errors import ConfigurationError
from mpahrl.reward.subtask_rewards import SubtaskState

STATIC_CHECKS = ("abs", "signed")
TERMINATIONS = ("continuous", "episodic")


@dataclass(frozen=True)
class RulesConfig:
    """Limits and thresholds of one subtask (MS-HAB's values unless said otherwise)."""

    horizon: int = 200
    """Control steps of an episode; the env truncates there (MS-HAB: 200, Navigate 1000)."""
    force_limit: float = math.inf
    """Cumulative robot-link contact force (N) above which the episode fails."""
    ee_rest_thresh: float = 0.05
    """ee_rest: the TCP within this distance (m) of the ee-rest point."""
    ee_rest_base: tuple[float, float, float] = (0.5, 0.0, 1.25)
    """The ee-rest point in the planar base frame (m)."""
    static_qvel: float = 0.2
    """is_static: every torso, head and arm joint speed at most this (rad/s, m/s)."""
    static_base_vel: float = 0.05
    """is_static: every base velocity component at most this."""
    static_check: str = "abs"
    """"abs" compares speeds; "signed" is mani-skill 3.0.1's (MS-HAB's) check of signed
    velocities, which any negative velocity passes (a robot moving backwards is 'static')."""
    fail_on_horizon: bool = True
    """``fail`` also when the horizon is reached without success (MS-HAB)."""
    termination: str = "continuous"
    """"continuous": success never ends the episode (MS-HAB's ``continuous_task`` for
    manipulation training: the conditions must be held to the horizon); "episodic": success or
    fail terminates it and success pays the value of an absorbing success state (see
    ``discount``), so that finishing never pays less than loitering."""
    discount: float = 0.99
    """The trainer's gamma: an episodic success adds r_max * gamma / (1 - gamma) to its step."""

    def __post_init__(self) -> None:
        if not (isinstance(self.horizon, int) and self.horizon >= 1):
            raise ConfigurationError(f"horizon must be a positive integer, got {self.horizon!r}")
        if self.static_check not in STATIC_CHECKS:
            raise ConfigurationError(
                f"static_check {self.static_check!r} is unknown; choose one of {', '.join(STATIC_CHECKS)}"
            )
        if self.termination not in TERMINATIONS:
            raise ConfigurationError(
                f"termination {self.termination!r} is unknown; choose one of {', '.join(TERMINATIONS)}"
            )
        if not 0.0 < self.discount < 1.0:
            raise ConfigurationError(f"discount must be in (0, 1), got {self.discount!r}")
        for name in ("force_limit", "ee_rest_thresh", "static_qvel", "static_base_vel"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0):
                raise ConfigurationError(f"{name} must be a positive number, got {v!r}")
        if len(self.ee_rest_base) != 3:
            raise ConfigurationError(
                f"ee_rest_base must be 3 numbers (x, y, z in the base frame), got {self.ee_rest_base!r}"
            )


class SubtaskRules:
    """Success / fail evaluation, observation extras and reward state of one subtask.

    ``env`` is the ManiSkill env that holds the robot and scene; ``sub`` the resolved subtask
    (its target and start state in the task). Subclasses set ``type`` and ``Config``."""

    type = ""
    Config = RulesConfig
    carrying_rest_wide = False
    """robot_rest in MS-HAB's wide form (0.6 rad over qpos[3:13]) instead of 0.2 rad + torso 0.01."""

    def __init__(self, env, sub, cfg: RulesConfig | None = None) -> None:
        self.env, self.sub = env, sub
        self.cfg = cfg if cfg is not None else self.Config()
        if not isinstance(self.cfg, self.Config):
            raise ConfigurationError(f"{self.type} rules take a {self.Config.__name__}, got {type(self.cfg).__name__}")
        self.device = env.device
        self.carrying = sub.held_object is not None

    # --- bodies and per-episode state --------------------------------------------------------
    def grasp_body(self):
        """The body whose grasp is_grasped reports (None: nothing to grasp)."""
        return None

    def reset(self, env_idx: torch.Tensor) -> None:
        """Clear per-episode latches of envs ``env_idx``."""

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, d: dict) -> None:
        pass

    # --- actions -----------------------------------------------------------------------------
    def command(self, action: torch.Tensor) -> torch.Tensor:
        """The action sent to the controllers for the policy's ``action`` (N, 13):
        rules that drive some joints themselves overwrite those dims (see Navigate's stow)."""
        return action

    # --- checks ------------------------------------------------------------------------------
    def is_static(self, qvel: torch.Tensor) -> torch.Tensor:
        body, base = qvel[:, 3:13], qvel[:, :3]
        if self.cfg.static_check == "abs":
            body, base = body.abs(), base.abs()
        return torch.all(body <= self.cfg.static_qvel, dim=1) & torch.all(base <= self.cfg.static_base_vel, dim=1)

    def robot_rest(self, qpos: torch.Tensor, rest: torch.Tensor) -> torch.Tensor:
        """MS-HAB's two forms (its qpos index ranges: 3..12 torso + head + arm, 4..12 without the torso)."""
        if self.carrying_rest_wide:
            return torch.all(torch.abs(qpos[:, 3:13] - rest[3:13]) <= 0.6, dim=1)
        return torch.all(torch.abs(qpos[:, 4:13] - rest[4:13]) <= 0.2, dim=1) & (
            torch.abs(qpos[:, 3] - rest[3]) <= 0.01
        )

    def goal_position(self) -> torch.Tensor:
        """(N, 3) the goal point of the observation (zeros where the subtask has none)."""
        return torch.zeros((self.env.num_envs, 3), device=self.device)

    def observed_object(self):
        """The actor whose pose the observation carries (None: zeros)."""
        return None

    def evaluate(self, info: dict) -> torch.Tensor:
        """Add the subtask's condition flags to ``info`` (which holds the common ones) and
        return success."""
        raise NotImplementedError

    def handoff(self, info: dict) -> torch.Tensor:
        """(N,) bool: the subtask's manipulation is done (grasped, released on the goal, the
        articulation moved); from here success needs the arm back at rest, so R_MP tracks the
        way back to rest."""
        return torch.zeros(self.env.num_envs, dtype=torch.bool, device=self.device)

    # --- reward ------------------------------------------------------------------------------
    def fill_reward_state(self, st: SubtaskState, info: dict) -> None:
        """Set the subtask's fields of the reward state."""

    def reward(self, st: SubtaskState) -> tuple[torch.Tensor, float]:
        """(dense reward, its normaliser)."""
        raise NotImplementedError
