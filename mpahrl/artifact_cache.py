"""One mechanism for every cached artifact (region maps, spawn sets, reference paths): where a
kind lives, when a stored file is current, and load-or-build, with one behaviour for a stale or
damaged file: detected, reported by the kind's typed error (a ``StaleCacheError``) naming the
command that builds it, and rebuilt where building is allowed. Writers use mpahrl.atomic_io, so
a killed build leaves no partial file under a final name."""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, TypeVar

from mpahrl.atomic_io import UNREADABLE
from mpahrl.errors import StaleCacheError
from mpahrl.paths import REPO_ROOT

T = TypeVar("T")


class CacheFileMissing(FileNotFoundError):
    """No file where an artifact should be and building it is not allowed; ``reason`` and
    ``command`` as in StaleCacheError."""

    def __init__(self, reason: str, command: str) -> None:
        super().__init__(f"{reason}; build it with `{command}`")
        self.reason, self.command = reason, command


@dataclass(frozen=True)
class ArtifactKind:
    """A kind of cached file: ``name`` for messages, its default folder ``outputs/<subdir>``
    (``$<env_var>`` overrides), the ``command`` that builds it (``{layout}`` is filled in from
    the file's ``layoutNN`` folder) and the ``error`` it raises when a file is stale or damaged."""

    name: str
    env_var: str
    subdir: str
    command: str
    error: type[StaleCacheError]

    def root(self, out: Path | str | None = None) -> Path:
        if out is not None:
            return Path(out)
        return Path(os.environ.get(self.env_var, REPO_ROOT / "outputs" / self.subdir))

    def file(self, out: Path | str | None, layout: int, task: str, *parts: str) -> Path:
        """``<root>/layoutNN/<task>/<parts...>``: every kind keys its files by layout and task first."""
        return self.root(out).joinpath(f"layout{layout:02d}", task, *parts)

    def build_command(self, path: Path | str) -> str:
        found = re.search(r"layout(\d+)", str(path))
        return self.command.format(layout=int(found.group(1)) if found else "N")

    def stale(self, path: Path | str, what: str) -> StaleCacheError:
        return self.error(f"{path}: {self.name} {what}", self.build_command(path))

    def check(self, path: Path | str, meta: dict[str, Any], want: dict[str, Any]) -> None:
        """Raise the kind's error naming the first field of ``want`` that ``meta`` does not match."""
        for key, value in want.items():
            if meta.get(key) != value:
                have = str(meta.get(key))
                raise self.stale(path, f"{key} is {have[:16]!r}, expected {str(value)[:16]!r}")

    def read(self, path: Path | str, load: Callable[[Path], T]) -> T:
        """``load(path)``, with a damaged file (cut short, garbled) turned into the kind's error."""
        try:
            return load(Path(path))
        except StaleCacheError as e:
            if e.command is None:  # the loader knows why, the kind knows the command
                raise self.error(e.reason, self.build_command(path)) from None
            raise
        except UNREADABLE as e:
            raise self.stale(path, f"file is not a readable {self.name} ({type(e).__name__}: {e})") from None

    def load_current(self, path: Path | str, load: Callable[[Path], T]) -> T | None:
        """The stored artifact when present and current, else None (missing, stale or damaged)."""
        if not Path(path).is_file():
            return None
        try:
            return self.read(path, load)
        except StaleCacheError:
            return None

    def load_or_build(
        self,
        path: Path | str,
        load: Callable[[Path], T],
        build: Callable[[], T],
        save: Callable[[Path, T], None],
        allow_build: bool = True,
    ) -> T:
        """The stored artifact when current; else built and saved (``allow_build``), or the kind's
        error (stale, damaged) / FileNotFoundError (missing), both naming the build command."""
        path = Path(path)
        if path.is_file():
            try:
                return self.read(path, load)
            except StaleCacheError:
                if not allow_build:
                    raise
        elif not allow_build:
            raise CacheFileMissing(f"no {self.name} at {path}", self.build_command(path))
        value = build()
        save(path, value)
        return value
