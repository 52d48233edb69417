"""Rigid road: no sinkage; the tire force is k_t max(0, q)."""

from __future__ import annotations

from typing import ClassVar

import jax.numpy as jnp

from .._params import Tire
from ._base import AbstractContact


def rigid_contact(q, tire: Tire):
    """Tire force on a rigid road, W = k_t max(0, q), N; sinkage 0."""
    q = jnp.asarray(q)
    return tire.k_t * jnp.maximum(q, 0.0), jnp.zeros_like(q)


class RigidContact(AbstractContact):
    """The contact on `Rigid()` ground, whatever `Model.contact` says (no carry)."""

    name: ClassVar[str] = "rigid"

    def static_sinkage(self, vehicle, terrain):
        return jnp.zeros(())  # whatever the terrain: this contact never sinks

    def check(self, vehicle, terrain):
        pass  # nothing can go wrong on rigid ground

    def road_lookahead(self, terrain):
        return 0  # the wheel reads its own road sample only

    def init(self, vehicle, terrain, z_static, q_static):
        return None

    def start(self, vehicle, terrain, q, carry):
        W, z0 = rigid_contact(q, vehicle.tire)
        return W, z0, None, None

    def stage(self, vehicle, terrain, q, stage):
        return rigid_contact(q, vehicle.tire)[0]
