"""The controller interface.

A controller is a frozen pytree of gains. Once per control period the step
calls `force(vehicle, x, memory)` with the suspension state as deviations from
the static equilibrium on the terrain in use (a levelling system removes static
offsets, docs/model.md section 4); the force is held over the period. After the
period's body acceleration is known, `update_memory` stores whatever the
controller needs next period (VIC's unit-delayed |a_s|).
"""

from __future__ import annotations

import abc
from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._params import Vehicle


class Deviation(NamedTuple):
    """Suspension state measured from the static equilibrium (SI units)."""

    z_s: Float[Array, ""]  # body displacement, m
    v_s: Float[Array, ""]  # body velocity, m/s
    z_u: Float[Array, ""]  # wheel displacement, m
    v_u: Float[Array, ""]  # wheel velocity, m/s
    z_r: Float[Array, ""]  # road elevation, m


class AbstractController(eqx.Module):
    """Base class: subclasses implement `force` (and optionally the memory hooks)."""

    @abc.abstractmethod
    def force(self, vehicle: Vehicle, x: Deviation, memory) -> Float[Array, ""]:
        """Actuator force F, N (+ pushes the body up and the wheel down)."""

    def init_memory(self, dtype):
        """Controller memory at k = 0 (a pytree; default: none)."""
        return jnp.zeros((), dtype)

    def update_memory(self, memory, body_acc: Float[Array, ""]):
        """Memory for the next period given this period's body acceleration a_s, m/s^2."""
        return memory
