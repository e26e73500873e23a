"""ManiSkill3 environments of mpahrl, registered under ``mpahrl/...`` gymnasium ids on import."""

from sims.envs.apartment_env import ApartmentSceneEnv  # noqa: F401
from sims.envs.subtask_env import (  # noqa: F401
    CloseSubtaskEnv,
    NavigateSubtaskEnv,
    OpenSubtaskEnv,
    PickSubtaskEnv,
    PlaceSubtaskEnv,
)
from sims.envs.task_env import SetTableEnv, TidyHouseEnv  # noqa: F401
