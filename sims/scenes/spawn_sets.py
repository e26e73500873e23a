"""Stored spawn sets: the robot start poses of one (layout, task, subtask, init mode), drawn
once (seeded by what they are for), validated (collision-free in the Drake twin, connected to
the region goal) and stored with the robot-model and scene hashes, so that every episode,
every worker and ``mpahrl build-paths`` reuse the same starts.

Format ``mpahrl-spawns/1`` (npz): ``poses`` (n, 3) base x, y, yaw; ``meta`` JSON with the
hashes, the seed, the init mode and the key. A file whose hashes differ from the current
robot and scene is rebuilt (``build=True``) or refused with :class:`StaleSpawnSetError`.
"""

from __future__ import annotations

import json
import os
import zlib
from pathlib import Path

import numpy as np

from mpahrl import atomic_io
from mpahrl.atomic_io import UNREADABLE
from mpahrl.errors import MpahrlError
from mpahrl.paths import REPO_ROOT

FORMAT = "mpahrl-spawns/2"
DEFAULT_SPAWN_DIR = Path(os.environ.get("MPAHRL_SPAWN_DIR", REPO_ROOT / "outputs" / "spawns"))


class StaleSpawnSetError(MpahrlError):
    """A stored spawn set was drawn for another robot model, scene state, size or seed."""


def spawn_seed(layout: int, task: str, index: int, init: str, seed: int) -> int:
    """A seed that depends on what the spawns are for (stable across runs and machines); the
    challenging set shares the standard set's stream (its poses are the standard ones turned by pi)."""
    stream = "standard" if init == "challenging" else init
    return zlib.crc32(f"{layout}/{task}/{index}/{stream}/{seed}".encode())


def spawn_set_path(out: Path | str, layout: int, task: str, sub, init: str, seed: int = 0) -> Path:
    """Each spawn seed has its own file (training on set 0 and evaluating on held-out set 1 of
    the same layout must not overwrite each other); set 0 keeps the plain name."""
    tail = f"_s{seed}" if seed else ""
    return Path(out) / f"layout{layout:02d}" / task / f"{sub.index:02d}_{sub.type}_{init}{tail}.npz"


def load_spawn_set(
    path: Path | str, robot_hash: str, scene_hash: str, n: int, seed: int, region_hash: str
) -> np.ndarray:
    """The stored spawns at ``path`` when drawn for this robot model, start state, region
    (``RegionGoal.digest``: the hand-off spawns come from it), size and seed; else
    StaleSpawnSetError."""
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            poses = z["poses"]
    except UNREADABLE as e:
        raise StaleSpawnSetError(f"{path}: unreadable spawn set ({e}); rebuild it with `mpahrl build-spawns`") from None
    for k, want in (
        ("format", FORMAT),
        ("robot_hash", robot_hash),
        ("scene_hash", scene_hash),
        ("region_hash", region_hash),
        ("n", n),
        ("seed", seed),
    ):
        if meta.get(k) != want:
            raise StaleSpawnSetError(
                f"{path}: spawn set {k} is {meta.get(k)!r}, expected {want!r}; rebuild it with `mpahrl build-spawns`"
            )
    return poses


def load_or_build_spawns(
    ctx, sub, init: str, n: int, region, out: Path | str | None = None, seed: int = 0, build: bool = True
) -> np.ndarray:
    """(n, 3) spawns of ``sub`` for ``init``: the stored set when current, else drawn and stored."""
    from mpahrl.region_goal.storage import robot_model_hash

    path = spawn_set_path(out or DEFAULT_SPAWN_DIR, ctx.layout_index, ctx.task_name, sub, init, seed)
    ctx.set_state(sub)
    robot_hash, scene_hash = robot_model_hash(), ctx.twin.scene_fingerprint()
    s = spawn_seed(ctx.layout_index, ctx.task_name, sub.index, init, seed)
    if path.is_file():
        try:
            return load_spawn_set(path, robot_hash, scene_hash, n, s, region.digest())
        except StaleSpawnSetError:
            if not build:
                raise
    elif not build:
        raise FileNotFoundError(
            f"no spawn set at {path}; build it with `mpahrl build-spawns --layout {ctx.layout_index}`"
        )
    poses = ctx.spawns(sub, init, n, np.random.default_rng(s), region)
    meta = {
        "format": FORMAT,
        "robot_hash": robot_hash,
        "scene_hash": scene_hash,
        "region_hash": region.digest(),
        "n": n,
        "seed": s,
        "init": init,
        "layout": ctx.layout_index,
        "task": ctx.task_name,
        "subtask_index": sub.index,
        "subtask": sub.type,
    }
    with atomic_io.atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, poses=poses, meta=np.array(json.dumps(meta, sort_keys=True)))
    return poses
