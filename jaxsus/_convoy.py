"""The runner's part of a `Convoy` (vehicles/convoy.py): its state, its period, its metrics.

A convoy's state is every vehicle's `State` stacked on a leading vehicle axis; a period is
the one `step` vmapped over the vehicles (each on its own sample of the one profile), then
the rut soil's cells passed on from each vehicle to the one behind (`contacts.rut.
pass_cells`). `_simulate.run` and `metrics_of` call these for a convoy and nothing else
changes: segments, remat, batches of roads and sharding wrap it as they wrap one vehicle.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ._metrics import metric_names_for
from ._observers import finalise, observers_for
from ._step import init_state as _init_one, step
from .contacts.rut import inlet_length, pass_cells


def is_convoy(model) -> bool:
    from .vehicles import Convoy

    return isinstance(model.vehicle, Convoy)


def solo(model):
    """The model of one vehicle of the convoy (the same terrain, controller, actuator)."""
    return eqx.tree_at(lambda m: m.vehicle, model, model.vehicle.vehicle)


def stack(trees):
    return jax.tree.map(lambda *x: jnp.stack(x), *trees)


def grounds(model, dtype):
    """Each vehicle's `(ground, static sinkage)`, lead first: the ground its first wheel
    meets in steady rolling (m: 0 virgin for the lead, else the steady maximum the vehicle
    ahead's last wheel left) and its wheels' steady sinkage on it (m)."""
    one = solo(model)
    contact, veh, terrain = one.contact_strategy, one.vehicle, one.terrain
    ground, out = jnp.zeros((), dtype), []
    for _ in range(model.vehicle.n):
        z = jnp.asarray(contact.static_sinkage(veh, terrain, ground=ground)).astype(dtype)
        out.append((ground, z))
        ground = z if veh.n_corners == 1 else z[-1]
    return out


def observers(model, dtype, names=None):
    """Each vehicle's metric observers (its own static sinkage where a metric needs it), as
    a list, lead first."""
    one = solo(model)
    if names is None:
        names = metric_names_for(one.vehicle, one.terrain)
    base = observers_for(names, one, dtype)
    out = []
    for _, z in grounds(model, dtype):
        out.append(tuple(eqx.tree_at(lambda o: o.z_static, o, z) if hasattr(o, "z_static")
                         else o for o in base))
    return out


def init_state(model, z_r0, observers_stacked):
    """Every vehicle's state at k = 0 (steady rolling in the rut of the one ahead), stacked.
    `z_r0`: `Convoy.road_start` of the road (leading vehicle axis); `observers_stacked`:
    `stack(observers(...))`."""
    observer_list = [jax.tree.map(lambda x, k=k: x[k], observers_stacked)
                     for k in range(model.vehicle.n)]
    one, cv = solo(model), model.vehicle
    dtype = jnp.asarray(z_r0).dtype
    n_in = inlet_length(cv.gap_steps, one.terrain)
    n_in = max(n_in, one.terrain.n_sub)  # one vehicle alone: the gap is not used
    states = [_init_one(one, z_r0[k], obs, convoy=(g, n_in))
              for k, ((g, _), obs) in enumerate(zip(grounds(model, dtype), observer_list,
                                                     strict=True))]
    return stack(states)


def advance(model, state, z_r, trajectory, observers_stacked, n_ahead: int):
    """The convoy's periods over the road samples `z_r` (the periods' samples, then the
    `n_ahead` read beyond them): at period j vehicle k's last wheel is on sample j +
    `offsets[k]`, and its own look-ahead (preview, front wheel) follows that sample."""
    one = solo(model)
    # the front wheel's delay, then the preview or the contact's look-ahead (as
    # `_simulate.lookahead_steps`)
    n_own = one.vehicle.delay_steps + max(one.controller.preview_steps,
                                          one.contact_strategy.road_lookahead(one.terrain))
    offsets = jnp.asarray(model.vehicle.offsets, jnp.int32)

    def body(st, j):
        def vehicle(st_k, off, obs_k):
            i = j + off
            ahead = jax.lax.dynamic_slice_in_dim(z_r, i + 1, n_own) if n_own else None
            return step(one, st_k, z_r[i], observers=obs_k, ahead=ahead)
        st, obs = jax.vmap(vehicle)(st, offsets, observers_stacked)
        st = st._replace(contact=pass_cells(st.contact))  # the ruts move down the line
        return st, (obs if trajectory else None)

    return jax.lax.scan(body, state, jnp.arange(z_r.shape[0] - n_ahead))


def finalise_all(observers_stacked, carries, n_steps, dt) -> dict:
    """Every vehicle's metrics: name -> array with a leading vehicle axis."""
    return jax.vmap(lambda o, c: finalise(o, c, n_steps, dt))(observers_stacked, carries)
