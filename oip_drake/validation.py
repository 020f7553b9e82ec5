"""Argument checks shared by the public constructors and solvers: errors name the argument."""

from __future__ import annotations

import numpy as np


def finite_vector(value, size: int, name: str) -> np.ndarray:
    """``value`` as a float vector of ``size`` finite numbers, else a ValueError naming ``name``."""
    try:
        array = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected {size} numbers, got {value!r}") from None
    if array.shape != (size,):
        raise ValueError(f"{name}: expected {size} numbers, got {array.shape[0]}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: expected finite numbers, got {array.tolist()}")
    return array
