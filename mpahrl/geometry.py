"""Small geometry helpers written once: angle wrapping for floats, numpy arrays and torch tensors."""

from __future__ import annotations

import math


def wrap_angle(a):
    """``a`` wrapped to [-pi, pi): a float, a numpy array or a torch tensor, same type out."""
    if isinstance(a, (int, float)):
        return (a + math.pi) % (2 * math.pi) - math.pi
    if hasattr(a, "remainder"):  # torch
        return (a + math.pi).remainder(2 * math.pi) - math.pi
    import numpy as np

    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi
