"""The one loop: `run` scans `step` over a road source; `simulate` runs it over roads in
memory (vmapped over a batch, sharded over devices).

Everything else (batches, parameter sweeps, Monte Carlo over streamed roads, gradients,
tuning) is a JAX transformation of `run`, or `run` over another road source, not a copy.
"""

from __future__ import annotations

from functools import partial

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._metrics import RANGE_METRICS, Metrics, check_metric_names, metric_names_for
from ._model import Model
from ._observers import Comfort, finalise
from . import _convoy
from ._range import warn_if_out_of_range
from ._step import Observation, default_observers, init_state, step
from ._sharding import is_traced, place_roads, resolve_devices, road_mesh, run_sharded
from ._validate import JaxsusError, float_roads


class SimResult(eqx.Module):
    """Output of `simulate`.

    **Fields:**
    - `metrics`: `Metrics` (arrays of shape `(n_roads,)` for a batch, scalars for one road).
    - `trajectory`: `Observation` of arrays `(..., n_steps)` when `trajectory=True`, else None.
    - `t`: period start times, s, shape `(n_steps,)`.
    """

    metrics: Metrics
    trajectory: Observation | None
    t: Float[Array, " steps"]


def cast_model(model: Model, dtype) -> Model:
    """Every parameter leaf as an array of the run's dtype.

    Plain Python numbers (e.g. put in by `eqx.tree_at`) would otherwise be
    static to `filter_jit`, recompiling for every new value. Unsigned 32-bit integer
    leaves are seeds (`Preview.noise_seed`), not parameters, and stay as they are.
    """

    def needs_cast(x):
        if isinstance(x, (bool, np.bool_)):
            return False
        if isinstance(x, (np.ndarray, np.generic, jax.Array)) and x.dtype == np.uint32:
            return False  # a seed: in float32 distinct seeds above 2^24 would collide
        if isinstance(x, jax.Array) and x.dtype == dtype and not x.weak_type:
            return False  # already right
        return isinstance(x, (float, int, np.number)) or eqx.is_inexact_array(x) or (
            isinstance(x, (np.ndarray, jax.Array)) and jnp.issubdtype(x.dtype, jnp.integer))

    leaves, treedef = jax.tree.flatten(model)
    todo = [i for i, x in enumerate(leaves) if needs_cast(x)]
    if todo:
        # One jitted call for all of them: outside jit (e.g. under an unjitted `jax.grad`)
        # each cast would be dispatched on its own, about 17 ms a call for the 25 leaves.
        for i, x in zip(todo, _astype_all(tuple(leaves[i] for i in todo), jnp.dtype(dtype)),
                        strict=True):
            leaves[i] = x
    return jax.tree.unflatten(treedef, leaves)


@partial(jax.jit, static_argnums=1)
def _astype_all(arrays, dtype):
    return tuple(jnp.asarray(a).astype(dtype) for a in arrays)


def lookahead_steps(model: Model) -> int:
    """How many road samples after each period's the step reads: the vehicle's wheelbase
    delay (the front wheel's road is ahead of the rear's) plus the larger of the
    controller's preview and the contact's own look-ahead (`road_lookahead`: the enveloping
    rut soil's window of cells reaches ahead of each wheel; 0 for every other contact)."""
    return model.vehicle.delay_steps + max(model.controller.preview_steps,
                                           model.contact_strategy.road_lookahead(model.terrain))


def advance(model: Model, state, z_r, trajectory: bool = False, observers=None):
    """`step` over the road samples `z_r` (m) from `state`.

    `z_r` holds the n samples of the periods to run, followed by the N =
    `lookahead_steps(model)` samples read beyond them (a previewing controller's window,
    the half car's front wheel) (shape `(n + N,)`). Returns `(state, observations or
    None)`. `observers`: those `state` carries (default: all metrics).
    """
    n_ahead = lookahead_steps(model)
    if _convoy.is_convoy(model):  # the vehicles' steps vmapped, the ruts passed on
        return _convoy.advance(model, state, z_r, trajectory, observers, n_ahead)
    if n_ahead == 0:
        def body(st, zr):
            st, obs = step(model, st, zr, observers=observers)
            return st, (obs if trajectory else None)

        return jax.lax.scan(body, state, z_r)

    # The window is read from the segment's samples by index: no copy per period.
    def body_ahead(st, j):
        ahead = jax.lax.dynamic_slice_in_dim(z_r, j + 1, n_ahead)
        st, obs = step(model, st, z_r[j], observers=observers, ahead=ahead)
        return st, (obs if trajectory else None)

    return jax.lax.scan(body_ahead, state, jnp.arange(z_r.shape[0] - n_ahead))


# --- road sources: what the runner reads its road samples from ----------------------------

def array_source(z_r):
    """The road source over one road in memory, `(n,)` m: `(carry, next)`.

    `next(carry, length[, ahead])` -> `(carry, the next length samples, then the ahead
    samples after them)`; past the end of the road the last sample repeats. The samples
    are read by index from the road itself: scanning the road directly would make a
    batched (vmapped) scan transpose the whole batch into a fresh (steps, roads) array
    first; a segment's transposed copy is small and reused."""
    n = z_r.shape[0]

    def next_(offset, length, ahead=0):
        if ahead == 0:
            return offset + length, jax.lax.dynamic_slice_in_dim(z_r, offset, length)
        idx = jnp.minimum(offset + jnp.arange(length + ahead), n - 1)
        return offset + length, jnp.take(z_r, idx)

    return jnp.zeros((), jnp.int32), next_


def lookahead_source(source, n_steps: int, ahead: int):
    """A road source that also serves the `ahead` samples after each segment, built on a
    `source` that serves segments only (a stream drawn on the fly): its carry holds the
    `ahead` samples already drawn. Past sample `n_steps - 1` the last sample repeats, as
    in `array_source`."""
    src0, next_ = source
    src, first = next_(src0, ahead)

    def next_ahead(carry, length, n_ahead=ahead):
        src, buf, offset = carry
        src, new = next_(src, length)
        full = jnp.concatenate([buf, new])  # samples offset .. offset + length + ahead - 1
        idx = offset + jnp.arange(length + ahead)
        last = jax.lax.dynamic_index_in_dim(
            full, jnp.clip(n_steps - 1 - offset, 0, length + ahead - 1), keepdims=False)
        full = jnp.where(idx >= n_steps, last, full)
        return (src, full[length:], offset + length), full

    return (src, first, jnp.zeros((), jnp.int32)), next_ahead


def run(model: Model, source, n_steps: int, z_r0, *, segment: int | None = None,
        trajectory: bool = False, remat: bool = False, observers=None):
    """The one runner: `n_steps` periods from rest, the road read from `source` in segments.

    `source` is `(carry, next)` (`array_source`, or the stream of `jaxsus.montecarlo`);
    `segment` None reads the whole road at once (one plain scan), else in segments of
    `segment` periods (a shorter last one where it does not divide `n_steps`). `remat`:
    every full segment is checkpointed, so the gradient stores only segment boundaries
    and recomputes each segment, and memory grows like n/segment + segment.
    Returns `(state, observations or None)`: observations `(n_steps,)` per signal.
    """
    src, next_ = source
    if _convoy.is_convoy(model):
        if observers is None:
            observers = _convoy.stack(_convoy.observers(model, jnp.asarray(z_r0).dtype))
        state = _convoy.init_state(model, z_r0, observers)
    else:
        state = init_state(model, z_r0, observers)
    n_ahead = lookahead_steps(model)

    def seg(carry, length):
        src, st = carry
        src, z = next_(src, length, n_ahead) if n_ahead else next_(src, length)
        st, obs = advance(model, st, z, trajectory, observers)
        return (src, st), obs

    if segment is None or segment >= n_steps:
        (_, state), obs = seg((src, state), n_steps)
        return state, obs
    n_seg, rest = divmod(n_steps, segment)
    body = lambda c, _: seg(c, segment)  # noqa: E731
    if remat:
        body = jax.checkpoint(body)
    carry, obs = jax.lax.scan(body, (src, state), None, length=n_seg)
    if trajectory:
        # (segments, periods[, corners]) -> (periods[, corners])
        obs = jax.tree.map(lambda a: a.reshape((-1,) + a.shape[2:]), obs)
    if rest:  # the last, shorter segment
        carry, obs_rest = seg(carry, rest)
        if trajectory:
            obs = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), obs, obs_rest)
    return carry[1], obs


def metrics_of(model: Model, source, n_steps: int, z_r0, *, segment=None, trajectory=False,
               remat=False, names=None):
    """`Metrics` (and observations) of one road from `source`: only the observers of `names`
    (None: all metrics) run, so a left-out metric costs nothing."""
    run_names = names
    if trajectory and names is not None:
        # the trajectory's a_w is the Wk filter's output: it runs whatever the metrics
        run_names = tuple(names) + tuple(k for k in Comfort.provides if k not in names)
    dtype = jnp.asarray(z_r0).dtype
    convoy = _convoy.is_convoy(model)
    observers = (_convoy.stack(_convoy.observers(model, dtype, run_names)) if convoy else
                 default_observers(model, dtype, run_names))
    state, obs = run(model, source, n_steps, z_r0, segment=segment, trajectory=trajectory,
                     remat=remat, observers=observers)
    fin = _convoy.finalise_all if convoy else finalise  # a convoy: a leading vehicle axis
    metrics = Metrics.from_values(fin(observers, state.observers, n_steps, model.dt))
    if names is not None:
        metrics = metrics.select(names)  # an observer may give more than was asked for
    return metrics, obs


# Block length of the forward scan when no remat segment is given: a divisor of the road
# length in this range (else one plain scan). See `_scan_one`.
BLOCK_RANGE = (50, 200)


def _block_length(n: int) -> int | None:
    """The largest divisor of n in `BLOCK_RANGE` (None if there is none)."""
    lo, hi = BLOCK_RANGE
    return next((b for b in range(min(hi, n - 1), lo - 1, -1) if n % b == 0), None)


def _metrics_of_road(model: Model, z_r, trajectory: bool, block: int | None, remat: bool,
                     names):
    return metrics_of(model, array_source(z_r), z_r.shape[0] - model.vehicle.delay_steps,
                      model.vehicle.road_start(z_r), segment=block,
                      trajectory=trajectory, remat=remat, names=names)


@eqx.filter_custom_jvp
def _blocks_forward(model, z_r, *, trajectory, block, names):
    """The forward in blocks of `block` periods; its derivatives through one plain scan.

    The two compute the same values, operation for operation (tests/test_dynamics.py).
    Blocks speed up the forward, but they slow reverse mode without remat: every block's
    stored values would be copied into the whole run's arrays and back out again
    (1024 roads x 10 s: 1.4-1.7 x slower under jit, about 1.1 x unjitted;
    docs/performance.md, Update 7). A plain scan writes them in place.
    """
    return _metrics_of_road(model, z_r, trajectory, block, False, names)


@_blocks_forward.def_jvp
def _blocks_forward_jvp(primals, tangents, *, trajectory, block, names):
    # Differentiate only the leaves that have a tangent (None: a symbolic zero), so no
    # zero tangent is propagated through the scan.
    is_none = lambda x: x is None  # noqa: E731
    p_leaves, treedef = jax.tree.flatten(primals, is_leaf=is_none)
    t_leaves = jax.tree.leaves(tangents, is_leaf=is_none)
    live = [i for i, t in enumerate(t_leaves) if t is not None]

    def plain(*x):
        leaves = list(p_leaves)
        for i, xi in zip(live, x, strict=True):
            leaves[i] = xi
        model, z_r = jax.tree.unflatten(treedef, leaves)
        metrics, obs = _metrics_of_road(model, z_r, trajectory, None, False, names)
        if trajectory:
            # The blocked forward's reshape, a no-op on the values: under jit(vmap), JAX
            # (0.10) returns the observations with the batch axis misplaced when the
            # rule's outputs are batched along another axis than the function's.
            obs = jax.tree.map(lambda a: a.reshape((-1, block) + a.shape[1:]).reshape(a.shape),
                               obs)
        return metrics, obs

    return jax.jvp(plain, [p_leaves[i] for i in live], [t_leaves[i] for i in live])


def _scan_one(model: Model, z_r, trajectory: bool, segment: int | None, names=None):
    n = z_r.shape[0] - model.vehicle.delay_steps  # the periods (the half car's front is ahead)
    if segment is not None and segment < n:
        return _metrics_of_road(model, z_r, trajectory, segment, True, names)
    block = _block_length(n)
    if block is None:
        return _metrics_of_road(model, z_r, trajectory, None, False, names)
    return _blocks_forward(model, z_r, trajectory=trajectory, block=block, names=names)


NONFINITE_MESSAGE = ("jaxsus.simulate: non-finite metrics (the run diverged: check dt, gains "
                     "and ranges)")


def _check_finite(metrics):
    return eqx.error_if(metrics, ~metrics.all_finite(), NONFINITE_MESSAGE)


def _scan_batch(model, roads, trajectory, segment, names=None):
    """`_scan_one` vmapped over the leading (road) axis."""
    return jax.vmap(lambda r: _scan_one(model, r, trajectory, segment, names))(roads)


@eqx.filter_jit
def _simulate(model, roads, trajectory, segment, names):
    if roads.ndim == 1:
        return _scan_one(model, roads, trajectory, segment, names)
    return _scan_batch(model, roads, trajectory, segment, names)


def simulate(model: Model, roads, *, metrics=None, trajectory: bool = False,
             remat_segment: int | None = None, throw: bool = True,
             devices="auto", range_warning: bool = True) -> SimResult:
    """Simulate one road `(n_steps,)` or a batch `(n_roads, n_steps)` of road elevations, m.

    One road sample per control period `model.dt`. A `HalfCar` runs both wheels on each
    road profile: at period k the rear wheel is on sample k and the front on sample
    k + N_L (`vehicle.delay_steps`), so a road of n samples runs n - N_L periods; its
    per-corner metrics have a trailing corner axis (front, rear). A `Convoy` (on a
    `RutTerrain`) runs its n vehicles in one scan, vehicle k (0 the lead) with its last
    wheel on sample j + (n - 1 - k) P at period j (P = `Convoy.spacing_steps`), so a road
    of n_s samples runs n_s - `Convoy.delay_steps` periods; every metric gains a vehicle
    axis after the road axis (before the corner axis). The computation runs in the
    roads' floating dtype (float64 or float32); the model is cast to it.

    **Arguments:**
    - `metrics`: which metrics to compute: None (default: all of `METRIC_NAMES`), or
      a selection of them, e.g. `CORE_METRICS` (the six of docs/model.md section 6).
      The others come back as None and their work is compiled out: without the
      comfort metrics the ISO 2631-1 Wk filter does not run (on CPU 1.2-1.4 x
      faster). The selected metrics equal a full run's to rounding (XLA may fuse
      the smaller program differently; bitwise for `CORE_METRICS` in our tests).
    - `trajectory`: also return the signals at every period start (memory ~ roads x steps).
    - `remat_segment`: checkpoint every this many periods, bounding reverse-mode
      memory (gradients recompute each segment once). None: no checkpointing.
    - `throw`: raise `JaxsusError` if any metric is non-finite (a diverged run, or
      NaN roads) instead of returning NaN. Inside your own `jit`/`grad` the check
      is an in-graph `eqx.error_if` (skipped on the sharded path, where it could
      deadlock the devices; use `metrics.all_finite()` there).
    - `devices`: where a batch runs. "auto" (default): sharded over all local
      devices when there are several (GPUs, or CPU devices made with
      `jaxsus.use_host_devices()`), else on the default device; None: never
      shard; or a list of devices. Results do not depend on the choice. Roads
      that lie elsewhere are copied onto the devices on every call (numpy roads
      straight from host memory); for repeated runs on one batch, place it once
      with `jaxsus.shard_roads(roads, devices)`.
    - `range_warning`: one `RuntimeWarning` when a road leaves the model's range
      (docs/model.md section 14): lift-off in more than 1 % of its periods
      (`liftoff_fraction`), or the travel exceeded without end stops
      (`end_stop_fraction`). Checked on concrete results only (not inside your own
      `jit`/`grad`), and only from the metrics computed. False: no such warning (the
      batch runners warn once for the whole run instead).

    jit-compiled; differentiate with `jax.grad`, batch models with `jax.vmap`.
    """
    roads = float_roads(roads)
    if roads.ndim not in (1, 2):
        raise JaxsusError(f"roads must have shape (n_steps,) or (n_roads, n_steps), "
                          f"got {roads.shape}")
    if roads.shape[-1] < 1:
        raise JaxsusError("roads must hold at least one sample per road")
    n_delay = model.vehicle.delay_steps
    if n_delay and roads.shape[-1] <= n_delay:
        what = ("a convoy's road must hold more than (n - 1) (G + N_L) + N_L = {} samples (the "
                "lead's first wheel starts on that sample)" if _convoy.is_convoy(model) else
                "a half-car road must hold more than N_L = {} samples (the front wheel starts "
                "on sample N_L)")
        raise JaxsusError(f"{what.format(n_delay)}, got {roads.shape[-1]}")
    if remat_segment is not None and int(remat_segment) < 1:
        raise JaxsusError(f"remat_segment must be >= 1 or None, got {remat_segment}")
    available = metric_names_for(model.vehicle, model.terrain)
    names = check_metric_names(metrics, available)
    names = None if len(names) == len(available) else names  # all: nothing to drop
    seg = None if remat_segment is None else int(remat_segment)
    devs = resolve_devices(devices)
    mesh = None
    if roads.ndim == 2 and devs is not None:
        if len(devs) > 1:
            mesh = road_mesh(devs)
            roads = place_roads(roads, mesh)  # numpy roads go straight to their devices
        elif not isinstance(devices, str):
            roads = jax.device_put(roads, devs[0])  # the computation follows its input
    roads = jnp.asarray(roads)
    model = cast_model(model, roads.dtype)
    if mesh is None:
        metrics, obs = _simulate(model, roads, bool(trajectory), seg, names)
    else:
        metrics, obs = run_sharded(_scan_batch, model, roads, mesh, bool(trajectory), seg, names)
    if throw:
        if is_traced(metrics):
            # Inside the caller's jit/grad/vmap: an in-graph check. Not on the sharded
            # path, where a host callback raising on one device deadlocks the others.
            if mesh is None:
                metrics = _check_finite(metrics)
        elif not bool(metrics.all_finite()):  # one program for every metric
            raise JaxsusError(NONFINITE_MESSAGE)
    if range_warning and not is_traced(metrics):  # e.g. under grad some metrics are known
        ranged = {k: getattr(metrics, k) for k in RANGE_METRICS}
        if roads.ndim == 1 and _convoy.is_convoy(model):  # one road: not one per vehicle
            ranged = {k: None if v is None else v[None] for k, v in ranged.items()}
        warn_if_out_of_range(ranged, model.vehicle)
    t = model.dt * jnp.arange(roads.shape[-1] - n_delay, dtype=roads.dtype)
    return SimResult(metrics=metrics, trajectory=obs, t=t)
