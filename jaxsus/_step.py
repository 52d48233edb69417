"""The one pure step (docs/model.md sections 2, 4, 5): `init_state` and `step`.

`step(model, state, z_r)` advances one control period: the controller's command
and the road sample are computed at the period start and held; the actuator
(`_actuator.py`, docs/model.md section 10) limits the command and gives the
applied force at every RK4 stage time (constant for the ideal actuator); the
state is advanced by classical RK4 (`substeps` equal sub-steps), the contact
strategy giving the tire force at every evaluation of the vehicle's vector field
(`vehicles/`). The metric observers (`_observers.py`) accumulate each period's
signals as the state is carried, so no metric needs the time history (the ISO
2631-1 Wk filter among them). The loop over periods lives in `_simulate.py`.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._metrics import metric_names_for
from ._model import Model
from ._observers import observers_for
from .contacts import AbstractSubsteppedContact
from .controllers import Deviation


class State(NamedTuple):
    """What the scan carries (SI units): the vehicle's physics and each component's carry."""

    # The vehicle's state (quarter car: z_s, v_s, z_u, v_u, in m and m/s): arrays in a
    # tuple, not one stacked vector, so a batched scan never slices a strided column.
    y: tuple
    rest: tuple  # the vehicle's state at rest (static equilibrium), where deviations start
    z_r0: Float[Array, ""]  # road elevation at k = 0, m
    actuator: Float[Array, ""]  # the actuator's carry: applied force at the period start, N
    memory: Any  # the controller's carry (e.g. VIC's delayed |a_s|)
    contact: Any  # the contact's carry (e.g. the exact solve's warm start)
    observers: tuple  # one carry per metric observer (`_observers.py`)

    @property
    def z_s0(self):
        """Static equilibrium of body and wheel, m (the quarter car's rest z_s)."""
        return self.rest[0]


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
    saturated: Array  # bool: a force or power limit cut the command this period
    end_stop_force: Array  # the end stops' force on the body, N (0 within the travel or
    # without end stops)
    # a_s weighted by ISO 2631-1 Wk (filter started at rest at k = 0), m/s^2; None when
    # the run computes no comfort metric (the filter does not run)
    a_w: Array | None
    # a sub-stepped contact's signals of the period (the rut soil's `SoilSignals`: the
    # period's dissipation and released cells); None for the other contacts
    soil: Any = None

    @property
    def susp_defl(self):
        return self.z_s - self.z_u

    @property
    def power(self):
        return self.F * (self.v_s - self.v_u)


def default_observers(model: Model, dtype, names=None):
    """The metric observers for `names` (default: every metric of the vehicle,
    `metric_names_for(model.vehicle, model.terrain)`)."""
    if names is None:
        names = metric_names_for(model.vehicle, model.terrain)
    return observers_for(names, model, dtype)


def per_corner(vehicle, carry):
    """A component's carry at k = 0 (made for one corner) with a trailing corner axis for
    a vehicle of several corners (the same carry at each corner); unchanged for one."""
    if vehicle.n_corners == 1:
        return carry
    n = vehicle.n_corners
    return jax.tree.map(lambda x: jnp.broadcast_to(x, jnp.shape(x) + (n,)), carry)


def init_state(model: Model, z_r0, observers=None, convoy=None) -> State:
    """Static equilibrium on the terrain in use, at rest (docs/model.md section 2).

    `z_r0`: the road elevation at k = 0, m (one per corner for a vehicle of several:
    `vehicle.road_start(z_r)`). `observers`: the metric observers the state carries
    (default: all metrics). `convoy`: None, or for one vehicle of a convoy on the rut soil
    `(ground, n_inlet)`: the steady rut (m) the vehicle ahead left and the cells of its
    inlet ring (`RutContact.init`)."""
    z_r0 = jnp.asarray(z_r0)
    dtype = z_r0.dtype
    if observers is None:
        observers = default_observers(model, dtype)
    veh, contact = model.vehicle, model.contact_strategy
    if convoy is None:
        z_static = contact.static_sinkage(veh, model.terrain).astype(dtype)
    else:
        z_static = contact.static_sinkage(veh, model.terrain, ground=convoy[0]).astype(dtype)
    y = veh.rest_state(z_static, z_r0)
    q_static = veh.static_tire_deflection.astype(dtype) + z_static
    carry = (contact.init(veh, model.terrain, z_static, q_static) if convoy is None else
             contact.init(veh, model.terrain, z_static, q_static, convoy=convoy))
    return State(y=y, rest=y, z_r0=z_r0, actuator=per_corner(veh, model.actuator.init(dtype)),
                 memory=per_corner(veh, model.controller.init_memory(dtype)),
                 contact=carry, observers=tuple(ob.init(dtype) for ob in observers))


def _rk4(model: Model, y, force_at, z_r, stage, W_start):
    """Advance y over one period with z_r held; W from the contact at every stage.

    `force_at(t)`: the applied force t s after the period start (the actuator's).
    """
    veh, terrain, contact = model.vehicle, model.terrain, model.contact_strategy

    def f(y, t, W=None):
        if W is None:
            W = contact.stage(veh, terrain, veh.tire_compression(y, z_r), stage)
        return veh.vector_field(y, force_at(t), W)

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


def _rk4_substepped(model: Model, y, force_at, z_r, stage):
    """Advance y over one period in the sub-stepped contact's `substeps` RK4 sub-steps,
    z_r held; the contact's stage carried through them (`AbstractSubsteppedContact`): W
    from the contact at every stage, the contact told each sub-step's end state. A contact
    with a state of its own x (`contact.integrates`) has x's RK4 stages at the same stage
    times as y's; for the others x is `()` and adds nothing to the program.

    Returns `(y, stage)` at the period's end."""
    veh, terrain, contact = model.vehicle, model.terrain, model.contact_strategy
    n = contact.substeps(terrain)
    h = model.dt / n
    integrates = contact.integrates(terrain)  # static

    # The four RK4 stages in a loop of one contact solve (a smaller program to trace and
    # compile: one solve site for them all), summed in RK4's order k1 + 2 k2 + 2 k3 + k4.
    c_stage = jnp.asarray([0.0, 0.5, 0.5, 1.0], h.dtype)
    w_stage = jnp.asarray([1.0, 2.0, 2.0, 1.0], h.dtype)

    def body(i, c):
        y, stage = c
        stage = contact.substep_start(veh, terrain, stage)
        x = contact.state(stage) if integrates else ()
        t0 = h * i

        # each stage's solve starts from the one before (the end solve from the last)
        def rk_stage(j, c):
            k, acc, guess = c  # k and acc: (y's, x's)
            a = c_stage[j] * h
            yj, xj = jax.tree.map(lambda v, kv: v + a * kv, (y, x), k)  # stage 1: y + 0 k
            W, kx, guess = contact.stage_solve(veh, terrain, veh.tire_compression(yj, z_r),
                                               stage, xj, guess)
            k = (veh.vector_field(yj, force_at(t0 + a), W), kx)
            return k, jax.tree.map(lambda s, kv: s + w_stage[j] * kv, acc, k), guess
        zero = jax.tree.map(jnp.zeros_like, (y, x))
        _, acc, guess = jax.lax.fori_loop(0, 4, rk_stage,
                                          (zero, zero, contact.warm_start(stage)))
        y, x = jax.tree.map(lambda v, s: v + (h / 6.0) * s, (y, x), acc)
        return y, contact.substep_end(veh, terrain, veh.tire_compression(y, z_r), stage, x,
                                      guess)
    return jax.lax.fori_loop(0, n, body, (y, stage))


def _wheel_roads(veh, z_r, ahead, n: int, z_r0):
    """Each wheel's road samples k .. k + n (m, relative to its road at k = 0: small
    numbers, no rounding of absolute heights in float32) from the last wheel's sample `z_r`
    and the `ahead` samples after it: the quarter car's `(n + 1,)`; the half car's `(2,
    n + 1)`, the front wheel's (N_L samples further on) first."""
    profile = jnp.concatenate([jnp.asarray(z_r)[None], ahead])
    if veh.n_corners == 1:
        return profile[:n + 1] - z_r0
    d = veh.delay_steps
    return jnp.stack([profile[d:d + n + 1], profile[:n + 1]]) - z_r0[:, None]


def step(model: Model, state: State, z_r, weight=1.0, observers=None, ahead=None
         ) -> tuple[State, Observation]:
    """Advance one control period with the road sample `z_r` (m) held over it.

    `weight` (0 or 1) masks padded periods out of the metric sums. `observers`: the
    metric observers `state` was made with (default: all metrics, as `init_state`).
    `ahead`: the coming road samples z_r[k+1..k+N], m, for a controller that previews
    N = `model.controller.preview_steps` samples (None for the others); for a vehicle
    whose wheels follow one another on the profile (the half car) `z_r` is the last
    wheel's sample and `ahead` the `vehicle.delay_steps + N` samples after it. A contact
    that reads the road ahead of each wheel (`contact.road_lookahead(terrain)` = N_c > 0,
    the enveloping rut soil) needs `vehicle.delay_steps + max(N, N_c)` samples
    (`_simulate.lookahead_steps`).
    """
    y = state.y
    veh, act = model.vehicle, model.actuator
    contact = model.contact_strategy
    if observers is None:
        observers = default_observers(model, state.z_r0.dtype)
    n_c = contact.road_lookahead(model.terrain)
    wheel_roads = None
    if n_c:  # a Python branch: the other contacts' program is unchanged
        wheel_roads = _wheel_roads(veh, z_r, ahead, n_c, state.z_r0)
        n_ctrl = veh.delay_steps + model.controller.preview_steps
        ahead = ahead[:n_ctrl] if n_ctrl else None  # what the vehicle and controller read
    # the road at each corner and each corner's preview window (the quarter car: as given)
    z_r, ahead = veh.road_at_corners(z_r, ahead, model.controller.preview_steps)
    (z_s, v_s, z_u, v_u), = veh.corner_states(y, state.rest)
    dev = Deviation(z_s=z_s, v_s=v_s, z_u=z_u, v_u=v_u, z_r=z_r - state.z_r0,
                    preview=None if ahead is None else ahead - state.z_r0)

    def command(dev, memory, v_rel):  # the controller's command and the actuator's limits
        u = model.controller.force(veh, dev, memory)
        return (u, *act.limit(u, v_rel))

    # Checkpointed: reverse mode keeps the command's few inputs and recomputes the rest
    # (cheap) instead of storing every intermediate per road and period (VIC: 19 of
    # them). No effect on the forward pass; inside the scan CSE cannot undo it.
    u, u_s, saturated = jax.checkpoint(command, prevent_cse=False)(dev, state.memory,
                                                                   v_s - v_u)

    def force_at(t):
        return act.force_at(state.actuator, u_s, t)

    F = force_at(0.0)  # applied at the period start
    q0 = veh.tire_compression(y, z_r)
    if n_c:
        W, z0, stage, carry = contact.start(veh, model.terrain, q0, state.contact,
                                            road=wheel_roads)
    else:
        W, z0, stage, carry = contact.start(veh, model.terrain, q0, state.contact)
    a_s = veh.body_acceleration(veh.vector_field(y, F, W))
    zs_abs, vs_abs, zu_abs, vu_abs = veh.corner_signals(y)
    obs = Observation(z_s=zs_abs, v_s=vs_abs, z_u=zu_abs, v_u=vu_abs, z_r=z_r, sinkage=z0, W=W, F=F,
                      a_s=a_s, u=u, saturated=saturated, end_stop_force=veh.end_stop_force(y),
                      a_w=None)
    # A contact with state inside the period (the rut soil): sub-stepped, its signals of
    # the period shown to the observers. A Python-level branch: the other contacts'
    # program is unchanged.
    substepped = isinstance(contact, AbstractSubsteppedContact)
    if substepped:
        y_next, stage = _rk4_substepped(model, y, force_at, z_r, stage)
        carry, signals = contact.finish(veh, model.terrain, stage)
        obs = obs._replace(soil=signals)
    carries = []
    for ob, c in zip(observers, state.observers, strict=True):
        c, a_w = ob.update(c, obs, weight)
        carries.append(c)
        if a_w is not None:
            obs = obs._replace(a_w=a_w)
    if not substepped:
        y_next = _rk4(model, y, force_at, z_r, stage, W)
    new = State(y=y_next, rest=state.rest, z_r0=state.z_r0, actuator=force_at(model.dt),
                memory=model.controller.update_memory(state.memory, a_s, dev, model.dt),
                contact=carry,
                observers=tuple(carries))
    return new, obs
