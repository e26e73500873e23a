"""G_r's compiled proofs (proofs_cpu.c: the free proof of free_proof.py and the ball test of
ball_test.py), built and loaded by :mod:`mpahrl.native`: one source, one ctypes function per
proof, or None (with a warning) where no C compiler is available and numpy runs instead."""

from __future__ import annotations

import ctypes
from functools import lru_cache
from pathlib import Path

from mpahrl.native import load_kernel

_SRC = Path(__file__).with_name("proofs_cpu.c")
_P, _I = ctypes.c_void_p, ctypes.c_int64
_SIGNATURES = {
    "proven_free": ("free proof", [_I, _P, _P, _P, _I, *[_P] * 7, _I, _P, _I, *[_P] * 9, _I, _P]),
    "ball_test": ("ball test", [_I, *[_P] * 5, _I, *[_P] * 9]),
}
"""symbol -> (what it is, for the warning; ctypes argument types, as proofs_cpu.c declares them)."""


@lru_cache(maxsize=None)
def proof_kernel(symbol: str):
    """The ctypes function ``symbol`` of proofs_cpu.c (``proven_free`` or ``ball_test``), or None."""
    what, argtypes = _SIGNATURES[symbol]
    return load_kernel(
        _SRC, symbol, argtypes, f"G_r: the compiled {what} is unavailable; using numpy (slower, the same verdicts)"
    )
