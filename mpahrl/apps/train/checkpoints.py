"""Training checkpoints: a folder per checkpoint, written whole or not at all.

``<run>/checkpoints/step_000050000/`` holds ``model.zip`` (SB3), ``vecnormalize.pkl`` (the
observation statistics, when used), optionally ``replay_buffer.pkl`` (SAC), ``config.yaml``
(the run's resolved config) and ``meta.json`` (step, algo, the robot / scene / spawn hashes of
every layout, eval results). The folder is filled under a hidden temporary name and renamed
into place, then ``latest.json`` is replaced atomically; a run killed at any moment leaves
the previous checkpoint intact and ``--resume`` continues from it (partial folders are
removed). ``<run>/best/`` is the checkpoint with the highest eval success so far.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import tempfile
from dataclasses import dataclass
from pathlib import Path

from mpahrl.atomic_io import write_json
from mpahrl.errors import MpahrlError

MODEL, VECNORM, REPLAY, META, CONFIG = "model.zip", "vecnormalize.pkl", "replay_buffer.pkl", "meta.json", "config.yaml"
PARTIAL_PREFIX = ".partial-"
KILL_ENV = "MPAHRL_TEST_KILL_IN_CHECKPOINT"
"""Test hook: when set to K, the K-th checkpoint write of this process kills the process with
SIGKILL after the model is written and before the folder is renamed (a kill mid-write)."""


class CheckpointError(MpahrlError):
    """A run folder or checkpoint is missing or unreadable."""


@dataclass(frozen=True)
class Checkpoint:
    path: Path
    step: int
    meta: dict

    @property
    def model(self) -> Path:
        return self.path / MODEL

    @property
    def vecnormalize(self) -> Path | None:
        p = self.path / VECNORM
        return p if p.is_file() else None

    @property
    def replay_buffer(self) -> Path | None:
        p = self.path / REPLAY
        return p if p.is_file() else None


_writes = 0


def save_checkpoint(dest: Path, model, vecnorm, meta: dict, config_yaml: str, replay: bool = False) -> Checkpoint:
    """Write a complete checkpoint folder at ``dest`` (replacing one there) atomically."""
    global _writes
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=PARTIAL_PREFIX + dest.name + ".", dir=dest.parent))
    try:
        model.save(tmp / MODEL)
        _writes += 1
        if os.environ.get(KILL_ENV) == str(_writes):
            os.kill(os.getpid(), signal.SIGKILL)
        if vecnorm is not None:
            vecnorm.save(str(tmp / VECNORM))
        if replay and hasattr(model, "save_replay_buffer"):
            model.save_replay_buffer(tmp / REPLAY)
        (tmp / CONFIG).write_text(config_yaml)
        (tmp / META).write_text(json.dumps(meta, indent=2, sort_keys=True, default=float) + "\n")
        os.chmod(tmp, 0o755)
        old = None
        if dest.exists():
            old = dest.parent / f"{PARTIAL_PREFIX}old-{dest.name}"
            shutil.rmtree(old, ignore_errors=True)
            os.replace(dest, old)
        os.replace(tmp, dest)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return Checkpoint(dest, int(meta["step"]), meta)


def read_checkpoint(path: Path | str) -> Checkpoint:
    """A checkpoint folder, or a run folder (its best checkpoint, else its latest one)."""
    path = Path(path)
    if (path / META).is_file() and (path / MODEL).is_file():
        meta = json.loads((path / META).read_text())
        return Checkpoint(path, int(meta["step"]), meta)
    if path.is_dir() and (path / "config.yaml").is_file():
        for cand in (path / "best",):
            if (cand / META).is_file():
                return read_checkpoint(cand)
        latest = latest_checkpoint(path)
        if latest is not None:
            return latest
        raise CheckpointError(f"run folder {path} has no checkpoint yet")
    raise CheckpointError(
        f"{path} is neither a checkpoint folder (with {MODEL} and {META}) nor a run folder (with config.yaml)"
    )


def checkpoint_dir(run: Path) -> Path:
    return Path(run) / "checkpoints"


def periodic_checkpoints(run: Path) -> list[Checkpoint]:
    """The complete periodic checkpoints of a run, oldest first (partial folders are ignored)."""
    out = []
    d = checkpoint_dir(run)
    if not d.is_dir():
        return out
    for p in sorted(d.glob("step_*")):
        try:
            out.append(read_checkpoint(p))
        except (CheckpointError, OSError, ValueError, KeyError):
            continue
    return sorted(out, key=lambda c: c.step)


def latest_checkpoint(run: Path) -> Checkpoint | None:
    cps = periodic_checkpoints(run)
    return cps[-1] if cps else None


def remove_partial(run: Path) -> int:
    """Delete the half-written folders a killed run left; return how many."""
    n = 0
    for parent in (checkpoint_dir(run), Path(run)):
        if parent.is_dir():
            for p in parent.glob(PARTIAL_PREFIX + "*"):
                shutil.rmtree(p, ignore_errors=True)
                n += 1
    return n


def prune(run: Path, keep: int) -> None:
    for c in periodic_checkpoints(run)[:-keep] if keep > 0 else []:
        shutil.rmtree(c.path, ignore_errors=True)


def write_latest(run: Path, cp: Checkpoint) -> None:
    write_json(checkpoint_dir(run) / "latest.json", {"dir": cp.path.name, "step": cp.step})
