"""ManiSkill3 environments of mpahrl, registered under ``mpahrl/...`` gymnasium ids on import."""

from sims.envs.apartment_env import ApartmentSceneEnv  # noqa: F401
