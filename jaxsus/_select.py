"""Clipping and maxima by `lax.select`, for the step's hot path.

`jnp.minimum`, `jnp.maximum` and `jnp.clip` differentiate by splitting the
derivative evenly at a tie, and for that the reverse pass stores several arrays
per operation (equality masks, the tie weights) and computes the weights with
divisions. A select stores one mask and needs no weights. Values are identical;
only the derivative at an exact tie differs (it goes to one side whole), a set
of measure zero.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import lax


def _common(x, *bounds):
    x = jnp.asarray(x)
    return jnp.broadcast_arrays(x, *(jnp.asarray(b, x.dtype) for b in bounds))


def clip(x, lo, hi):
    """`x` limited to [lo, hi] (lo <= hi); NaN stays NaN, as with `jnp.clip`."""
    x, lo, hi = _common(x, lo, hi)
    below, above = x < lo, x > hi
    # x's derivative is one mask (not `lax.clamp`: its batching rule fails when only
    # the bounds are batched, e.g. a sweep over m_s)
    return lax.select(below | above, lax.select(below, lo, hi), x)


def at_most(x, hi):
    """`min(x, hi)`; NaN stays NaN."""
    x, hi = _common(x, hi)
    return lax.select(x > hi, hi, x)


def at_least(x, lo):
    """`max(x, lo)`; NaN stays NaN."""
    x, lo = _common(x, lo)
    return lax.select(x < lo, lo, x)
