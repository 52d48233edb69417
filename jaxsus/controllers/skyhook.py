"""Ideal (active) skyhook damping: the classic baseline."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._validate import check_nonnegative
from ._base import AbstractMemorylessController


DEFAULT_C_SKY = 5000.0  # N s/m, about 0.6 of critical for the default body mode


class Skyhook(AbstractMemorylessController):
    """F = -c_sky v_s: a damper from the body to an inertial 'sky'.

    **Fields:** `c_sky`: skyhook damping, N s/m (>= 0). Default 5000 N s/m
    (about 0.6 of critical for the default body mode).
    """

    c_sky: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=DEFAULT_C_SKY)

    def __check_init__(self):
        check_nonnegative("skyhook.c_sky", self.c_sky, "N s/m")

    def force(self, vehicle, x, memory):
        return -self.c_sky * x.v_s
