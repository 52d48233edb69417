"""The quarter-car model and its one pure step (MODEL.md sections 2, 4, 5).

`step(model, state, z_r)` advances one control period: the controller force
and the road sample are computed at the period start and held; the state is
advanced by classical RK4 (`substeps` equal sub-steps), re-solving the contact
at every evaluation of the dynamics. The loop lives in `_simulate.py`.
"""

from __future__ import annotations

import math
import warnings
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._contact import (
    rigid_contact,
    soft_contact,
    static_sinkage,
    unit_delay_contact,
    warn_if_unit_delay_diverges,
)
from ._metrics import Sums
from ._params import Vehicle
from ._soil import AbstractTerrain, Rigid
from ._validate import JaxsusError, check_positive, is_concrete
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

    # default_factory: no arrays at import time (that would start JAX's backend too early)
    vehicle: Vehicle = eqx.field(default_factory=Vehicle)
    terrain: AbstractTerrain = eqx.field(default_factory=Rigid)
    controller: AbstractController = eqx.field(default_factory=Passive)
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
        _warn_if_step_too_large(self.vehicle, self.dt, self.substeps)
        _warn_if_sinkage_too_deep(self.vehicle, self.terrain)


# RK4's stability interval on the imaginary axis is |h omega| < 2.83; warn before it.
RK4_H_OMEGA_WARN = 2.0


def _warn_if_step_too_large(vehicle: Vehicle, dt, substeps: int) -> None:
    """Warn when the RK4 sub-step is near the stability limit of the wheel-hop mode.

    A run past it need not blow up (lift-off bounds it), so it would otherwise
    return wrong numbers silently. omega uses the rigid-road (stiffest) tire.
    """
    if not all(is_concrete(x) for x in (vehicle.k_s, vehicle.m_u, vehicle.tire.k_t, dt)):
        return
    try:
        omega = math.sqrt(float(vehicle.k_s + vehicle.tire.k_t) / float(vehicle.m_u))
        h = float(dt) / substeps
    except TypeError:  # batched parameter sets: skip
        return
    if h * omega > RK4_H_OMEGA_WARN:
        warnings.warn(
            f"dt / substeps = {h:g} s is near or past RK4's stability limit for the wheel-hop "
            f"mode (omega = sqrt((k_s + k_t)/m_u) = {omega:.1f} rad/s, h omega = {h * omega:.2f} "
            f"> {RK4_H_OMEGA_WARN}): results will be wrong. Use dt <= "
            f"{RK4_H_OMEGA_WARN / omega:.3g} s or more substeps.",
            RuntimeWarning, stacklevel=3)


SINKAGE_WARN_FRACTION = 0.25  # of the wheel diameter


def _warn_if_sinkage_too_deep(vehicle: Vehicle, terrain) -> None:
    """Eq. 18 approximates the wheel arc by a parabola: valid for z_0 << D."""
    if isinstance(terrain, Rigid):
        return
    try:
        z = float(static_sinkage(vehicle, terrain))
        D = float(vehicle.tire.diameter)
    except (TypeError, jax.errors.ConcretizationTypeError):
        return
    if z > SINKAGE_WARN_FRACTION * D:
        warnings.warn(
            f"static sinkage {1e3 * z:.0f} mm on soil {terrain.name!r} exceeds "
            f"{SINKAGE_WARN_FRACTION:g} of the wheel diameter ({1e3 * D:.0f} mm): the rigid-wheel "
            "sinkage formula (paper eq. 18, a small-sinkage approximation) is outside its range.",
            RuntimeWarning, stacklevel=3)


class State(NamedTuple):
    """What the scan carries (SI units)."""

    # (z_s, v_s, z_u, v_u), m and m/s: four arrays, not one stacked vector, so a
    # batched scan never slices a strided column (or pads one in the gradient).
    y: tuple[Array, Array, Array, Array]
    memory: object  # controller memory
    z0: Float[Array, ""]  # last sinkage: predictor base (exact) or the delayed value (unit_delay)
    q0: Float[Array, ""]  # tire compression at which z0 was solved, m (exact mode)
    dzdq: Float[Array, ""]  # dz0/dq there: the predictor's slope (exact mode), 1
    d2zdq2: Float[Array, ""]  # d2z0/dq2 there: its curvature (exact mode), 1/m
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
    y = (z_s0, jnp.zeros_like(z_s0), z_s0, jnp.zeros_like(z_s0))
    q_static = model.vehicle.static_tire_deflection.astype(dtype) + z_static
    return State(y=y, memory=model.controller.init_memory(dtype), z0=z_static, q0=q_static,
                 dzdq=jnp.zeros_like(z_static), d2zdq2=jnp.zeros_like(z_static), z_s0=z_s0,
                 z_r0=z_r0, sums=Sums.zeros(dtype))


def _tire_compression(vehicle: Vehicle, z_u, z_r):
    return vehicle.static_tire_deflection + z_r - z_u


def _accelerations(vehicle: Vehicle, y, F, W):
    z_s, v_s, z_u, v_u = y[0], y[1], y[2], y[3]
    f_susp = vehicle.k_s * (z_s - z_u) + vehicle.c_s * (v_s - v_u)
    a_s = (F - f_susp) / vehicle.m_s
    a_u = (f_susp - F + W - vehicle.static_load) / vehicle.m_u
    return a_s, a_u


def _contact_at(model: Model, z_u, z_r, state: State):
    """`(W, z_0, q, (dz_0/dq, d2z_0/dq2))` at wheel position z_u. Exact mode warm-starts
    the solve from the second-order Taylor predictor of the last period-start solution."""
    q = _tire_compression(model.vehicle, z_u, z_r)
    tire, terrain = model.vehicle.tire, model.terrain
    if model.contact == "unit_delay":
        W, z0 = unit_delay_contact(q, tire, terrain, state.z0)
    elif isinstance(terrain, Rigid):
        W, z0 = rigid_contact(q, tire)
    else:
        dq = q - state.q0
        guess = state.z0 + dq * (state.dzdq + 0.5 * state.d2zdq2 * dq)
        W, z0, slopes = soft_contact(q, tire, terrain, z_guess=guess, with_slope=True)
        return W, z0, q, slopes
    return W, z0, q, (jnp.zeros_like(q), jnp.zeros_like(q))


def _rk4(model: Model, y, F, z_r, state: State, W_start):
    def f(y, W=None):
        if W is None:
            W = _contact_at(model, y[2], z_r, state)[0]
        a_s, a_u = _accelerations(model.vehicle, y, F, W)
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
    W, z0, q0, (dzdq, d2zdq2) = _contact_at(model, y[2], z_r, state)
    a_s, _ = _accelerations(veh, y, F, W)
    obs = Observation(z_s=y[0], v_s=y[1], z_u=y[2], v_u=y[3], z_r=z_r, sinkage=z0, W=W, F=F,
                      a_s=a_s)
    sums = state.sums.add(a_s, obs.susp_defl, (W - veh.static_load) / veh.tire.k_t, obs.power,
                          weight)
    if model.contact == "exact":
        # The stages predict their sinkage from this period-start solution.
        stage_state = state._replace(z0=z0, q0=q0, dzdq=dzdq, d2zdq2=d2zdq2)
    else:
        # unit_delay: the stages use the previous period's sinkage; z0 is kept for the next.
        stage_state = state
    y_next = _rk4(model, y, F, z_r, stage_state, W)
    if model.contact == "exact":
        # Only a warm start from here on (the solve's answer does not depend on
        # it): carrying no tangent for it keeps it out of the gradient's work.
        z0, q0 = jax.lax.stop_gradient(z0), jax.lax.stop_gradient(q0)
    new = State(y=y_next, memory=model.controller.update_memory(state.memory, a_s), z0=z0,
                q0=q0, dzdq=dzdq, d2zdq2=d2zdq2, z_s0=state.z_s0, z_r0=state.z_r0, sums=sums)
    return new, obs



