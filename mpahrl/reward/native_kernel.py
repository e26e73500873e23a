"""The fused cpu R_MP step (mp_step_cpu.c), built and loaded by :mod:`mpahrl.native`; ``None``
where no compiler is available (the tracker then runs the torch ops, which are the reference and
the gpu path).

Why a native kernel: on the cpu backend a step of about fifteen small tensor ops costs
~170 us inside an env step (each dispatch is cache-cold after the physics), 3 % of the step;
one fused call costs a few microseconds.
"""

from __future__ import annotations

import ctypes
from functools import lru_cache
from pathlib import Path

from mpahrl.native import load_kernel

_SRC = Path(__file__).with_name("mp_step_cpu.c")


@lru_cache(maxsize=1)
def mp_step_kernel():
    """The ctypes function ``mp_step`` (see mp_step_cpu.c), or None (with a warning) when it cannot be built."""
    p = ctypes.c_void_p
    return load_kernel(
        _SRC,
        "mp_step",
        [p, p, p, p, p, ctypes.c_int64, ctypes.c_int64, ctypes.c_float],
        "R_MP: the fused cpu kernel is unavailable; using torch ops (slower, same values)",
    )
