"""Passive suspension: no actuator force."""

from __future__ import annotations

import jax.numpy as jnp

from ._base import AbstractMemorylessController


class Passive(AbstractMemorylessController):
    """F = 0."""

    def force(self, vehicle, x, memory):
        return jnp.zeros_like(x.z_s)
