"""The paper's ECU shortcut: W from the previous period's sinkage, then z_0 = f(W).

A fixed-point iteration with slope -k_t / k_soil: it diverges (period-2
oscillation) when the soil is softer than the tire, which is the case for the
default sandy loam. Offered only as an explicit option, with a warning.
"""

from __future__ import annotations

from typing import ClassVar

import jax.numpy as jnp

from .._params import Tire
from ..vehicles import Vehicle
from .._soil import Rigid, sinkage
from .._validate import warn
from ._base import AbstractSoilContact, concrete_floats, static_soil_stiffness
from .rigid import rigid_contact


def unit_delay_contact(q, tire: Tire, terrain, z0_prev):
    """`(W, z_0_new)`: W = k_t max(0, q - z0_prev), z_0_new = f(W)."""
    if isinstance(terrain, Rigid):
        return rigid_contact(q, tire)
    W = tire.k_t * jnp.maximum(q - z0_prev, 0.0)
    return W, sinkage(terrain, W, tire.width, tire.diameter)


def warn_if_unit_delay_diverges(vehicle: Vehicle, terrain) -> bool:
    """Warn (and return True) when the unit-delay loop diverges: k_t > k_soil."""
    if isinstance(terrain, Rigid):
        return False
    vals = concrete_floats(static_soil_stiffness(vehicle, terrain), vehicle.tire.k_t)
    if vals is None:
        return False
    k_soil, k_t = vals
    if k_t > k_soil:
        warn(f"contact='unit_delay' diverges on this soil: the tire (k_t = {k_t / 1e3:.0f} kN/m) "
             f"is stiffer than the soil under the static load (k_soil = {k_soil / 1e3:.0f} "
             "kN/m), so the delayed sinkage oscillates with period 2. Use contact='exact'.")
        return True
    return False


class UnitDelayContact(AbstractSoilContact):
    """Sinkage from the previous period (carry: that sinkage, m). Warns when it diverges."""

    name: ClassVar[str] = "unit_delay"

    def init(self, vehicle, terrain, z_static, q_static):
        return z_static

    def start(self, vehicle, terrain, q, carry):
        W, z0 = unit_delay_contact(q, vehicle.tire, terrain, carry)
        # The stages of this period use the previous period's sinkage too.
        return W, z0, carry, z0

    def stage(self, vehicle, terrain, q, stage):
        return unit_delay_contact(q, vehicle.tire, terrain, stage)[0]

    def check(self, vehicle, terrain):
        warn_if_unit_delay_diverges(vehicle, terrain)
