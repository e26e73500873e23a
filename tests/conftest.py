"""Shared, expensive fixtures: one Drake Fetch and one SAPIEN Fetch per test session."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")
# the region builder's reachability tables go to a temp folder, not the repo's outputs/
os.environ.setdefault("MPAHRL_TABLE_DIR", tempfile.mkdtemp(prefix="mpahrl_tables_"))


@pytest.fixture(scope="session")
def spec():
    from mpahrl.robot.fetch_spec import load_fetch_spec

    return load_fetch_spec()


@pytest.fixture(scope="session")
def drake_fetch():
    from mpahrl.robot.drake_fetch import DrakeFetch

    return DrakeFetch()


@pytest.fixture(scope="session")
def sapien_fetch():
    from mpahrl.robot.sapien_fetch import SapienFetch

    sf = SapienFetch()
    yield sf
    sf.close()


@pytest.fixture
def model_copy(tmp_path: Path) -> Path:
    """A private copy of the generated Drake Fetch (meshes linked, URDF/SRDF/manifest copied)."""
    from mpahrl.paths import DRAKE_FETCH_DIR

    dst = tmp_path / "fetch"
    dst.mkdir()
    for item in DRAKE_FETCH_DIR.iterdir():
        if item.is_dir():
            (dst / item.name).symlink_to(item)
        else:
            shutil.copyfile(item, dst / item.name)
    return dst


@pytest.fixture(scope="session")
def env_cache(tmp_path_factory):
    """Region maps and spawn sets of the coarse test maps, built once per session in a temp folder."""
    return tmp_path_factory.mktemp("env_cache")


@pytest.fixture(scope="session")
def make_subtask_env(env_cache):
    """``make_subtask_env("Pick", **kw)``: a cpu subtask env on coarse region maps (0.1 m x 20 deg)
    cached in the session's temp folder, 4 spawns, normalized_dense reward."""
    from mpahrl.region_goal.builder import RegionBuildConfig

    coarse = RegionBuildConfig(res=0.1, n_yaw=18)

    def make(name, **kw):
        import sims.envs  # noqa: F401
        from mpahrl.robot.sapien_fetch import make_maniskill_env

        kw = {
            "region_dir": str(env_cache / "regions"),
            "spawn_dir": str(env_cache / "spawns"),
            "region_config": coarse,
            "n_spawns": 4,
            "sim_backend": "cpu",
            **kw,
        }
        return make_maniskill_env(
            f"mpahrl/{name}Subtask-v0", obs_mode="state", render_backend="none", reward_mode="normalized_dense", **kw
        )

    return make


@pytest.fixture(scope="session")
def task_env_kwargs(env_cache):
    """Keyword arguments of a cpu task env (mpahrl/TidyHouse-v0 ...) on the coarse test maps."""
    from dataclasses import asdict

    from mpahrl.region_goal.builder import RegionBuildConfig

    return {
        "region_dir": str(env_cache / "regions"),
        "spawn_dir": str(env_cache / "spawns"),
        "region_config": asdict(RegionBuildConfig(res=0.1, n_yaw=18)),
        "n_spawns": 4,
    }
