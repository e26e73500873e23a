"""A short hash of the code that produces results: every ``.py`` file of the ``mpahrl`` and
``sims`` packages (paths and contents). Stored with resumable results, so that a run resumed
after the code changed is refused instead of mixing two versions' episodes."""

from __future__ import annotations

import hashlib
from functools import lru_cache
from pathlib import Path

PACKAGES = ("mpahrl", "sims")


@lru_cache(maxsize=1)
def source_hash() -> str:
    root = Path(__file__).resolve().parents[2]
    h = hashlib.sha256()
    for pkg in PACKAGES:
        for f in sorted((root / pkg).rglob("*.py")):
            h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:12]
