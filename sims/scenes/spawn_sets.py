"""Stored spawn sets: the robot start poses of one (layout, task, subtask, init mode), drawn
once (seeded by what they are for), validated (collision-free in the Drake twin, connected to
the region goal) and stored with the robot-model and scene hashes, so that every episode,
every worker and ``mpahrl build-paths`` reuse the same starts.

Format ``mpahrl-spawns/3`` (npz; 3: Open / Close in front boxes): ``poses`` (n, 3) base x, y, yaw; ``meta`` JSON with the
hashes, the seed, the init mode and the key. A cached artifact (mpahrl.artifact_cache): a file
whose hashes differ from the current robot and scene, or a damaged one, is rebuilt
(``build=True``) or refused with :class:`StaleSpawnSetError`.
"""

from __future__ import annotations

import json
import zlib
from pathlib import Path

import numpy as np

from mpahrl import atomic_io
from mpahrl.artifact_cache import ArtifactKind
from mpahrl.errors import StaleCacheError

FORMAT = "mpahrl-spawns/3"


class StaleSpawnSetError(StaleCacheError):
    """A stored spawn set was drawn for another robot model, scene state, size or seed."""


SPAWN_SETS = ArtifactKind(
    "spawn set", "MPAHRL_SPAWN_DIR", "spawns", "mpahrl build-spawns --layout {layout}", StaleSpawnSetError
)


def spawn_seed(layout: int, task: str, index: int, init: str, seed: int) -> int:
    """A seed that depends on what the spawns are for (stable across runs and machines); the
    challenging set shares the standard set's stream (its poses are the standard ones turned by pi)."""
    stream = "standard" if init == "challenging" else init
    return zlib.crc32(f"{layout}/{task}/{index}/{stream}/{seed}".encode())


def spawn_set_path(out: Path | str | None, layout: int, task: str, sub, init: str, seed: int = 0) -> Path:
    """Each spawn seed has its own file (training on set 0 and evaluating on held-out set 1 of
    the same layout must not overwrite each other); set 0 keeps the plain name."""
    tail = f"_s{seed}" if seed else ""
    variant = getattr(sub.target, "variant", "") if sub.target is not None else ""
    head = f"{sub.index:02d}_{sub.type}" + (f"_{variant}" if variant else "")
    return SPAWN_SETS.file(out, layout, task, f"{head}_{init}{tail}.npz")


def load_spawn_set(
    path: Path | str, robot_hash: str, scene_hash: str, n: int, seed: int, region_hash: str
) -> np.ndarray:
    """The stored spawns at ``path`` when drawn for this robot model, start state, region
    (``RegionGoal.digest``: the hand-off spawns come from it), size and seed; else
    StaleSpawnSetError (also for a damaged file)."""

    def load(p: Path) -> np.ndarray:
        with np.load(p, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            poses = z["poses"]
        want = {"format": FORMAT, "robot_hash": robot_hash, "scene_hash": scene_hash}
        SPAWN_SETS.check(p, meta, {**want, "region_hash": region_hash, "n": n, "seed": seed})
        return poses

    return SPAWN_SETS.read(path, load)


def load_or_build_spawns(
    ctx, sub, init: str, n: int, region, out: Path | str | None = None, seed: int = 0, build: bool = True
) -> np.ndarray:
    """(n, 3) spawns of ``sub`` for ``init``: the stored set when current, else drawn and stored."""
    from mpahrl.region_goal.storage import robot_model_hash

    ctx.set_state(sub)
    robot_hash, scene_hash = robot_model_hash(), ctx.twin.scene_fingerprint()
    s = spawn_seed(ctx.layout_index, ctx.task_name, sub.index, init, seed)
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

    def save(path: Path, poses: np.ndarray) -> None:
        with atomic_io.atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, poses=poses, meta=np.array(json.dumps(meta, sort_keys=True)))

    return SPAWN_SETS.load_or_build(
        spawn_set_path(out, ctx.layout_index, ctx.task_name, sub, init, seed),
        lambda p: load_spawn_set(p, robot_hash, scene_hash, n, s, region.digest()),
        lambda: ctx.spawns(sub, init, n, np.random.default_rng(s), region),
        save,
        allow_build=build,
    )
