"""The one loop: `simulate` scans `step` over a road (or vmaps over a batch).

Everything else (batches, parameter sweeps, gradients, tuning) is a JAX
transformation of this function, not a copy of it.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._metrics import Metrics
from ._model import Model, Observation, init_state, step
from ._validate import JaxsusError, is_concrete


class SimResult(eqx.Module):
    """Output of `simulate`.

    **Fields:**
    - `metrics`: `Metrics` (arrays of shape `(n_roads,)` for a batch, scalars for one road).
    - `trajectory`: `Observation` of arrays `(..., n_steps)` when `trajectory=True`, else None.
    - `t`: period start times, s, shape `(n_steps,)`.
    """

    metrics: Metrics
    trajectory: Observation | None
    t: Float[Array, "steps"]


def _cast(model: Model, dtype) -> Model:
    return jax.tree.map(lambda x: x.astype(dtype) if eqx.is_inexact_array(x) else x, model)


def _scan_one(model: Model, z_r, trajectory: bool, segment: int | None):
    n = z_r.shape[0]
    state = init_state(model, z_r[0])

    def body(st, x):
        zr, w = x
        st, obs = step(model, st, zr, w)
        return st, (obs if trajectory else None)

    weights = jnp.ones_like(z_r)
    if segment is None or segment >= n:
        state, obs = jax.lax.scan(body, state, (z_r, weights))
    else:
        # Segmented checkpointing: the gradient stores only segment boundaries
        # and recomputes each segment, so memory grows like n/segment + segment.
        n_seg = math.ceil(n / segment)
        pad = n_seg * segment - n
        zr_p = jnp.concatenate([z_r, jnp.full((pad,), z_r[-1], z_r.dtype)]).reshape(n_seg, segment)
        w_p = jnp.concatenate([weights, jnp.zeros((pad,), z_r.dtype)]).reshape(n_seg, segment)

        @jax.checkpoint
        def seg_body(st, xs):
            return jax.lax.scan(body, st, xs)

        state, obs = jax.lax.scan(seg_body, state, (zr_p, w_p))
        if trajectory:
            obs = jax.tree.map(lambda a: a.reshape(-1)[:n], obs)
    metrics = Metrics.from_sums(state.sums, n)
    return metrics, obs


@eqx.filter_jit
def _simulate(model, roads, trajectory, segment, throw):
    fn = lambda r: _scan_one(model, r, trajectory, segment)  # noqa: E731
    if roads.ndim == 1:
        metrics, obs = fn(roads)
    else:
        metrics, obs = jax.vmap(fn)(roads)
    if throw:
        metrics = eqx.error_if(
            metrics, ~metrics.all_finite(),
            "jaxsus.simulate: non-finite metrics (the run diverged: check dt, gains and ranges)",
        )
    return metrics, obs


def simulate(model: Model, roads, *, trajectory: bool = False, remat_segment: int | None = None,
             throw: bool = True) -> SimResult:
    """Simulate one road `(n_steps,)` or a batch `(n_roads, n_steps)` of road elevations, m.

    One road sample per control period `model.dt`. The computation runs in the
    roads' floating dtype (float64 or float32); the model is cast to it.

    **Arguments:**
    - `trajectory`: also return the signals at every period start (memory ~ roads x steps).
    - `remat_segment`: checkpoint every this many periods, bounding reverse-mode
      memory (gradients recompute each segment once). None: no checkpointing.
    - `throw`: raise if any metric is non-finite (a diverged run) instead of returning NaN.

    jit-compiled; differentiate with `jax.grad`, batch models with `jax.vmap`.
    """
    roads = jnp.asarray(roads)
    if not jnp.issubdtype(roads.dtype, jnp.floating):
        roads = roads.astype(jnp.result_type(float))
    if roads.ndim not in (1, 2):
        raise JaxsusError(f"roads must have shape (n_steps,) or (n_roads, n_steps), "
                          f"got {roads.shape}")
    if roads.shape[-1] < 1:
        raise JaxsusError("roads must hold at least one sample per road")
    if is_concrete(roads) and not bool(np.all(np.isfinite(np.asarray(roads)))):
        raise JaxsusError("roads contain NaN or inf")
    if remat_segment is not None and int(remat_segment) < 1:
        raise JaxsusError(f"remat_segment must be >= 1 or None, got {remat_segment}")
    model = _cast(model, roads.dtype)
    metrics, obs = _simulate(model, roads, bool(trajectory),
                             None if remat_segment is None else int(remat_segment), bool(throw))
    t = model.dt * jnp.arange(roads.shape[-1], dtype=roads.dtype)
    return SimResult(metrics=metrics, trajectory=obs, t=t)
