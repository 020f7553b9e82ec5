"""Argument checks shared by the public constructors and solvers: errors name the argument."""

from __future__ import annotations

import numpy as np

#: Noise seeds are a numeric parameter (a float) of the noise system's Context, exact below 2**52.
SEED_LIMIT = 2**52


def float_vector(value, size: int, name: str) -> np.ndarray:
    """``value`` as a new 1-D float array of ``size`` numbers (NaN and inf allowed), else a
    ValueError naming ``name``."""
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected {size} numbers, got {value!r}") from None
    if array.shape != (size,):
        raise ValueError(f"{name}: expected {size} numbers (a 1-D array), got shape {array.shape}")
    return array


def finite_vector(value, size: int, name: str) -> np.ndarray:
    """``value`` as a float vector of ``size`` finite numbers, else a ValueError naming ``name``."""
    array = float_vector(value, size, name)
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: expected finite numbers, got {array.tolist()}")
    return array


def positive_number(value, name: str, allow_zero: bool = False) -> float:
    """``value`` as a finite float > 0 (>= 0 with ``allow_zero``), else a ValueError naming ``name``."""
    expected = "a number >= 0" if allow_zero else "a positive number"
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name}: expected {expected}, got {value!r}")
    number = float(value)
    if not np.isfinite(number) or number < 0 or (number == 0 and not allow_zero):
        raise ValueError(f"{name}: expected {expected}, got {value!r}")
    return number


def positive_numbers(value, size: int, name: str, entry: str = "entry") -> np.ndarray:
    """``value`` (one positive number, also as a one-element list, or ``size`` of them) as
    ``size`` finite floats > 0, else a ValueError naming ``name``; ``entry`` says what each of
    the ``size`` numbers belongs to (the message's "one per ...")."""
    expected = (
        f"{name}: expected a positive number or {size} positive numbers (one per {entry}), got {value!r}"
    )
    if is_real(value):
        numbers = np.full(size, float(value))
    else:
        array = np.asarray(value) if isinstance(value, (list, tuple, np.ndarray)) else None
        if array is None or array.dtype.kind not in "iuf" or array.ndim != 1 or array.size not in (1, size):
            raise ValueError(expected)
        numbers = np.full(size, float(array[0])) if array.size == 1 else array.astype(float)
    if not (np.all(np.isfinite(numbers)) and np.all(numbers > 0)):
        raise ValueError(expected)
    return numbers


def check_seed(seed, name: str = "seed") -> None:
    """ValueError naming ``name`` unless ``seed`` is an integer in [0, :data:`SEED_LIMIT`)."""
    if not (isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) and 0 <= seed < SEED_LIMIT):
        raise ValueError(f"{name}: expected an integer in [0, 2**52), got {seed!r}")


def is_real(value) -> bool:
    """Whether ``value`` is a real number (Python or numpy; not a bool)."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


def is_count(value) -> bool:
    """Whether ``value`` is an integer >= 1 (Python or numpy; not a bool)."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= 1


def parses_as_float(text: str) -> bool:
    """Whether ``text`` is a number Python's ``float`` reads (e.g. "1.5", "-2e-3", "nan")."""
    try:
        float(text)
    except ValueError:
        return False
    return True
