"""The one pure step (docs/model.md sections 2, 4, 5): `init_state` and `step`.

`step(model, state, z_r)` advances one control period: the controller's command
and the road sample are computed at the period start and held; the actuator
(`_actuator.py`, docs/model.md section 10) limits the command and gives the
applied force at every RK4 stage time (constant for the ideal actuator); the
state is advanced by classical RK4 (`substeps` equal sub-steps), the contact
strategy giving the tire force at every evaluation of the dynamics. The ISO
2631-1 Wk filter (`_comfort.py`, section 9) weights the period-start a_s as the
state is carried, so the comfort metrics need no time history. The loop over
periods lives in `_simulate.py`.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._comfort import WkState, wk_init, wk_update
from ._metrics import Sums
from ._model import Model
from ._params import Vehicle
from .controllers import Deviation


class State(NamedTuple):
    """What the scan carries (SI units)."""

    # (z_s, v_s, z_u, v_u), m and m/s: four arrays, not one stacked vector, so a
    # batched scan never slices a strided column (or pads one in the gradient).
    y: tuple[Array, Array, Array, Array]
    F_a: Float[Array, ""]  # applied actuator force at the period start, N (0 at k = 0)
    memory: Any  # the controller's memory (e.g. VIC's delayed |a_s|)
    contact: Any  # the contact strategy's carry (e.g. the exact solve's warm start)
    z_s0: Float[Array, ""]  # static equilibrium of body and wheel, m
    z_r0: Float[Array, ""]  # road elevation at k = 0, m
    sums: Sums
    wk: WkState  # the ISO 2631-1 Wk filter of a_s (coefficients and delays), at rest at k = 0


class Observation(NamedTuple):
    """Signals at the start of a period (SI units)."""

    z_s: Array  # m
    v_s: Array  # m/s
    z_u: Array  # m
    v_u: Array  # m/s
    z_r: Array  # m
    sinkage: Array  # z_0, m
    W: Array  # tire force, N
    F: Array  # applied actuator force, N (in the equations of motion and the power)
    a_s: Array  # body acceleration, m/s^2
    u: Array  # the controller's command, N (F = u for the ideal actuator)
    a_w: Array  # a_s weighted by ISO 2631-1 Wk (filter started at rest at k = 0), m/s^2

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
    return State(y=y, F_a=jnp.zeros_like(z_s0), memory=model.controller.init_memory(dtype),
                 contact=carry, z_s0=z_s0, z_r0=z_r0, sums=Sums.zeros(dtype),
                 # Model already warned about a coarse dt: no second warning here
                 wk=wk_init(model.dt, dtype, check_dt=False))


def _tire_compression(vehicle: Vehicle, z_u, z_r):
    return vehicle.static_tire_deflection + z_r - z_u


def _accelerations(vehicle: Vehicle, y, F, W):
    z_s, v_s, z_u, v_u = y[0], y[1], y[2], y[3]
    f_susp = vehicle.k_s * (z_s - z_u) + vehicle.c_s * (v_s - v_u)
    a_s = (F - f_susp) / vehicle.m_s
    a_u = (f_susp - F + W - vehicle.static_load) / vehicle.m_u
    return a_s, a_u


def _rk4(model: Model, y, force_at, z_r, stage, W_start):
    """Advance y over one period with z_r held; W from the contact at every stage.

    `force_at(t)`: the applied force t s after the period start (the actuator's).
    """
    veh, terrain, contact = model.vehicle, model.terrain, model.contact_strategy

    def f(y, t, W=None):
        if W is None:
            W = contact.stage(veh, terrain, _tire_compression(veh, y[2], z_r), stage)
        a_s, a_u = _accelerations(veh, y, force_at(t), W)
        return (y[1], a_s, y[3], a_u)

    h = model.dt / model.substeps

    def ahead(y, a, k):  # y + a k, component-wise
        return tuple(yi + a * ki for yi, ki in zip(y, k, strict=True))

    def rk4(i, y, W0=None):
        t0 = h * i  # the sub-step's start, from the period start
        k1 = f(y, t0, W0)
        k2 = f(ahead(y, 0.5 * h, k1), t0 + 0.5 * h)
        k3 = f(ahead(y, 0.5 * h, k2), t0 + 0.5 * h)
        k4 = f(ahead(y, h, k3), t0 + h)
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
    act = model.actuator

    def command(dev, memory, v_rel):  # the controller's command and the actuator's limits
        u = model.controller.force(veh, dev, memory)
        return (u, *act.limit(u, v_rel))

    # Checkpointed: reverse mode keeps the command's few inputs and recomputes the rest
    # (cheap) instead of storing every intermediate per road and period (VIC: 19 of
    # them). No effect on the forward pass; inside the scan CSE cannot undo it.
    u, u_s, saturated = jax.checkpoint(command, prevent_cse=False)(dev, state.memory,
                                                                   y[1] - y[3])

    def force_at(t):
        return act.force_at(state.F_a, u_s, t)

    F = force_at(0.0)  # applied at the period start
    W, z0, stage, carry = model.contact_strategy.start(
        veh, model.terrain, _tire_compression(veh, y[2], z_r), state.contact)
    a_s, _ = _accelerations(veh, y, F, W)
    wk, a_w = wk_update(state.wk, a_s)
    obs = Observation(z_s=y[0], v_s=y[1], z_u=y[2], v_u=y[3], z_r=z_r, sinkage=z0, W=W, F=F,
                      a_s=a_s, u=u, a_w=a_w)
    sums = state.sums.add(a_s, obs.susp_defl, (W - veh.static_load) / veh.tire.k_t, obs.power,
                          F, saturated, a_w, weight)
    y_next = _rk4(model, y, force_at, z_r, stage, W)
    new = State(y=y_next, F_a=force_at(model.dt), memory=model.controller.update_memory(
        state.memory, a_s), contact=carry, z_s0=state.z_s0, z_r0=state.z_r0, sums=sums, wk=wk)
    return new, obs
