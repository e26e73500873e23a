"""Small C kernels compiled at first use: each source is built once per content hash with the
system C compiler into the user cache and loaded with ctypes. Where no compiler is available a
kernel is ``None`` (with a warning) and its caller runs the numpy / torch code, which is the
reference the kernel is tested against (setup: tools/setup_cc.sh installs gcc)."""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path


def cache_dir() -> Path:
    """Where compiled kernels live: $MPAHRL_CACHE, else $XDG_CACHE_HOME/mpahrl, else ~/.cache/mpahrl."""
    root = os.environ.get("MPAHRL_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "mpahrl"
    )
    return Path(root) / "native"


def _build(src: Path, out: Path) -> None:
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if not cc:
        raise RuntimeError("no C compiler found (set CC or install gcc)")
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=out.parent)
    os.close(fd)
    try:
        r = subprocess.run(
            [cc, "-O2", "-std=c99", "-shared", "-fPIC", str(src), "-o", tmp, "-lm"], capture_output=True, text=True
        )
        if r.returncode != 0:
            raise RuntimeError(f"{cc} failed: {r.stderr.strip()[:500]}")
        os.replace(tmp, out)  # atomic: a concurrent process sees the old file or the whole new one
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def load_kernel(src: Path, symbol: str, argtypes: list, unavailable: str):
    """The ctypes function ``symbol`` of the C file ``src`` (``restype`` None), or None with a
    RuntimeWarning ``"<unavailable> (<why>)"`` when it cannot be built or loaded."""
    digest = hashlib.sha256(src.read_bytes()).hexdigest()[:16]
    lib = cache_dir() / f"{src.stem}_{digest}.so"
    try:
        if not lib.exists():
            _build(src, lib)
        fn = getattr(ctypes.CDLL(str(lib)), symbol)
    except (OSError, RuntimeError, AttributeError) as e:
        warnings.warn(f"{unavailable} ({e})", RuntimeWarning, stacklevel=3)
        return None
    fn.argtypes = argtypes
    fn.restype = None
    return fn
