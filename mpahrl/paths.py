"""Where things live: the repository, the generated Drake models and ManiSkill's Fetch assets."""

from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
"""Root of the source checkout (the package is used in editable mode)."""

DRAKE_MODELS_DIR = Path(os.environ.get("MPAHRL_DRAKE_MODELS", REPO_ROOT / "drake_models"))
"""Folder holding generated Drake models; override with $MPAHRL_DRAKE_MODELS."""

DRAKE_FETCH_DIR = DRAKE_MODELS_DIR / "fetch"
DRAKE_FETCH_URDF = DRAKE_FETCH_DIR / "fetch.urdf"
DRAKE_FETCH_MANIFEST = DRAKE_FETCH_DIR / "manifest.json"


def maniskill_fetch_dir() -> Path:
    """Folder of the Fetch description that the installed mani-skill ships."""
    import importlib.util

    from mpahrl.errors import RobotModelError

    found = importlib.util.find_spec("mani_skill")  # locate without importing (importing costs seconds)
    if found is None or not found.submodule_search_locations:
        raise RobotModelError("mani-skill is not installed; run `make setup`.")
    return Path(list(found.submodule_search_locations)[0]) / "assets" / "robots" / "fetch"


def maniskill_fetch_urdf() -> Path:
    return maniskill_fetch_dir() / "fetch.urdf"


def maniskill_fetch_srdf() -> Path:
    return maniskill_fetch_dir() / "fetch.srdf"
