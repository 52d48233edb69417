"""The controller interface.

A controller is a frozen pytree of gains. Once per control period the step
calls `force(vehicle, x, memory)` with the suspension state as deviations from
the static equilibrium on the terrain in use (a levelling system removes static
offsets, docs/model.md section 4); the force is held over the period. After the
period's body acceleration is known, `update_memory` stores whatever the
controller needs next period (VIC's unit-delayed |a_s|, and with a tracked
reference its low-passed wheel position).
"""

from __future__ import annotations

import abc
from typing import ClassVar, NamedTuple

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..vehicles import Vehicle


class Deviation(NamedTuple):
    """Suspension state measured from the static equilibrium (SI units)."""

    z_s: Float[Array, ""]  # body displacement, m
    v_s: Float[Array, ""]  # body velocity, m/s
    z_u: Float[Array, ""]  # wheel displacement, m
    v_u: Float[Array, ""]  # wheel velocity, m/s
    z_r: Float[Array, ""]  # road elevation, m
    # the coming road samples z_r[k+1..k+N] - z_r0, m, shape (N,), for a controller that
    # previews N samples (`preview_steps`); None for the others
    preview: Float[Array, " N"] | None = None


class AbstractController(eqx.Module):
    """Base class: a controller implements `force`, `init_memory` and `update_memory`.

    A controller is a component of the step with its own carry (the memory): `init_memory`
    gives it at k = 0, `force` reads it, `update_memory` gives next period's. Controllers
    without memory subclass `AbstractMemorylessController`, which implements the two
    memory hooks (equinox's abstract/final rule: only abstract methods are overridden).
    """

    # How many road samples ahead the controller reads (`Deviation.preview`); a previewing
    # controller (`Preview`) defines it from its gains.
    preview_steps: ClassVar[int] = 0

    @abc.abstractmethod
    def force(self, vehicle: Vehicle, x: Deviation, memory) -> Float[Array, ""]:
        """Actuator force F, N (+ pushes the body up and the wheel down)."""

    @abc.abstractmethod
    def init_memory(self, dtype):
        """Controller memory at k = 0 (a pytree)."""

    @abc.abstractmethod
    def update_memory(self, memory, body_acc: Float[Array, ""], x: Deviation, dt):
        """Memory for the next period given this period's body acceleration a_s (m/s^2),
        the state `x` the period started from and the period `dt` (s)."""


class AbstractMemorylessController(AbstractController):
    """Base class of controllers with no memory (Passive, LQR, Skyhook): `force` only."""

    def init_memory(self, dtype):
        return jnp.zeros((), dtype)  # a placeholder leaf: every controller carries one

    def update_memory(self, memory, body_acc, x, dt):
        return memory
