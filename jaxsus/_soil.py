"""Bekker soil, the rigid-wheel sinkage formula and the built-in soil library.

Pressure-sinkage (Bekker): sigma = (k_c / b + k_phi) z^n.
Rigid-wheel sinkage under load W (paper eq. 18, docs/model.md section 2):

    z_0 = f(W) = ( 3 W / ( b (3 - n) (k_c/b + k_phi) sqrt(D) ) ) ^ (2 / (2n + 1))

equivalently W = C z_0^m with C = b (3 - n) (k_c/b + k_phi) sqrt(D) / 3 and
m = (2n + 1) / 2. The contact solver works with that inverse form.
"""

from __future__ import annotations

import os

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._validate import JaxsusError, check_nonnegative, check_range, is_concrete, read_json


class AbstractTerrain(eqx.Module):
    """Ground under the wheel: `Rigid()` or a `Soil`."""


class Rigid(AbstractTerrain):
    """Rigid road: no sinkage, the tire force is k_t * max(0, q)."""


class Soil(AbstractTerrain):
    """Bekker soil (SI units).

    **Fields:**
    - `n`: sinkage exponent, dimensionless, in (0, 3) (the sinkage formula needs 3 - n > 0).
    - `k_c`: cohesive modulus, N/m^(n+1) (>= 0).
    - `k_phi`: frictional modulus, N/m^(n+2) (>= 0; k_c and k_phi not both 0).
    - `c`: cohesion, Pa (>= 0; informational, unused by the vertical model).
    - `phi`: internal friction angle, degrees, in [0, 90) (informational).
    - `name`: label (static).
    """

    n: Float[Array, ""] = eqx.field(converter=jnp.asarray)
    k_c: Float[Array, ""] = eqx.field(converter=jnp.asarray)
    k_phi: Float[Array, ""] = eqx.field(converter=jnp.asarray)
    c: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=0.0)
    phi: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=0.0)
    name: str = eqx.field(static=True, default="custom")

    def __check_init__(self):
        check_range("soil.n", self.n, 0.0, 3.0)
        check_nonnegative("soil.k_c", self.k_c, "N/m^(n+1)")
        check_nonnegative("soil.k_phi", self.k_phi, "N/m^(n+2)")
        check_nonnegative("soil.c", self.c, "Pa")
        check_range("soil.phi", self.phi, 0.0, 90.0, lo_open=False, unit="deg")
        if is_concrete(self.k_c) and is_concrete(self.k_phi):
            if np.all(np.asarray(self.k_c) == 0) and np.all(np.asarray(self.k_phi) == 0):
                raise JaxsusError("soil.k_c and soil.k_phi cannot both be 0 (no bearing capacity)")

    def modulus(self, plate_size) -> Float[Array, "..."]:
        """k_c / b + k_phi, N/m^(n+2), for a plate (or tire) of size b in m."""
        return self.k_c / plate_size + self.k_phi

    def pressure(self, sinkage, plate_size) -> Float[Array, "..."]:
        """Bekker plate pressure sigma = (k_c/b + k_phi) z^n, Pa; z in m, b in m."""
        return self.modulus(plate_size) * jnp.asarray(sinkage) ** self.n

    def to_dict(self) -> dict:
        """SI-unit dict, the format `load_soil` and `jaxsus identify --json` use."""
        return {"name": self.name, "n": float(self.n), "k_c": float(self.k_c),
                "k_phi": float(self.k_phi), "c": float(self.c), "phi": float(self.phi)}


def wheel_coefficient(soil: Soil, width, diameter) -> tuple[Array, Array]:
    """(C, m) with W = C z_0^m the rigid-wheel load-sinkage law; C in N/m^m."""
    C = width * (3.0 - soil.n) * soil.modulus(width) * jnp.sqrt(diameter) / 3.0
    m = (2.0 * soil.n + 1.0) / 2.0
    return C, m


def sinkage(soil: Soil, W, width, diameter) -> Float[Array, "..."]:
    """Rigid-wheel sinkage z_0 = f(W), m, for a vertical load W in N (paper eq. 18).

    f has an infinite slope at W = 0 when n > 0.5; the pow is guarded so the
    gradient at W = 0 is 0 rather than NaN.
    """
    W = jnp.asarray(W)
    C, m = wheel_coefficient(soil, width, diameter)
    pos = W > 0
    W_safe = jnp.where(pos, W, 1.0)  # double-where: keep the untaken branch finite
    return jnp.where(pos, (W_safe / C) ** (1.0 / m), 0.0)


def soil_stiffness(soil: Soil, W, width, diameter) -> Float[Array, "..."]:
    """dW/dz_0 = m W / z_0 at load W, N/m (the soil's tangent stiffness under the wheel)."""
    z = sinkage(soil, W, width, diameter)
    _, m = wheel_coefficient(soil, width, diameter)
    return m * W / z


# Wong, Theory of Ground Vehicles, Table 2.3, via docs/model.md section 7.
# name: (n, k_c kN/m^(n+1), k_phi kN/m^(n+2), c kPa, phi deg, description)
_TABLE = {
    "dry_sand": (1.1, 0.99, 1528.43, 1.04, 28.0, "dry sand (LLL)"),
    "sandy_loam_15": (0.7, 5.27, 1515.04, 1.72, 29.0, "sandy loam, 15 % moisture (LLL)"),
    "sandy_loam_22": (0.2, 2.56, 43.12, 1.38, 38.0, "sandy loam, 22 % moisture (LLL)"),
    "sandy_loam_11": (0.9, 52.53, 1127.97, 4.83, 20.0, "sandy loam, 11 % moisture (Michigan)"),
    "sandy_loam_23": (0.4, 11.42, 808.96, 9.65, 35.0, "sandy loam, 23 % moisture (Michigan)"),
    "clayey_soil_38": (0.5, 13.19, 692.15, 4.14, 13.0, "clayey soil, 38 % moisture (Thailand)"),
    "clayey_soil_55": (0.7, 16.03, 1262.53, 2.07, 10.0, "clayey soil, 55 % moisture (Thailand)"),
    "heavy_clay_25": (0.13, 12.70, 1555.95, 68.95, 34.0, "heavy clay, 25 % moisture (WES)"),
    "heavy_clay_40": (0.11, 1.84, 103.27, 20.69, 6.0, "heavy clay, 40 % moisture (WES)"),
    "lean_clay_22": (0.2, 16.43, 1724.69, 68.95, 20.0, "lean clay, 22 % moisture (WES)"),
    "lean_clay_32": (0.15, 1.52, 119.61, 13.79, 11.0, "lean clay, 32 % moisture (WES)"),
    "lete_sand": (0.79, 102.0, 5301.0, 1.3, 31.1, "LETE sand"),
    "upland_sandy_loam_51": (1.10, 74.6, 2080.0, 3.3, 33.7, "Upland sandy loam, 51 % moisture"),
    "rubicon_sandy_loam_43": (0.66, 6.9, 752.0, 3.7, 29.8, "Rubicon sandy loam, 43 % moisture"),
    "north_gower_clayey_loam_46": (0.73, 41.6, 2471.0, 6.1, 26.6,
                                   "North Gower clayey loam, 46 % moisture"),
    "grenville_loam_24": (1.01, 0.06, 5880.0, 3.1, 29.8, "Grenville loam, 24 % moisture"),
    "snow_us": (1.6, 4.37, 196.72, 1.03, 19.7, "snow (U.S.)"),
    "snow_sweden": (1.44, 10.55, 66.08, 6.0, 20.7, "snow (Sweden)"),
}

DEFAULT_SOIL = "sandy_loam_15"


def soil_names() -> list[str]:
    """Names of the built-in soils (Wong, Table 2.3)."""
    return list(_TABLE)


def soil_description(name: str) -> str:
    """One line on where the built-in soil `name` comes from (its source and moisture)."""
    return _TABLE[name][5]


def get_soil(name: str = DEFAULT_SOIL) -> Soil:
    """A built-in soil by name (see `soil_names()`), in SI units."""
    try:
        n, kc, kphi, c, phi, _ = _TABLE[name]
    except KeyError:
        raise JaxsusError(
            f"unknown soil {name!r}; valid names: {', '.join(_TABLE)} "
            "(or a JSON file with keys n, k_c, k_phi in SI units)"
        ) from None
    return Soil(n=n, k_c=kc * 1e3, k_phi=kphi * 1e3, c=c * 1e3, phi=phi, name=name)


def load_soil(spec: str) -> Soil:
    """A soil from a built-in name or a JSON file (keys n, k_c, k_phi in SI units;
    optional c, phi, name). The output of `jaxsus identify --json` is accepted."""
    if spec in _TABLE:
        return get_soil(spec)
    if spec.endswith(".json") or os.path.exists(spec):
        d = read_json(spec, "soil file")
        if "soil" in d and isinstance(d["soil"], dict):
            d = d["soil"]
        missing = [k for k in ("n", "k_c", "k_phi") if k not in d]
        if missing:
            raise JaxsusError(f"soil file {spec} lacks key(s) {', '.join(missing)} (SI units)")
        vals = {}
        for k in ("n", "k_c", "k_phi", "c", "phi"):
            if k in d:
                try:
                    vals[k] = float(d[k])
                except (TypeError, ValueError):
                    raise JaxsusError(f"soil file {spec}: {k} must be a number") from None
        return Soil(**vals, name=str(d.get("name", os.path.basename(spec))))
    return get_soil(spec)  # raises the unknown-name error

