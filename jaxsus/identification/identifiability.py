"""How well two or more plate sizes separate k_c from k_phi: `plate_identifiability`.

k_c and k_phi are separated only by the plate-size dependence of the modulus
k_c/b + k_phi; when k_c/b is a small part of it, or the plates are similar in size,
small errors in the plate moduli become large errors in k_c (and a negative WLS/OLS k_c).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .._soil import Soil
from .._validate import JaxsusError
from .bevameter import _check_radii


def plate_identifiability(soil: Soil, radii: Sequence[float]) -> dict:
    """First-order amplification of relative plate-modulus errors into k_c and k_phi.

    With e_j = k_c/b_j + k_phi the plate moduli (what a fit of each plate determines,
    as K_j = ln e_j), a relative error d_j in every e_j (|d_j| <= d) moves k_c by at
    most `kappa_c * d` relative and k_phi by at most `kappa_phi * d`, with
    kappa = sum_j |d ln k / d ln e_j| (the estimators' relative least squares over the
    plates; for two plates kappa_c = b_1 b_2 (e_1 + e_2) / (|b_2 - b_1| k_c)). Large
    kappa_c means k_c is poorly identifiable: k_c/b is a small part of the modulus,
    or the plates are too similar in size. Returns {"kappa_c", "kappa_phi", "moduli"}.
    """
    if not isinstance(soil, Soil):
        raise JaxsusError(f"soil must be a jaxsus.Soil, got {type(soil).__name__}")
    b = _check_radii(radii)
    k_c, k_phi = float(soil.k_c), float(soil.k_phi)
    e = k_c / b + k_phi
    A = np.stack([1.0 / b, np.ones_like(b)], axis=1) / e[:, None]
    S = np.linalg.pinv(A)  # d(k_c, k_phi) / d(relative change of e_j), since A k = 1 scaled
    with np.errstate(divide="ignore"):
        kappa_c = float(np.sum(np.abs(S[0])) / abs(k_c)) if k_c else math.inf
        kappa_phi = float(np.sum(np.abs(S[1])) / abs(k_phi)) if k_phi else math.inf
    return {"kappa_c": kappa_c, "kappa_phi": kappa_phi, "moduli": e.tolist()}
