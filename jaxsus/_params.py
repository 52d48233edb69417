"""Vehicle and tire parameters (frozen pytrees, SI units).

Defaults are docs/model.md section 7 (the paper's Table 4 is missing): rigid-road
resonances near 1.4 Hz (body) and 11 Hz (wheel hop).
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


class Vehicle(eqx.Module):
    """Quarter-car parameters.

    **Fields:**
    - `m_s`: sprung (body) mass, kg (> 0). Default 420 kg.
    - `m_u`: unsprung (wheel) mass, kg (> 0). Default 55 kg.
    - `k_s`: suspension stiffness, N/m (> 0). Default 40 kN/m.
    - `c_s`: suspension damping, N s/m (> 0). Default 2.5 kN s/m.
    - `tire`: a `Tire`.

    Build variants with `eqx.tree_at`, e.g.
    `eqx.tree_at(lambda v: v.tire.k_t, Vehicle(), 200e3)`.
    """

    m_s: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=420.0)
    m_u: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=55.0)
    k_s: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=40e3)
    c_s: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=2.5e3)
    tire: Tire = eqx.field(default_factory=Tire)

    def __check_init__(self):
        check_positive("vehicle.m_s", self.m_s, "kg")
        check_positive("vehicle.m_u", self.m_u, "kg")
        check_positive("vehicle.k_s", self.k_s, "N/m")
        check_positive("vehicle.c_s", self.c_s, "N s/m")

    @property
    def static_load(self) -> Float[Array, ""]:
        """W_s = (m_s + m_u) g, N: the tire force at rest."""
        return (self.m_s + self.m_u) * G

    @property
    def static_tire_deflection(self) -> Float[Array, ""]:
        """q_s = W_s / k_t, m."""
        return self.static_load / self.tire.k_t
