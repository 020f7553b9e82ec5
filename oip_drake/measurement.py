"""Measurement models: which entries of the agent's state the estimator observes.

A measurement is a selection of state entries, y = S x. The filter then uses C = S dx/dtheta
and an R of the measurement's size. Named selections: ``"full"`` (the whole state),
``"position"`` (the model's position entries) and ``"xy"`` (the first two position entries).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from oip_drake.model import ControlModel

MEASUREMENT_NAMES = ("full", "position", "xy")


def measurement_indices(model: ControlModel, spec: str | Sequence[int] | None) -> tuple[int, ...]:
    """The state indices of ``model`` measured by ``spec``: a name of :data:`MEASUREMENT_NAMES`,
    a sequence of distinct state indices, a comma-separated string of them ("0,1,2"), or None
    (the full state). Raises ValueError naming ``measurement``."""
    n = model.state_size
    if spec is None or (isinstance(spec, str) and spec == "full"):
        return tuple(range(n))
    if isinstance(spec, str):
        positions = tuple(int(i) for i in model.position_state_indices)
        if spec == "position" and positions:
            return positions
        if spec == "xy" and len(positions) >= 2:
            return positions[:2]
        if spec in ("position", "xy"):
            raise ValueError(
                f"measurement: {spec!r} needs {'2' if spec == 'xy' else 'some'} position entries, and model "
                f"{model.name!r} has {len(positions)}; give the measured state indices instead"
            )
        try:
            spec = [int(item) for item in spec.split(",")]
        except ValueError:
            raise ValueError(
                f"measurement: expected one of {MEASUREMENT_NAMES} or comma-separated state indices, "
                f"got {spec!r}"
            ) from None
    try:
        items = list(spec)
    except TypeError:
        raise ValueError(
            f"measurement: expected a name or a sequence of state indices, got {spec!r}"
        ) from None
    if not items:
        raise ValueError("measurement: expected at least one state index")
    indices = []
    for item in items:
        if isinstance(item, bool) or not isinstance(item, (int, np.integer)):
            raise ValueError(f"measurement: expected integer state indices, got {item!r}")
        if not 0 <= item < n:
            raise ValueError(f"measurement: state index {item} is outside 0..{n - 1}")
        indices.append(int(item))
    if len(set(indices)) != len(indices):
        raise ValueError(f"measurement: state indices must be distinct, got {indices}")
    return tuple(indices)


def selection_matrix(indices: Sequence[int], state_size: int) -> np.ndarray:
    """S (len(indices) x state_size), the rows of the identity that pick the measured entries."""
    return np.eye(state_size)[list(indices)]


def on_measured_entries(
    block: np.ndarray, indices: Sequence[int], size: int, unmeasured_variance: float | np.ndarray = 0.0
) -> np.ndarray:
    """The ``size`` x ``size`` covariance of the state that holds ``block`` (a covariance of the
    measured entries ``indices``) on those rows and columns, ``unmeasured_variance`` (one number,
    or one per state entry) on the other diagonal entries and 0 elsewhere."""
    matrix = np.diag(np.broadcast_to(np.asarray(unmeasured_variance, dtype=float), (size,)).copy())
    matrix[np.ix_(indices, indices)] = block
    return matrix
