"""The fused cpu R_MP step (mp_step_cpu.c): compiled once per source version with the system C
compiler into the user cache, loaded with ctypes, and ``None`` where no compiler is available
(the tracker then runs the torch ops, which are the reference and the gpu path).

Why a native kernel: on the cpu backend a step of about fifteen small tensor ops costs
~170 us inside an env step (each dispatch is cache-cold after the physics), 3 % of the step;
one fused call costs a few microseconds.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from functools import lru_cache
from pathlib import Path

_SRC = Path(__file__).with_name("mp_step_cpu.c")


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


@lru_cache(maxsize=1)
def mp_step_kernel():
    """The ctypes function ``mp_step`` (see mp_step_cpu.c), or None (with a warning) when it cannot be built."""
    digest = hashlib.sha256(_SRC.read_bytes()).hexdigest()[:16]
    lib = cache_dir() / f"mp_step_cpu_{digest}.so"
    try:
        if not lib.exists():
            _build(_SRC, lib)
        fn = ctypes.CDLL(str(lib)).mp_step
    except (OSError, RuntimeError) as e:
        warnings.warn(
            f"R_MP: the fused cpu kernel is unavailable ({e}); using torch ops (slower, same values)",
            RuntimeWarning,
            stacklevel=2,
        )
        return None
    p = ctypes.c_void_p
    fn.argtypes = [p, p, p, p, p, ctypes.c_int64, ctypes.c_int64, ctypes.c_float]
    fn.restype = None
    return fn
