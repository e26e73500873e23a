"""Offline reference paths of the embedded scenes (``mpahrl build-paths``) as cached artifacts
(mpahrl.artifact_cache): a stored path is reused only when its robot-model hash, scene hash (the
subtask's start state), region and spawn all match; otherwise it is stale and never reused."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mpahrl.artifact_cache import ArtifactKind
from mpahrl.errors import StaleCacheError


class StalePathError(StaleCacheError):
    """A cached reference path was planned for another robot model, scene state or spawn."""


REFERENCE_PATHS = ArtifactKind(
    "reference path", "MPAHRL_PATH_DIR", "reference_paths", "mpahrl build-paths --layout {layout}", StalePathError
)


def path_file(out: Path | str | None, layout: int, task: str, sub, init: str, k: int) -> Path:
    """``<out>/layoutNN/<task>/<II>_<type>/<init>/<kkk>.npz``: path of spawn k of the spawn set."""
    variant = getattr(sub.target, "variant", "") if sub.target is not None else ""
    head = f"{sub.index:02d}_{sub.type}" + (f"_{variant}" if variant else "")
    return REFERENCE_PATHS.file(out, layout, task, head, init, f"{k:03d}.npz")


def check_path_meta(
    meta: dict,
    robot_hash: str,
    scene_hash: str,
    spawn,
    goal_rules: tuple[str, ...],
    region_hash: str,
    where: Path | str = "stored file",
) -> None:
    """Raise StalePathError unless the path was planned for this robot model, scene state,
    spawn and region (``RegionGoal.digest``: its goals are the region's members), to a goal set
    named in ``goal_rules`` (paths stored before goal rules existed went to every region
    member: "region"). ``where``: the file, for the message."""
    if meta.get("robot_hash") != robot_hash:
        raise REFERENCE_PATHS.stale(where, "was planned for another robot model")
    if meta.get("scene_hash") != scene_hash:
        raise REFERENCE_PATHS.stale(where, "was planned for another scene state")
    if meta.get("region_hash") != region_hash:
        raise REFERENCE_PATHS.stale(where, "was planned to another region goal")
    if not np.allclose(meta.get("spawn", []), spawn, atol=1e-9):
        raise REFERENCE_PATHS.stale(where, "starts from another spawn")
    if meta.get("goals", "region") not in goal_rules:
        raise REFERENCE_PATHS.stale(
            where,
            f"was planned to the goal set {meta.get('goals', 'region')!r}, not to {' or '.join(map(repr, goal_rules))}",
        )


def load_cached_path(
    out: Path | str, ctx, sub, init: str, k: int, spawn, robot_hash: str, scene_hash: str, region_hash: str
):
    """The stored ReferencePath of spawn k when it exists and is current, else None.
    ``scene_hash``: the twin's fingerprint at the subtask's start state; ``region_hash``: the
    digest of the region it goes to."""
    from mpahrl.planning.reference_path import PlanningError, ReferencePath

    def load(f: Path):
        try:
            p = ReferencePath.load(f)
        except PlanningError as e:  # another format
            raise REFERENCE_PATHS.stale(f, str(e)) from None
        check_path_meta(p.meta, robot_hash, scene_hash, spawn, ctx.goal_rules(sub), region_hash, f)
        return p

    return REFERENCE_PATHS.load_current(path_file(out, ctx.layout_index, ctx.task_name, sub, init, k), load)
