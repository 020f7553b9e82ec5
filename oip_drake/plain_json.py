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


def plain_counts(values: Any) -> list[int] | None:
    """``values`` (a 1-D array-like of whole numbers, e.g. iterations per step) as a list of ints,
    None as None: counts stay integers in the JSON, where :func:`plain` would write floats."""
    return None if values is None else [int(value) for value in values]
