"""The vehicle interface: a vehicle model owns its states, its rest state and its vector field.

The step (`_step.py`) integrates `vector_field`; the frequency response (`frf.py`)
linearises the same function. A vehicle has corners: each corner has a tire meeting
the ground (its contact), an actuator between body and wheel, and a controller input
(the corner's suspension state). The quarter car has one corner; a new vehicle model
is one file with one final class.

States are tuples of arrays (not one stacked vector), so a batched scan never slices
a strided column. A vehicle with several corners (the half car) gives every per-corner
quantity a trailing corner axis, so the contact, actuator and controller code runs on
all corners elementwise.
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

    @abc.abstractmethod
    def corner_signals(self, y) -> tuple:
        """Each corner's absolute `(z_s, v_s, z_u, v_u)` at state `y` (m, m/s): what a period
        shows the observers."""

    @property
    @abc.abstractmethod
    def delay_steps(self) -> int:
        """The periods by which the last wheel follows the first on the one road profile
        (0 for the quarter car's one wheel)."""

    @abc.abstractmethod
    def road_at_corners(self, z_r, ahead, n_preview: int):
        """`(z_r at each corner, each corner's preview window or None)` from the profile
        sample `z_r` (m) at the last wheel and the `ahead` samples after it (m; at least
        `delay_steps + n_preview` of them, None when there are none): what the step reads
        its road from. The window holds the `n_preview` samples ahead of each wheel."""

    @abc.abstractmethod
    def road_start(self, z_r) -> Array:
        """The road elevation (m) at each corner at k = 0 on the profile `z_r` `(n,)`."""
