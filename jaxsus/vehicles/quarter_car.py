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
from .._select import clip
from .._validate import JaxsusError, check_positive
from ._base import AbstractVehicle

DEFAULT_TRAVEL = 0.075  # m: the suspension travel, the rattle space of docs/model.md section 12
END_STOP_STIFFNESS_RATIO = 10.0  # the stop's default stiffness, in units of k_s


class EndStop(eqx.Module):
    """An elastic end stop (bump and rebound stop) at the limits of the suspension travel.

    Where the suspension deflection d = z_s - z_u (m, from the static equilibrium) is
    beyond +-`travel`, the stop pushes back with `stiffness` (|d| - travel): a force
    -stiffness (|d| - travel) sign(d) on the body and the opposite on the wheel, at
    every evaluation of the vector field (every RK4 stage), like the spring.

    **Fields:**
    - `travel`: s_max, m (> 0). Default 0.075 m (the rattle space).
    - `stiffness`: k_es, N/m (> 0), or None (default): 10 k_s of the vehicle
      (400 kN/m for the default vehicle).
    """

    travel: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=DEFAULT_TRAVEL)
    stiffness: Float[Array, ""] | None = eqx.field(
        converter=lambda x: None if x is None else jnp.asarray(x), default=None)

    def __check_init__(self):
        check_positive("end_stop.travel", self.travel, "m")
        if self.stiffness is not None:
            check_positive("end_stop.stiffness", self.stiffness, "N/m")

    def force(self, d, k_s):
        """The stop's force on the body, N, at deflection `d` (m); the wheel gets its
        opposite. 0 within the travel. `k_s`: the suspension stiffness (N/m), for the
        default stiffness."""
        k_es = END_STOP_STIFFNESS_RATIO * k_s if self.stiffness is None else self.stiffness
        # d - clip(d, -s, s) = (|d| - s) sign(d) beyond the travel, 0 within: continuous,
        # its slope one select (exactly 0 or 1), so gradients stay finite at engagement
        return -k_es * (d - clip(d, -self.travel, self.travel))


class Vehicle(AbstractVehicle):
    """Quarter-car parameters.

    **Fields:**
    - `m_s`: sprung (body) mass, kg (> 0). Default 420 kg.
    - `m_u`: unsprung (wheel) mass, kg (> 0). Default 55 kg.
    - `k_s`: suspension stiffness, N/m (> 0). Default 40 kN/m.
    - `c_s`: suspension damping, N s/m (> 0). Default 2.5 kN s/m.
    - `tire`: a `Tire`.
    - `end_stop`: an `EndStop`, or None (default): no end stops. Without them the
      travel beyond `DEFAULT_TRAVEL` (0.075 m) is only reported (`end_stop_fraction`).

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
    end_stop: EndStop | None = None

    def __check_init__(self):
        if self.end_stop is not None and not isinstance(self.end_stop, EndStop):
            raise JaxsusError("vehicle.end_stop must be None or an EndStop(travel=..., "
                              f"stiffness=...), got {type(self.end_stop).__name__}")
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

    @property
    def travel(self) -> Float[Array, ""]:
        """The suspension travel s_max, m: the end stops' if any, else `DEFAULT_TRAVEL`
        (what `end_stop_fraction` counts against)."""
        if self.end_stop is None:
            return jnp.asarray(DEFAULT_TRAVEL)
        return self.end_stop.travel

    def end_stop_force(self, y):
        if self.end_stop is None:
            return jnp.zeros_like(y[0])
        return self.end_stop.force(y[0] - y[2], self.k_s)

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
        if self.end_stop is not None:  # Python-level: without stops the program is unchanged
            f_susp = f_susp - self.end_stop.force(z_s - z_u, self.k_s)
        a_s = (F - f_susp) / self.m_s
        a_u = (f_susp - F + W - self.static_load) / self.m_u
        return (v_s, a_s, v_u, a_u)

    def corner_states(self, y, rest):
        return ((y[0] - rest[0], y[1], y[2] - rest[2], y[3]),)

    def body_acceleration(self, dy):
        return dy[1]

    def corner_signals(self, y):
        return y[0], y[1], y[2], y[3]

    @property
    def delay_steps(self) -> int:
        return 0

    def road_at_corners(self, z_r, ahead, n_preview: int):
        return z_r, ahead  # one wheel: the profile is its road, the window its preview

    def road_start(self, z_r):
        return z_r[0]


QuarterCar = Vehicle  # the name the vehicle-model family uses
