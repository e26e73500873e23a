"""Where the offline reference paths of the embedded scenes live (``mpahrl build-paths``) and
how a stored one is accepted: its robot-model hash, scene hash (the subtask's start state) and
spawn must all match, or it is stale and never reused."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mpahrl.atomic_io import UNREADABLE
from mpahrl.errors import MpahrlError
from mpahrl.paths import REPO_ROOT

DEFAULT_PATH_DIR = Path(os.environ.get("MPAHRL_PATH_DIR", REPO_ROOT / "outputs" / "reference_paths"))


class StalePathError(MpahrlError):
    """A cached reference path was planned for another robot model, scene state or spawn."""


def path_file(out: Path | str, layout: int, task: str, sub, init: str, k: int) -> Path:
    """``<out>/layoutNN/<task>/<II>_<type>/<init>/<kkk>.npz``: path of spawn k of the spawn set."""
    return Path(out) / f"layout{layout:02d}" / task / f"{sub.index:02d}_{sub.type}" / init / f"{k:03d}.npz"


def check_path_meta(
    meta: dict, robot_hash: str, scene_hash: str, spawn, goal_rules: tuple[str, ...], region_hash: str
) -> None:
    """Raise StalePathError unless the path was planned for this robot model, scene state,
    spawn and region (``RegionGoal.digest``: its goals are the region's members), to a goal set
    named in ``goal_rules`` (paths stored before goal rules existed went to every region
    member: "region")."""
    if meta.get("robot_hash") != robot_hash:
        raise StalePathError("reference path was planned for another robot model; rebuild with `mpahrl build-paths`")
    if meta.get("scene_hash") != scene_hash:
        raise StalePathError("reference path was planned for another scene state; rebuild with `mpahrl build-paths`")
    if meta.get("region_hash") != region_hash:
        raise StalePathError("reference path was planned to another region goal; rebuild with `mpahrl build-paths`")
    if not np.allclose(meta.get("spawn", []), spawn, atol=1e-9):
        raise StalePathError("reference path starts from another spawn; rebuild with `mpahrl build-paths`")
    if meta.get("goals", "region") not in goal_rules:
        raise StalePathError(
            f"reference path was planned to the goal set {meta.get('goals', 'region')!r}, not to "
            f"{' or '.join(map(repr, goal_rules))}; rebuild with `mpahrl build-paths`"
        )


def load_cached_path(
    out: Path | str, ctx, sub, init: str, k: int, spawn, robot_hash: str, scene_hash: str, region_hash: str
):
    """The stored ReferencePath of spawn k when it exists and is current, else None.
    ``scene_hash``: the twin's fingerprint at the subtask's start state; ``region_hash``: the
    digest of the region it goes to."""
    from mpahrl.planning.reference_path import PlanningError, ReferencePath

    f = path_file(out, ctx.layout_index, ctx.task_name, sub, init, k)
    if not f.is_file():
        return None
    try:
        p = ReferencePath.load(f)
        check_path_meta(p.meta, robot_hash, scene_hash, spawn, ctx.goal_rules(sub), region_hash)
        return p
    except (StalePathError, PlanningError, *UNREADABLE):
        return None
