"""`Convoy`: vehicles in line on the rut soil, each rolling in the rut of the one ahead.

n copies of one vehicle model (the quarter car or the half car), each with its own state,
controller memory, actuator and observers, at a fixed gap (m) between one vehicle's last
axle and the next one's first. On the one road profile vehicle k (0 = the lead) runs
(n - 1 - k) P samples ahead of the last vehicle, P = G + N_L the spacing in periods, G =
round(gap / (v dt)) the gap in whole periods (as the half car's wheelbase) and N_L the
vehicle's own wheelbase delay (0 for the quarter car). On the rut soil
(`jaxsus.RutTerrain`) the cells the last wheel of vehicle k releases reach the first
window of vehicle k + 1 through a ring of G n_sub - n_cells cells (`contacts/rut.py`): the
next vehicle meets the previous one's rut, and memory stays flat in the road length.

`jaxsus.simulate` runs the convoy in one scan (the vehicles' steps vmapped, the cells
passed on after each period) and gives every metric a vehicle axis after the road axis
(before the half car's corner axis). A road must hold (n - 1) P + N_L samples more than
the periods to run.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from .._validate import JaxsusError
from ._base import AbstractVehicle

DEFAULT_GAP = 10.0  # m, between one vehicle's last axle and the next one's first
DEFAULT_SPEED = 20.0  # m/s, the rut terrain's default


class Convoy(eqx.Module):
    """`n` identical vehicles in line on the rut soil (`Model(vehicle=Convoy(...),
    terrain=RutTerrain(...))`).

    **Fields:**
    - `vehicle`: `Vehicle` (the quarter car) or `HalfCar`: every vehicle's model.
    - `n`: the number of vehicles (static int >= 1); 1 is the vehicle alone (its metrics
      with a vehicle axis of length 1).
    - `gap`: m (> 0), from one vehicle's last axle to the next one's first; used in whole
      periods, G = round(gap / (v dt)). `Model` checks that the gap clears the rut windows:
      G n_sub - n_cells >= n_sub cells between them (`min_gap`).
    - `speed`, `dt`: m/s and s (static): the rut terrain's (`Model` checks); default the
      half car's own, else 20 m/s and 1 ms.
    """

    vehicle: AbstractVehicle
    n: int = eqx.field(static=True)
    gap: float = eqx.field(static=True)
    speed: float = eqx.field(static=True)
    dt: float = eqx.field(static=True)

    def __init__(self, vehicle, n: int = 2, gap: float = DEFAULT_GAP, speed=None, dt=None):
        if not isinstance(vehicle, AbstractVehicle):
            raise JaxsusError(f"convoy.vehicle must be a Vehicle or HalfCar, got "
                              f"{type(vehicle).__name__}")
        try:
            ok = int(n) == n and int(n) >= 1
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise JaxsusError(f"convoy.n must be an integer in [1, inf), got {n!r}")
        if speed is None:
            speed = getattr(vehicle, "speed", DEFAULT_SPEED)
        if dt is None:
            dt = getattr(vehicle, "dt", 1e-3)
        try:
            gap, speed, dt = float(gap), float(speed), float(dt)
        except (TypeError, ValueError):
            raise JaxsusError("convoy.gap, speed and dt must be numbers (m, m/s, s), got "
                              f"{gap!r}, {speed!r}, {dt!r}") from None
        for name, v, unit in (("gap", gap, "m"), ("speed", speed, "m/s"), ("dt", dt, "s")):
            if not v > 0:
                raise JaxsusError(f"convoy.{name} must be in (0, inf) {unit}, got {v!r}")
        self.vehicle, self.n, self.gap, self.speed, self.dt = vehicle, int(n), gap, speed, dt

    @property
    def n_corners(self) -> int:
        return self.vehicle.n_corners

    @property
    def gap_steps(self) -> int:
        """G = round(gap / (v dt)): the gap in periods (samples)."""
        return int(round(self.gap / (self.speed * self.dt)))

    @property
    def spacing_steps(self) -> int:
        """P = G + N_L: the samples from one vehicle's last wheel to the next one's."""
        return self.gap_steps + self.vehicle.delay_steps

    @property
    def delay_steps(self) -> int:
        """(n - 1) P + N_L: the periods by which the last vehicle's last wheel follows the
        lead's first wheel on the road profile."""
        return (self.n - 1) * self.spacing_steps + self.vehicle.delay_steps

    @property
    def offsets(self) -> tuple[int, ...]:
        """Each vehicle's last wheel's sample ahead of the last vehicle's, lead first."""
        return tuple((self.n - 1 - k) * self.spacing_steps for k in range(self.n))

    def road_start(self, z_r):
        """Each vehicle's road at k = 0 (`vehicle.road_start` of its own part of the
        profile), a leading vehicle axis."""
        return jnp.stack([self.vehicle.road_start(z_r[..., o:]) for o in self.offsets])

    def min_gap(self, terrain) -> float:
        """The shortest gap (m) that clears the rut windows on `terrain`: (n_cells + n_sub)
        cells, rounded up to whole periods."""
        n_sub = terrain.n_sub
        steps = -(-(terrain.rut.n_cells + n_sub) // n_sub)
        return steps * self.speed * self.dt

    def check(self, terrain) -> None:
        """The convoy on `terrain`: the rut soil, at the convoy's speed and dt, and a gap
        that leaves at least one period of cells between the windows."""
        from ..contacts.rut import inlet_length
        from ..rut_soil import RutTerrain

        if not isinstance(terrain, RutTerrain):
            raise JaxsusError("a Convoy runs on the rut soil (terrain=RutTerrain(...)); on a "
                              f"memoryless terrain ({type(terrain).__name__}) its vehicles do "
                              "not interact: simulate each on its own road")
        if abs(self.speed - terrain.speed) > 1e-12 * terrain.speed:
            raise JaxsusError(f"the convoy's speed ({self.speed:g} m/s) must be the rut "
                              f"terrain's ({terrain.speed:g} m/s)")
        if abs(self.dt - terrain.dt) > 1e-12 * terrain.dt:
            raise JaxsusError(f"the convoy's dt ({self.dt:g} s) must be the rut terrain's "
                              f"({terrain.dt:g} s)")
        short = self.gap < self.min_gap(terrain) * (1.0 - 1e-12)
        if self.n > 1 and (short or inlet_length(self.gap_steps, terrain) < terrain.n_sub):
            raise JaxsusError(f"convoy.gap must be in [{self.min_gap(terrain):g}, inf) m (the "
                              f"rut windows of two vehicles must not overlap), got "
                              f"{self.gap:g} m")


def flatten_vehicles(metrics: dict) -> dict:
    """A convoy's per-road metrics `(roads, vehicles[, corners])` as one entry per vehicle,
    `NAME_v1` (the lead), `NAME_v2`, ... (each `(roads[, corners])`, numpy arrays)."""
    import numpy as np

    out = {}
    for k, v in metrics.items():
        v = np.asarray(v)
        out.update({f"{k}_v{i + 1}": v[:, i] for i in range(v.shape[1])})
    return out


def refuse_convoy(vehicle, what: str) -> None:
    """A `Convoy` given to a study that runs one vehicle per road (`what` names it): a
    one-line error instead of a failure deep inside it."""
    if isinstance(vehicle, Convoy):
        raise JaxsusError(f"{what} runs one vehicle, not a Convoy: convoys run in "
                          "jaxsus.simulate (jaxsus simulate --terrain rut --vehicles N); "
                          "give the convoy's vehicle instead")
