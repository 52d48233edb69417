"""The quarter-car model and its one pure step (MODEL.md sections 2, 4, 5).

`step(model, state, z_r)` advances one control period: the controller force
and the road sample are computed at the period start and held; the state is
advanced by classical RK4 (`substeps` equal sub-steps), re-solving the contact
at every evaluation of the dynamics. The loop lives in `_simulate.py`.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._contact import contact, static_sinkage, unit_delay_contact, warn_if_unit_delay_diverges
from ._metrics import Sums
from ._params import Vehicle
from ._soil import AbstractTerrain, Rigid
from ._validate import JaxsusError, check_positive
from .controllers import AbstractController, Deviation, Passive

CONTACT_MODES = ("exact", "unit_delay")


def _as_int(x):
    try:
        if int(x) == x:
            return int(x)
    except (TypeError, ValueError):
        pass
    raise JaxsusError(f"substeps must be an integer >= 1, got {x!r}")


class Model(eqx.Module):
    """Everything a simulation needs except the road: a frozen pytree.

    **Fields:**
    - `vehicle`: `Vehicle`.
    - `terrain`: `Rigid()` or a `Soil`.
    - `controller`: `Passive()`, `LQR`, `VIC`, `Skyhook` or any `AbstractController`.
    - `dt`: control period, s (> 0). Default 1e-3 s (the ECU rate).
    - `substeps`: RK4 sub-steps per period (static int >= 1). Default 1.
    - `contact`: "exact" (default; the algebraic loop solved at every evaluation)
      or "unit_delay" (the paper's ECU shortcut; warns when it diverges).
    """

    vehicle: Vehicle = Vehicle()
    terrain: AbstractTerrain = Rigid()
    controller: AbstractController = Passive()
    dt: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=1e-3)
    substeps: int = eqx.field(static=True, default=1, converter=_as_int)
    contact: str = eqx.field(static=True, default="exact")

    def __check_init__(self):
        check_positive("dt", self.dt, "s")
        if not isinstance(self.substeps, int) or self.substeps < 1:
            raise JaxsusError(f"substeps must be an integer >= 1, got {self.substeps!r}")
        if self.contact not in CONTACT_MODES:
            raise JaxsusError(f"contact must be one of {CONTACT_MODES}, got {self.contact!r}")
        if not isinstance(self.terrain, AbstractTerrain):
            raise JaxsusError(f"terrain must be Rigid() or a Soil, got {type(self.terrain).__name__}")
        if not isinstance(self.controller, AbstractController):
            raise JaxsusError("controller must be an AbstractController (Passive, LQR, VIC, "
                              f"Skyhook), got {type(self.controller).__name__}")
        if self.contact == "unit_delay":
            warn_if_unit_delay_diverges(self.vehicle, self.terrain)


class State(NamedTuple):
    """What the scan carries (SI units)."""

    y: Float[Array, "4"]  # z_s, v_s, z_u, v_u
    memory: object  # controller memory
    z0: Float[Array, ""]  # last sinkage: warm start (exact) or the delayed value (unit_delay)
    z_s0: Float[Array, ""]  # static equilibrium of body and wheel, m
    z_r0: Float[Array, ""]  # road elevation at k = 0, m
    sums: Sums


class Observation(NamedTuple):
    """Signals at the start of a period (SI units)."""

    z_s: Array  # m
    v_s: Array  # m/s
    z_u: Array  # m
    v_u: Array  # m/s
    z_r: Array  # m
    sinkage: Array  # z_0, m
    W: Array  # tire force, N
    F: Array  # actuator force, N
    a_s: Array  # body acceleration, m/s^2

    @property
    def susp_defl(self):
        return self.z_s - self.z_u

    @property
    def power(self):
        return self.F * (self.v_s - self.v_u)


def init_state(model: Model, z_r0) -> State:
    """Static equilibrium on the terrain in use, at rest (MODEL.md section 2)."""
    z_r0 = jnp.asarray(z_r0)
    dtype = z_r0.dtype
    z_static = static_sinkage(model.vehicle, model.terrain).astype(dtype)
    z_s0 = z_r0 - z_static
    y = jnp.stack([z_s0, jnp.zeros_like(z_s0), z_s0, jnp.zeros_like(z_s0)])
    return State(y=y, memory=model.controller.init_memory(dtype), z0=z_static, z_s0=z_s0,
                 z_r0=z_r0, sums=Sums.zeros(dtype))


def _tire_compression(vehicle: Vehicle, z_u, z_r):
    return vehicle.static_tire_deflection + z_r - z_u


def _accelerations(vehicle: Vehicle, y, F, W):
    z_s, v_s, z_u, v_u = y[0], y[1], y[2], y[3]
    f_susp = vehicle.k_s * (z_s - z_u) + vehicle.c_s * (v_s - v_u)
    a_s = (F - f_susp) / vehicle.m_s
    a_u = (f_susp - F + W - vehicle.static_load) / vehicle.m_u
    return a_s, a_u


def _contact_at(model: Model, z_u, z_r, z0_mem):
    q = _tire_compression(model.vehicle, z_u, z_r)
    if model.contact == "exact":
        return contact(q, model.vehicle.tire, model.terrain, z_guess=z0_mem)
    return unit_delay_contact(q, model.vehicle.tire, model.terrain, z0_mem)


def _rk4(model: Model, y, F, z_r, z0_mem):
    def f(y):
        W, _ = _contact_at(model, y[2], z_r, z0_mem)
        a_s, a_u = _accelerations(model.vehicle, y, F, W)
        return jnp.stack([y[1], a_s, y[3], a_u])

    h = model.dt / model.substeps

    def rk4(_, y):
        k1 = f(y)
        k2 = f(y + 0.5 * h * k1)
        k3 = f(y + 0.5 * h * k2)
        k4 = f(y + h * k3)
        return y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    if model.substeps == 1:
        return rk4(0, y)
    return jax.lax.fori_loop(0, model.substeps, rk4, y)  # a loop, not an unrolled graph


def step(model: Model, state: State, z_r, weight=1.0) -> tuple[State, Observation]:
    """Advance one control period with the road sample `z_r` (m) held over it.

    `weight` (0 or 1) masks padded periods out of the metric sums.
    """
    y = state.y
    veh = model.vehicle
    dev = Deviation(z_s=y[0] - state.z_s0, v_s=y[1], z_u=y[2] - state.z_s0, v_u=y[3],
                    z_r=z_r - state.z_r0)
    F = model.controller.force(veh, dev, state.memory)
    W, z0 = _contact_at(model, y[2], z_r, state.z0)
    a_s, _ = _accelerations(veh, y, F, W)
    obs = Observation(z_s=y[0], v_s=y[1], z_u=y[2], v_u=y[3], z_r=z_r, sinkage=z0, W=W, F=F,
                      a_s=a_s)
    sums = state.sums.add(a_s, obs.susp_defl, (W - veh.static_load) / veh.tire.k_t, obs.power,
                          weight)
    # exact: z0 is only a warm start, and the period-start root is the best one we have.
    # unit_delay: the stages use the previous period's sinkage; z0 is remembered for the next.
    y_next = _rk4(model, y, F, z_r, z0 if model.contact == "exact" else state.z0)
    new = State(y=y_next, memory=model.controller.update_memory(state.memory, a_s), z0=z0,
                z_s0=state.z_s0, z_r0=state.z_r0, sums=sums)
    return new, obs



