"""Delta-position commands that move joints straight to a target: one formula for the scripted
expert's arm moves and for Navigate's stowed arm.

ManiSkill's ``pd_joint_delta_pos`` controllers aim at ``qpos + action * step``, so a
proportional command ``gain * error / step`` removes a share of the error per control step;
scaling the whole vector (not clipping joint by joint) keeps the motion on the straight line in
joint space. Gravity is not compensated, so it settles ~0.01 rad short of the target.
"""

from __future__ import annotations

import torch

SERVO_GAIN = 2.0
"""Gain of the proportional command (per control step, in units of the controller's step)."""


def servo_deltas(error: torch.Tensor, step: torch.Tensor | float, gain: float = SERVO_GAIN) -> torch.Tensor:
    """Normalised actions in [-1, 1] for joint errors ``error`` (..., n) (target - qpos) of
    controllers whose largest delta per step is ``step`` (scalar or (n,))."""
    u = gain * error / step
    return u / torch.clamp(u.abs().amax(dim=-1, keepdim=True), min=1.0)
