"""The vehicle interface: a vehicle model owns its states, its rest state and its vector field.

The step (`_step.py`) integrates `vector_field`; the frequency response (`frf.py`)
linearises the same function. A vehicle has corners: each corner has a tire meeting
the ground (its contact), an actuator between body and wheel, and a controller input
(the corner's suspension state). The quarter car has one corner; a new vehicle model
is one file with one final class.

States are tuples of arrays (not one stacked vector), so a batched scan never slices
a strided column.
"""

from __future__ import annotations

import abc

import equinox as eqx
from jaxtyping import Array


class AbstractVehicle(eqx.Module):
    """Base class of vehicle models (`Vehicle`, the quarter car).

    Every method takes and returns SI units. `y` is the vehicle's state tuple
    (`state_names`), `F` the applied actuator forces and `W` the tire forces, one per
    corner (scalars for the quarter car's one corner).
    """

    state_names: eqx.AbstractClassVar[tuple[str, ...]]
    n_corners: eqx.AbstractClassVar[int]

    @abc.abstractmethod
    def rest_state(self, z_static, z_r0) -> tuple[Array, ...]:
        """The static equilibrium at rest on ground at elevation `z_r0` (m) with the contact's
        static sinkage `z_static` (m): the state a simulation starts from."""

    @abc.abstractmethod
    def tire_compression(self, y, z_r):
        """q = q_s + z_r - z_u per corner, m: the tire's compression against the undisturbed
        surface at road elevation `z_r` (what the contact turns into W)."""

    @abc.abstractmethod
    def vector_field(self, y, F, W) -> tuple[Array, ...]:
        """dy/dt at state `y` with applied forces `F` (N) and tire forces `W` (N)."""

    @abc.abstractmethod
    def corner_states(self, y, rest) -> tuple:
        """Each corner's suspension state `(z_s, v_s, z_u, v_u)` as deviations from the rest
        state `rest` (m, m/s): what a corner's controller and actuator see."""

    @abc.abstractmethod
    def end_stop_force(self, y) -> Array:
        """The end stops' force on the body (N) at each corner at state `y`: 0 within the
        travel or without end stops."""

    @abc.abstractmethod
    def body_acceleration(self, dy) -> Array:
        """The body acceleration a_s (m/s^2) at each corner, from `vector_field`'s output."""
