"""Region-goal maps of the embedded scenes as cached artifacts (mpahrl.artifact_cache): one file
per (layout, task, subtask, target), current when its robot and scene hashes, build parameters
and target match; otherwise rebuilt, or refused with the command that builds it."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

from mpahrl.artifact_cache import ArtifactKind
from mpahrl.region_goal.storage import StaleRegionMapError

REGION_MAPS = ArtifactKind(
    "region map", "MPAHRL_REGION_DIR", "region_maps", "mpahrl build-regions --layout {layout}", StaleRegionMapError
)


def map_path(out: Path | str | None, layout: int, task: str, sub) -> Path:
    """``<out>/layoutNN/<task>/<subtask index>_<type>_<target>[_<variant>].npz``."""
    tail = f"_{sub.variant}" if getattr(sub, "variant", "") else ""
    return REGION_MAPS.file(out, layout, task, f"{sub.index:02d}_{sub.type}_{sub.target.name}{tail}.npz")


def region_key(layout: int, task: str, sub) -> dict:
    return {
        "layout": layout,
        "task": task,
        "subtask_index": sub.index,
        "subtask": sub.type,
        "articulation_qpos": sub.articulation_qpos,
        "held_object": sub.held_object,
        "variant": getattr(sub, "variant", ""),
    }


def region_loader(robot_hash: str, scene_hash: str, cfg, target):
    """``load(path)`` of a map that is current for these hashes, build config and target record."""
    from mpahrl.region_goal.storage import load_region

    return lambda path: load_region(path, robot_hash, scene_hash, asdict(cfg), target)


def load_or_build_region(
    twin, layout: int, task: str, sub, out: Path | str | None = None, cfg=None, build: bool = True
):
    """G_r of ``sub`` for the twin's current scene state (the caller puts the twin in the
    subtask's start state; the map is hashed by it, so a map built for another state is stale).
    A stale, damaged or missing map is rebuilt when ``build``; otherwise StaleRegionMapError /
    FileNotFoundError names ``mpahrl build-regions``."""
    from mpahrl.region_goal.builder import RegionBuildConfig, build_region, target_record
    from mpahrl.region_goal.storage import robot_model_hash, save_region

    robot_hash, scene_hash = robot_model_hash(), twin.scene_fingerprint()
    cfg = cfg or RegionBuildConfig()
    return REGION_MAPS.load_or_build(
        map_path(out, layout, task, sub),
        region_loader(robot_hash, scene_hash, cfg, target_record(sub.target)),
        lambda: build_region(twin, sub.target, cfg),
        lambda path, region: save_region(path, region, robot_hash, scene_hash, region_key(layout, task, sub)),
        allow_build=build,
    )
