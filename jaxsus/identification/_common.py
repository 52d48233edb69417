"""What every estimator shares: argument checks and the plate layout of the arrays.

Plates are a one-hot (P, N) matrix over the readings, so that a padded and masked
batch of tests (bootstrap, Monte Carlo) runs through one vmapped kernel.
"""

from __future__ import annotations

import numpy as np

from .._validate import JaxsusError
from .plate_test import PlateTest
from .result import IDENTIFY_METHODS


def plate_layout(test: PlateTest) -> tuple[np.ndarray, np.ndarray]:
    """(plate radii, shape (P,); one-hot plate membership of the readings, shape (P, N))."""
    radii = test.plate_radii
    idx = test.plate_index
    onehot = (idx[None, :] == np.arange(len(radii))[:, None]).astype(np.float64)
    return radii, onehot


def check_test(test) -> PlateTest:
    if not isinstance(test, PlateTest):
        raise JaxsusError(
            f"expected a PlateTest (see jaxsus.read_plate_test), got {type(test).__name__}"
        )
    return test


def check_method(method: str) -> str:
    if method not in IDENTIFY_METHODS:
        raise JaxsusError(f"method must be one of {', '.join(IDENTIFY_METHODS)}, got {method!r}")
    return method


def check_level(level) -> float:
    try:
        level = float(level)
    except (TypeError, ValueError):
        raise JaxsusError("confidence level must be a number in (0, 1)") from None
    if not 0 < level < 1:
        raise JaxsusError(f"confidence level must be in (0, 1), got {level:g}")
    return level


def check_residual(residual: str) -> bool:
    """True for relative residuals."""
    if residual not in ("absolute", "relative"):
        raise JaxsusError(f"residual must be 'absolute' or 'relative', got {residual!r}")
    return residual == "relative"


def check_max_iter(max_iter) -> int:
    if not (isinstance(max_iter, (int, np.integer)) and not isinstance(max_iter, bool)
            and max_iter >= 1):
        raise JaxsusError(f"max_iter must be an integer in [1, inf), got {max_iter!r}")
    return int(max_iter)
