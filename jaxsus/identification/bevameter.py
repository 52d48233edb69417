"""The synthetic Bevameter: plate tests of a known soil with a stated noise model.

`synthetic_plate_test` pushes each plate to a grid of true sinkages z_i and
records, with the noise model of `BevameterNoise`,

    z_meas     = z_i + e_z,                      e_z ~ N(0, sinkage_m^2)
    sigma_meas = sigma_i (1 + e_r) + e_a,        e_r ~ N(0, rel^2),  e_a ~ N(0, abs_pa^2)

with sigma_i = (k_c/b + k_phi) z_i^n the soil's true pressure and every e
independent. Readings whose recorded sinkage or pressure is not positive
cannot enter a log fit and are dropped (their count is in `meta`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from .._soil import Soil
from .._validate import JaxsusError
from .plate_test import PlateTest

#: Default plate radii of the synthetic Bevameter, m (two plates, as in the paper).
DEFAULT_PLATE_RADII = (0.05, 0.10)


@dataclasses.dataclass(frozen=True)
class BevameterNoise:
    """Noise model of the synthetic Bevameter (standard deviations, all >= 0).

    **Fields:**
    - `rel`: relative pressure noise, fraction of the true pressure (load-cell gain
      error, soil heterogeneity). sigma_meas = sigma (1 + e_r) + e_a.
    - `abs_pa`: absolute pressure noise, Pa (load-cell offset / resolution noise).
    - `sinkage_m`: sinkage sensor noise, m (the recorded z is z_true + e_z).
    """

    rel: float = 0.0
    abs_pa: float = 0.0
    sinkage_m: float = 0.0

    def __post_init__(self):
        for name, unit in (("rel", "(fraction)"), ("abs_pa", "Pa"), ("sinkage_m", "m")):
            v = getattr(self, name)
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise JaxsusError(f"noise {name} must be a number in [0, inf) {unit}") from None
            if not math.isfinite(v) or v < 0:
                raise JaxsusError(f"noise {name} must be in [0, inf) {unit}, got {v:g}")
            object.__setattr__(self, name, v)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


#: Default synthetic noise: 2 % relative + 1 kPa absolute pressure noise, 0.2 mm sinkage noise.
DEFAULT_BEVAMETER_NOISE = BevameterNoise(rel=0.02, abs_pa=1000.0, sinkage_m=2e-4)


def _sinkage_grid(z_min, z_max, n_points) -> np.ndarray:
    if n_points is None or int(n_points) != n_points or n_points < 2:
        raise JaxsusError(f"n_points must be an integer in [2, inf), got {n_points!r}")
    n_points = int(n_points)
    if not (math.isfinite(z_max) and z_max > 0):
        raise JaxsusError(f"z_max must be in (0, inf) m, got {z_max:g} m")
    if z_min is None:
        z_min = z_max / n_points
    if not (math.isfinite(z_min) and 0 < z_min < z_max):
        raise JaxsusError(f"z_min must be in (0, z_max = {z_max:g}) m, got {z_min:g} m")
    return np.linspace(z_min, z_max, n_points)


def _check_radii(radii) -> np.ndarray:
    try:
        r = np.asarray(radii, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise JaxsusError("radii must be numbers, m") from None
    if not np.all(np.isfinite(r)) or np.any(r <= 0):
        raise JaxsusError(f"radii must be in (0, inf) m, got {r.tolist()}")
    if len(np.unique(r)) < 2 or len(np.unique(r)) != len(r):
        raise JaxsusError(f"radii must hold at least 2 distinct plate radii (m), got {r.tolist()}")
    return r


def _soil_floats(soil: Soil) -> tuple[float, float, float]:
    if not isinstance(soil, Soil):
        raise JaxsusError(f"soil must be a jaxsus.Soil, got {type(soil).__name__}")
    return float(soil.n), float(soil.k_c), float(soil.k_phi)


DEFAULT_Z_MAX = 0.05  # m: deepest true sinkage of a synthetic plate test
DEFAULT_N_POINTS = 20  # readings per plate


def synthetic_plate_test(
    soil: Soil,
    radii: Sequence[float] = DEFAULT_PLATE_RADII,
    *,
    z_max: float = DEFAULT_Z_MAX,
    n_points: int = DEFAULT_N_POINTS,
    z_min: float | None = None,
    noise: BevameterNoise = BevameterNoise(),
    seed: int | Sequence[int] = 0,
) -> PlateTest:
    """A synthetic Bevameter plate test of a known soil.

    Each plate of radius b in `radii` (m) is read at the `n_points` true sinkages
    `linspace(z_min, z_max, n_points)` (m; `z_min` defaults to z_max/n_points),
    true pressure sigma = (k_c/b + k_phi) z^n (Pa), and the recorded values get
    the noise of `noise` (see the module docstring). Readings with a recorded sinkage
    or pressure <= 0 are dropped and counted in `meta["dropped"]`.

    `seed` is an int or a sequence of ints for `numpy.random.default_rng`: replicate
    r of a study can use `seed=(base, r)`, the same whatever the number of replicates.
    Noise-free (`noise=BevameterNoise()`, the default) the data lie exactly on the law.
    """
    n, k_c, k_phi = _soil_floats(soil)
    r = _check_radii(radii)
    z = _sinkage_grid(float(z_min) if z_min is not None else None, float(z_max), n_points)
    if not isinstance(noise, BevameterNoise):
        raise JaxsusError(f"noise must be a BevameterNoise, got {type(noise).__name__}")
    rng = np.random.default_rng(seed)
    P, M = len(r), len(z)
    b = np.repeat(r, M)
    zt = np.tile(z, P)
    sig = (k_c / b + k_phi) * zt ** n
    # Draw order is fixed (sinkage, relative, absolute), whatever the noise levels.
    e_z = rng.standard_normal(P * M) * noise.sinkage_m
    e_r = rng.standard_normal(P * M) * noise.rel
    e_a = rng.standard_normal(P * M) * noise.abs_pa
    zm = zt + e_z
    sm = sig * (1.0 + e_r) + e_a
    keep = (zm > 0) & (sm > 0)
    meta = {
        "generator": "jaxsus.synthetic_plate_test",
        "soil": soil.to_dict(),
        "radii_m": r.tolist(),
        "z_min_m": float(z[0]),
        "z_max_m": float(z[-1]),
        "n_points": int(M),
        "noise": noise.as_dict(),
        "seed": seed if isinstance(seed, int) else list(seed),
        "dropped": int((~keep).sum()),
    }
    return PlateTest(radius=b[keep], sinkage=zm[keep], pressure=sm[keep],
                     source=f"synthetic Bevameter ({soil.name})", meta=meta)
