"""The one pure step (docs/model.md sections 2, 4, 5): `init_state` and `step`.

`step(model, state, z_r)` advances one control period: the controller force
and the road sample are computed at the period start and held; the state is
advanced by classical RK4 (`substeps` equal sub-steps), the contact strategy
giving the tire force at every evaluation of the dynamics. The loop over
periods lives in `_simulate.py`.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._metrics import Sums
from ._model import Model
from ._params import Vehicle
from .controllers import Deviation


class State(NamedTuple):
    """What the scan carries (SI units)."""

    # (z_s, v_s, z_u, v_u), m and m/s: four arrays, not one stacked vector, so a
    # batched scan never slices a strided column (or pads one in the gradient).
    y: tuple[Array, Array, Array, Array]
    memory: Any  # the controller's memory (e.g. VIC's delayed |a_s|)
    contact: Any  # the contact strategy's carry (e.g. the exact solve's warm start)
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
    """Static equilibrium on the terrain in use, at rest (docs/model.md section 2)."""
    z_r0 = jnp.asarray(z_r0)
    dtype = z_r0.dtype
    contact = model.contact_strategy
    z_static = contact.static_sinkage(model.vehicle, model.terrain).astype(dtype)
    z_s0 = z_r0 - z_static
    y = (z_s0, jnp.zeros_like(z_s0), z_s0, jnp.zeros_like(z_s0))
    q_static = model.vehicle.static_tire_deflection.astype(dtype) + z_static
    carry = contact.init(model.vehicle, model.terrain, z_static, q_static)
    return State(y=y, memory=model.controller.init_memory(dtype), contact=carry, z_s0=z_s0,
                 z_r0=z_r0, sums=Sums.zeros(dtype))


def _tire_compression(vehicle: Vehicle, z_u, z_r):
    return vehicle.static_tire_deflection + z_r - z_u


def _accelerations(vehicle: Vehicle, y, F, W):
    z_s, v_s, z_u, v_u = y[0], y[1], y[2], y[3]
    f_susp = vehicle.k_s * (z_s - z_u) + vehicle.c_s * (v_s - v_u)
    a_s = (F - f_susp) / vehicle.m_s
    a_u = (f_susp - F + W - vehicle.static_load) / vehicle.m_u
    return a_s, a_u


def _rk4(model: Model, y, F, z_r, stage, W_start):
    """Advance y over one period with F and z_r held; W from the contact at every stage."""
    veh, terrain, contact = model.vehicle, model.terrain, model.contact_strategy

    def f(y, W=None):
        if W is None:
            W = contact.stage(veh, terrain, _tire_compression(veh, y[2], z_r), stage)
        a_s, a_u = _accelerations(veh, y, F, W)
        return (y[1], a_s, y[3], a_u)

    h = model.dt / model.substeps

    def ahead(y, a, k):  # y + a k, component-wise
        return tuple(yi + a * ki for yi, ki in zip(y, k, strict=True))

    def rk4(i, y, W0=None):
        k1 = f(y, W0)
        k2 = f(ahead(y, 0.5 * h, k1))
        k3 = f(ahead(y, 0.5 * h, k2))
        k4 = f(ahead(y, h, k3))
        return tuple(yi + (h / 6.0) * (a + 2.0 * b + 2.0 * c + d)
                     for yi, a, b, c, d in zip(y, k1, k2, k3, k4, strict=True))

    if model.substeps == 1:
        return rk4(0, y, W_start)  # the first stage is the period start: reuse its contact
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
    W, z0, stage, carry = model.contact_strategy.start(
        veh, model.terrain, _tire_compression(veh, y[2], z_r), state.contact)
    a_s, _ = _accelerations(veh, y, F, W)
    obs = Observation(z_s=y[0], v_s=y[1], z_u=y[2], v_u=y[3], z_r=z_r, sinkage=z0, W=W, F=F,
                      a_s=a_s)
    sums = state.sums.add(a_s, obs.susp_defl, (W - veh.static_load) / veh.tire.k_t, obs.power,
                          weight)
    y_next = _rk4(model, y, F, z_r, stage, W)
    new = State(y=y_next, memory=model.controller.update_memory(state.memory, a_s),
                contact=carry, z_s0=state.z_s0, z_r0=state.z_r0, sums=sums)
    return new, obs
