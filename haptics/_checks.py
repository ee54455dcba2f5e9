"""Argument checks shared by the haptics functions: each error names the function and field."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt


def finite(where: str, name: str, value: float) -> float:
    """Returns `value` or raises ValueError when it is NaN or infinite."""
    if not math.isfinite(value):
        raise ValueError(f"{where}: {name} must be finite, got {value}")
    return value


def positive(where: str, name: str, value: float) -> float:
    """Returns `value` or raises ValueError unless it is finite and > 0."""
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{where}: {name} must be > 0, got {value}")
    return value


def non_negative(where: str, name: str, value: float) -> float:
    """Returns `value` or raises ValueError unless it is finite and >= 0."""
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"{where}: {name} must be >= 0, got {value}")
    return value


def finite_vector(
    where: str, name: str, value: npt.NDArray[np.float64], size: int = 3
) -> npt.NDArray[np.float64]:
    """Returns `value` or raises ValueError unless it is a finite vector of `size` entries.

    One dot product checks every entry (NaN and inf propagate); it also refuses entries beyond
    1e154, which no physical quantity here reaches. Four times cheaper than np.isfinite().all().
    """
    if value.shape != (size,) or not math.isfinite(float(value @ value)):
        raise ValueError(f"{where}: {name} must be a finite ({size},) vector, got {value!r}")
    return value
