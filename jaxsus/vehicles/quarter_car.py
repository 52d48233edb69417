"""The quarter car (docs/model.md sections 1-2): one body, one wheel, one corner.

States (z_s, v_s, z_u, v_u): body and wheel displacement (m, up) and velocity (m/s).
Defaults are docs/model.md section 7 (the paper's Table 4 is missing): rigid-road
resonances near 1.4 Hz (body) and 11 Hz (wheel hop).
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._params import G, Tire
from .._validate import check_positive
from ._base import AbstractVehicle


class Vehicle(AbstractVehicle):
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

    state_names: ClassVar[tuple[str, ...]] = ("z_s", "v_s", "z_u", "v_u")
    n_corners: ClassVar[int] = 1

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

    def rest_state(self, z_static, z_r0):
        # Body and wheel both sit z_static below the road level (the springs' static
        # deflections are taken up by the equilibrium: positions are deviations from it).
        z_s0 = z_r0 - z_static
        return (z_s0, jnp.zeros_like(z_s0), z_s0, jnp.zeros_like(z_s0))

    def tire_compression(self, y, z_r):
        return self.static_tire_deflection + z_r - y[2]

    def vector_field(self, y, F, W):
        z_s, v_s, z_u, v_u = y[0], y[1], y[2], y[3]
        f_susp = self.k_s * (z_s - z_u) + self.c_s * (v_s - v_u)
        a_s = (F - f_susp) / self.m_s
        a_u = (f_susp - F + W - self.static_load) / self.m_u
        return (v_s, a_s, v_u, a_u)

    def corner_states(self, y, rest):
        return ((y[0] - rest[0], y[1], y[2] - rest[2], y[3]),)

    def body_acceleration(self, dy):
        return dy[1]


QuarterCar = Vehicle  # the name the vehicle-model family uses
