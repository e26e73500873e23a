"""Typed errors. Every error a user can cause says what is wrong and what to do about it.

The CLI turns any :class:`MpahrlError` into a one-paragraph message and a non-zero exit
code instead of a traceback.
"""

from __future__ import annotations


class MpahrlError(Exception):
    """Base class of every error raised on purpose by mpahrl."""

    exit_code: int = 2


class RobotModelError(MpahrlError):
    """A robot description (URDF/SRDF/generated Drake model) is missing, corrupt or stale."""


class ConfigurationError(MpahrlError, ValueError):
    """A joint configuration has the wrong shape, holds NaN/inf, or violates joint limits."""


class EnvironmentSetupError(MpahrlError):
    """The machine lacks something the simulator needs (e.g. a Vulkan device)."""


class StaleCacheError(MpahrlError):
    """A cached artifact (region map, spawn set, reference path) was made for another robot
    model, scene state or input, or is damaged; the message names the command that rebuilds it.
    ``reason``: the message without that command, for a caller that knows a better one."""

    def __init__(self, reason: str, command: str | None = None) -> None:
        super().__init__(f"{reason}; rebuild it with `{command}`" if command else reason)
        self.reason, self.command = reason, command


class CacheMissingError(MpahrlError):
    """A cached artifact (region map, spawn set) is missing or stale where building it is not
    allowed (training workers never build); the message names the command that builds it."""
