"""The contact interface: how the tire force W and the sinkage z_0 are found.

The step asks its contact strategy twice per period:

- `start(vehicle, terrain, q, carry)` at the period start: `(W, z_0, stage, next)`,
  where `stage` is what the RK4 stages of this period need and `next` is the
  carry for the next period;
- `stage(vehicle, terrain, q, stage)` at every later evaluation of the
  dynamics inside the period: W.

q = q_s + z_r - z_u is the tire compression against the undisturbed surface,
m. The carry is the strategy's own (opaque to the step): a warm start for the
exact solve, the delayed sinkage for the unit delay, nothing on a rigid road.
A new terrain or contact model is one file with one final class.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..vehicles import Vehicle
from .._soil import AbstractTerrain, Rigid, sinkage, soil_stiffness


class AbstractContact(eqx.Module):
    """Base class of the contact strategies (`ExactContact`, `UnitDelayContact`, `RigidContact`);
    each implements every method here (abstract/final).

    Strategies hold no arrays (they are static configuration of a `Model`).
    """

    name: eqx.AbstractClassVar[str]

    @abc.abstractmethod
    def init(self, vehicle: Vehicle, terrain: AbstractTerrain, z_static, q_static):
        """The carry at the static equilibrium (sinkage `z_static`, compression `q_static`, m)."""

    @abc.abstractmethod
    def start(self, vehicle: Vehicle, terrain: AbstractTerrain, q, carry):
        """`(W N, z_0 m, stage, next_carry)` at the period start."""

    @abc.abstractmethod
    def stage(self, vehicle: Vehicle, terrain: AbstractTerrain, q, stage) -> Array:
        """W, N, at a later evaluation within the period."""

    @abc.abstractmethod
    def static_sinkage(self, vehicle: Vehicle, terrain: AbstractTerrain) -> Float[Array, ""]:
        """The sinkage at rest under this contact, m: where a simulation starts."""

    @abc.abstractmethod
    def check(self, vehicle: Vehicle, terrain: AbstractTerrain) -> None:
        """Construction-time warnings for this vehicle and terrain."""

    @abc.abstractmethod
    def road_lookahead(self, terrain: AbstractTerrain) -> int:
        """Road samples after each wheel's own that the contact reads (a static int): 0
        (the wheel sees its own sample only), except the rut soil's enveloping contact,
        whose window of cells reaches ahead (`RutTerrain.road_ahead`); the step then passes
        `start` each wheel's samples k .. k + that many (`road=`)."""


class AbstractSubsteppedContact(AbstractContact):
    """Base class of the contacts whose own state changes inside the period (the rut
    soil's window of ground cells, `RutContact`).

    The step integrates such a period in `substeps(terrain)` RK4 sub-steps (not
    `Model.substeps`) and shows the contact the state at every sub-step boundary:

    - `start(vehicle, terrain, q, carry)` at the period start, as every contact, gives
      `(W, z_0, stage, None)` (W and z_0 the period start's, for the observers);
    - `substep_start(vehicle, terrain, stage)` at the start of every sub-step: the stage
      for its RK4 stages (e.g. the window's constants, held over the sub-step);
    - `stage_solve(vehicle, terrain, q, stage, x, guess)` at every RK4 stage: `(W, dx/dt,
      guess)`, each stage's solve started from the one before (`warm_start(stage)` for a
      sub-step's first);
    - `substep_end(vehicle, terrain, q, stage, x, guess)` at each sub-step's end state:
      the new `stage` (e.g. the columns' update and the window's advance);
    - `finish(vehicle, terrain, stage)` after the last sub-step: `(carry, signals)`, the
      carry for the next period and the period's signals for the observers
      (`Observation.soil`).

    A contact with a state of its own x integrated with the vehicle's (the rut soil's
    sinkage under a viscous soil) says so by `integrates(terrain)` (static): the step then
    takes x at each sub-step's start from `state(stage)`, passes x's RK4 stage value to
    `stage_solve`, forms x's RK4 update alongside the vehicle's from the dx/dt it gives and
    hands it to `substep_end`. For the other contacts x and dx/dt are `()`.
    """

    @abc.abstractmethod
    def warm_start(self, stage):
        """The first guess of a sub-step's RK4 stage solves (the stage's last solution)."""

    @abc.abstractmethod
    def stage_solve(self, vehicle: Vehicle, terrain: AbstractTerrain, q, stage, x, guess):
        """`(W, dx/dt, guess)`: `stage`'s W at tire compression `q` (m) from `guess`, the
        rate of the contact's own state at its stage value `x` (both `()` unless
        `integrates`), and the guess for the next solve (the step threads it through a
        sub-step's RK4 stages and into `substep_end`: each solve starts from the one
        before)."""

    @abc.abstractmethod
    def integrates(self, terrain: AbstractTerrain) -> bool:
        """Whether the contact has its own state, integrated with the vehicle's (static)."""

    @abc.abstractmethod
    def state(self, stage):
        """The contact's own state at a sub-step's start (only where `integrates`)."""

    @abc.abstractmethod
    def substeps(self, terrain: AbstractTerrain) -> int:
        """RK4 sub-steps per control period (a static int >= 1)."""

    @abc.abstractmethod
    def substep_start(self, vehicle: Vehicle, terrain: AbstractTerrain, stage):
        """The stage at the start of a sub-step (before its first RK4 stage)."""

    @abc.abstractmethod
    def substep_end(self, vehicle: Vehicle, terrain: AbstractTerrain, q, stage, x, guess):
        """The stage after a sub-step that ended at tire compression `q` (m) and contact
        state `x` (`()` unless `integrates`), its end solve started from `guess`."""

    @abc.abstractmethod
    def finish(self, vehicle: Vehicle, terrain: AbstractTerrain, stage):
        """`(next_carry, signals)` after the period's last sub-step."""


class AbstractSoilContact(AbstractContact):
    """Base class of the contacts with a sinking wheel (exact, unit delay): they start
    from the memoryless soil's static sinkage f(W_s) (0 on a rigid road)."""

    def road_lookahead(self, terrain: AbstractTerrain) -> int:
        return 0  # the wheel reads its own road sample only

    def static_sinkage(self, vehicle: Vehicle, terrain: AbstractTerrain) -> Float[Array, ""]:
        return static_sinkage(vehicle, terrain)


def static_sinkage(vehicle: Vehicle, terrain) -> Float[Array, ""]:
    """Sinkage at rest, f(W_s), m (0 on a rigid road)."""
    if isinstance(terrain, Rigid):
        return jnp.zeros(())
    t = vehicle.tire
    return sinkage(terrain, vehicle.static_load, t.width, t.diameter)


def static_soil_stiffness(vehicle: Vehicle, soil) -> Float[Array, ""]:
    """k_soil = dW/dz_0 at the static load, N/m (docs/model.md section 2)."""
    t = vehicle.tire
    return soil_stiffness(soil, vehicle.static_load, t.width, t.diameter)


def concrete_floats(*xs) -> tuple[float, ...] | None:
    """The values as Python floats, or None inside a trace or for batched parameters."""
    try:
        return tuple(float(x) for x in xs)
    except (TypeError, jax.errors.ConcretizationTypeError):
        return None
