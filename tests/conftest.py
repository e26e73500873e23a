"""Shared, expensive fixtures: one Drake Fetch and one SAPIEN Fetch per test session."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")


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
