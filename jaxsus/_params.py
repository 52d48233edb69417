"""Tire parameters and physical constants (frozen pytrees, SI units).

The vehicle models that carry a `Tire` per corner are in `vehicles/`.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._validate import check_positive

G = 9.81  # gravitational acceleration, m/s^2 (docs/model.md section 1)


class Tire(eqx.Module):
    """Tire of the quarter car.

    **Fields:**
    - `k_t`: vertical tire stiffness, N/m (> 0). Default 230 kN/m.
    - `width`: tire width b used by the Bekker sinkage formula, m (> 0). Default 0.30 m.
    - `diameter`: wheel diameter D, m (> 0). Default 0.90 m.
    """

    k_t: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=230e3)
    width: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=0.30)
    diameter: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=0.90)

    def __check_init__(self):
        check_positive("tire.k_t", self.k_t, "N/m")
        check_positive("tire.width", self.width, "m")
        check_positive("tire.diameter", self.diameter, "m")
