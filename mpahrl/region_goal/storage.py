"""Region-goal maps on disk: one ``.npz`` per (layout, task, subtask, target), versioned and
hash-checked, written atomically.

Format ``mpahrl-region/2`` (numpy ``.npz``):

* ``mask``: the (n, n, n_yaw) membership grid, bit-packed (``np.packbits``, C order);
* ``q``: (M, 15) float32 confirmed configurations of the members (SAPIEN joint order);
* ``meta``: a JSON string with ``format``, ``grid`` (center, half_size, res, n_yaw),
  ``build`` (the RegionBuildConfig), ``robot_hash`` (generated Drake Fetch), ``scene_hash``
  (every scene geometry and its pose at the subtask's start state, articulations included),
  ``target``, ``key`` (layout/task/subtask), ``n_poses``, ``reason`` and build ``seconds``.

Loading a map whose robot or scene hash differs from the current one raises
:class:`StaleRegionMapError`: a cached map is never silently reused for another model.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from mpahrl import atomic_io
from mpahrl.atomic_io import UNREADABLE
from mpahrl.errors import StaleCacheError
from mpahrl.region_goal.region import RegionGoal, RegionGrid

FORMAT = "mpahrl-region/2"
"""2: membership under the palm rule (the palm may not lie deeper than 5 mm in the target)."""


class StaleRegionMapError(StaleCacheError):
    """A stored region map was built for another robot model, scene or format."""


def robot_model_hash() -> str:
    """SHA-256 of the generated Drake Fetch (URDF + collision meshes, via its manifest)."""
    from mpahrl.paths import DRAKE_FETCH_MANIFEST
    from mpahrl.robot.drake_export import require_current_model

    require_current_model()
    files = json.loads(DRAKE_FETCH_MANIFEST.read_text())["files"]
    relevant = {
        k: v for k, v in files.items() if k == "fetch.urdf" or k == "fetch.srdf" or k.startswith("meshes/collision/")
    }
    return hashlib.sha256(json.dumps(relevant, sort_keys=True).encode()).hexdigest()


def save_region(path: Path | str, region: RegionGoal, robot_hash: str, scene_hash: str, key: dict[str, Any]) -> None:
    meta = {
        "format": FORMAT,
        "grid": region.grid.to_dict(),
        "build": region.meta.get("config", {}),
        "robot_hash": robot_hash,
        "scene_hash": scene_hash,
        "target": region.target,
        "key": key,
        "n_poses": region.n_poses,
        "reason": region.reason,
        "seconds": region.meta.get("seconds", {}),
        "n_candidates": region.meta.get("n_candidates"),
        "n_drake_checks": region.meta.get("n_drake_checks"),
    }
    with atomic_io.atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(
                f,
                mask=np.packbits(region.mask.ravel()),
                q=region.q.astype(np.float32),
                meta=np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8),
            )


def read_meta(path: Path | str) -> dict[str, Any]:
    try:
        with np.load(path) as z:
            return json.loads(bytes(z["meta"]).decode())
    except UNREADABLE as e:  # (json.JSONDecodeError is a ValueError)
        raise StaleRegionMapError(f"{path}: not a readable region map ({type(e).__name__}: {e})") from None


def load_region(
    path: Path | str,
    robot_hash: str | None = None,
    scene_hash: str | None = None,
    build_config: dict[str, Any] | None = None,
    target: dict[str, Any] | None = None,
) -> RegionGoal:
    """Load a map; with hashes given, refuse one built for another robot model or scene, with
    ``build_config`` (``asdict(RegionBuildConfig)``) one built with other parameters, and with
    ``target`` (``builder.target_record``) one built for another IK target (another grasp). The error says why; the artifact cache
    that reads the map (sims.scenes.region_cache) adds the command that rebuilds it."""
    path = Path(path)
    if not path.is_file():
        raise StaleRegionMapError(f"region map not found: {path}")
    meta = read_meta(path)
    if meta.get("format") != FORMAT:
        raise StaleRegionMapError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r}")
    for name, want in (("robot_hash", robot_hash), ("scene_hash", scene_hash)):
        if want is not None and meta.get(name) != want:
            raise StaleRegionMapError(
                f"{path} was built for a different {'robot model' if name == 'robot_hash' else 'scene or articulation state'} "
                f"({name} {str(meta.get(name))[:12]}... != current {want[:12]}...)"
            )
    if build_config is not None:
        want = json.loads(json.dumps(build_config, sort_keys=True))
        if meta.get("build") != want:
            diff = sorted(
                k for k in set(want) | set(meta.get("build", {})) if meta.get("build", {}).get(k) != want.get(k)
            )
            raise StaleRegionMapError(f"{path} was built with other region-builder parameters ({', '.join(diff)})")
    if target is not None and meta.get("target") != json.loads(json.dumps(target, sort_keys=True)):
        raise StaleRegionMapError(
            f"{path} was built for another target ({meta.get('target', {}).get('name')} at "
            f"{meta.get('target', {}).get('position')} != {target.get('name')} at {target.get('position')}, or "
            "other approach families)"
        )
    g = meta["grid"]
    grid = RegionGrid(tuple(g["center"]), g["half_size"], g["res"], g["n_yaw"])
    try:
        with np.load(path) as z:
            n = grid.n_xy * grid.n_xy * grid.n_yaw
            mask = np.unpackbits(z["mask"])[:n].astype(bool).reshape(grid.n_xy, grid.n_xy, grid.n_yaw)
            q = z["q"]
    except UNREADABLE as e:
        raise StaleRegionMapError(f"{path}: not a readable region map ({type(e).__name__}: {e})") from None
    if int(mask.sum()) != len(q) or int(mask.sum()) != meta["n_poses"]:
        raise StaleRegionMapError(f"{path}: {int(mask.sum())} members but {len(q)} configurations")
    return RegionGoal(grid, mask, q, meta["target"], meta.get("reason", ""), {"stored": meta})
