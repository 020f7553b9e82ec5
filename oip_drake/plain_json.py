"""Arrays as plain JSON: the one conversion that ``results.json`` files and study records use."""

from __future__ import annotations

from typing import Any

import numpy as np


def plain(array: Any) -> Any:
    """``array`` (any array-like of numbers) as nested lists of floats, a scalar as a float, with
    every non-finite number as None, so that ``json.dump(..., allow_nan=False)`` accepts it."""
    array = np.asarray(array, dtype=float)
    if array.ndim == 0:
        return float(array) if np.isfinite(array) else None
    if array.ndim == 1:
        return [float(v) if np.isfinite(v) else None for v in array]
    return [plain(row) for row in array]
