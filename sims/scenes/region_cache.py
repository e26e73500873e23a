"""Where region-goal maps of the embedded scenes are cached, and getting one: load it when
it is current (robot and scene hashes match), else build it and store it atomically."""

from __future__ import annotations

import os
from dataclasses import asdict
from pathlib import Path

from mpahrl.paths import REPO_ROOT

DEFAULT_REGION_DIR = Path(os.environ.get("MPAHRL_REGION_DIR", REPO_ROOT / "outputs" / "region_maps"))
"""Default cache of ``mpahrl build-regions``; override with $MPAHRL_REGION_DIR."""


def map_path(out: Path | str, layout: int, task: str, sub) -> Path:
    """``<out>/layoutNN/<task>/<subtask index>_<type>_<target>.npz``."""
    return Path(out) / f"layout{layout:02d}" / task / f"{sub.index:02d}_{sub.type}_{sub.target.name}.npz"


def region_key(layout: int, task: str, sub) -> dict:
    return {
        "layout": layout,
        "task": task,
        "subtask_index": sub.index,
        "subtask": sub.type,
        "articulation_qpos": sub.articulation_qpos,
        "held_object": sub.held_object,
    }


def load_or_build_region(
    twin, layout: int, task: str, sub, out: Path | str | None = None, cfg=None, build: bool = True
):
    """G_r of ``sub`` for the twin's current scene state (the caller puts the twin in the
    subtask's start state; the map is hashed by it, so a map built for another state is stale).
    A stale or missing map is rebuilt when ``build``; otherwise :class:`StaleRegionMapError` /
    FileNotFoundError tells the user to run ``mpahrl build-regions``."""
    from mpahrl.region_goal.builder import RegionBuildConfig, build_region, target_record
    from mpahrl.region_goal.storage import StaleRegionMapError, load_region, robot_model_hash, save_region

    path = map_path(out or DEFAULT_REGION_DIR, layout, task, sub)
    robot_hash, scene_hash = robot_model_hash(), twin.scene_fingerprint()
    cfg = cfg or RegionBuildConfig()
    if path.is_file():
        try:
            return load_region(path, robot_hash, scene_hash, asdict(cfg), target_record(sub.target))
        except StaleRegionMapError:
            if not build:
                raise
    elif not build:
        raise FileNotFoundError(f"no region map at {path}; build it with `mpahrl build-regions --layout {layout}`")
    region = build_region(twin, sub.target, cfg)
    save_region(path, region, robot_hash, scene_hash, region_key(layout, task, sub))
    return region
