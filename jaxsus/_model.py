"""`Model`: everything a simulation needs except the road, and its construction checks.

The pure step that advances a `Model` one control period is in `_step.py`;
the loop over periods is in `_simulate.py`.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._actuator import Actuator
from ._comfort import warn_if_dt_too_coarse
from .vehicles import AbstractVehicle, Convoy, Vehicle
from ._soil import AbstractTerrain, Rigid
from ._validate import JaxsusError, check_positive, is_concrete, warn
from .contacts import (CONTACT_MODES, CONTACTS, AbstractContact, RigidContact, RutContact,
                       static_sinkage)
from .contacts._base import concrete_floats
from .controllers import MLP, AbstractController, CoupledPreview, Passive, Preview
from .rut_soil import RutTerrain

DEFAULT_DT = 1e-3  # s: the ECU rate
TERRAINS = ("rigid", "soft")  # `Rigid()` or a `Soil`


def _as_int(x):
    try:
        if int(x) == x:
            return int(x)
    except (TypeError, ValueError):
        pass
    raise JaxsusError(f"substeps must be an integer >= 1, got {x!r}")


def _as_contact(x):
    if isinstance(x, AbstractContact):
        return x
    if isinstance(x, str) and x in CONTACTS:
        return CONTACTS[x]()
    raise JaxsusError(f"contact must be one of {CONTACT_MODES} or an AbstractContact, got {x!r}")


class Model(eqx.Module):
    """Everything a simulation needs except the road: a frozen pytree.

    **Fields:**
    - `vehicle`: `Vehicle` (the quarter car), `HalfCar`, or a `Convoy` of either (on a
      `RutTerrain` only).
    - `terrain`: `Rigid()`, a `Soil` or a `RutTerrain` (the soil with memory,
      docs/rut-soil.md: the step then runs its `n_sub` sub-steps per period).
    - `controller`: `Passive()`, `LQR`, `VIC`, `Skyhook` or any `AbstractController`.
    - `dt`: control period, s (> 0). Default 1e-3 s (the ECU rate). A dt >= 5 ms warns:
      the ISO 2631-1 comfort metrics' 100 Hz band limit is then past Nyquist.
    - `substeps`: RK4 sub-steps per period (static int >= 1). Default 1.
    - `contact`: "exact" (default; the algebraic loop solved at every evaluation),
      "unit_delay" (the paper's ECU shortcut; warns when it diverges) or an
      `AbstractContact` instance; stored as the strategy (`model.contact.name`).
      On `Rigid()` ground every choice acts as `RigidContact`.
    - `actuator`: `Actuator` (bandwidth, force and power limits between the controller's
      command and the applied force, docs/model.md section 10). Default `Actuator()`,
      the ideal actuator: the applied force is the command.
    """

    # default_factory: no arrays at import time (that would start JAX's backend too early)
    vehicle: Vehicle = eqx.field(default_factory=Vehicle)
    terrain: AbstractTerrain = eqx.field(default_factory=Rigid)
    controller: AbstractController = eqx.field(default_factory=Passive)
    dt: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=DEFAULT_DT)
    substeps: int = eqx.field(static=True, default=1, converter=_as_int)
    contact: AbstractContact = eqx.field(static=True, default="exact", converter=_as_contact)
    actuator: Actuator = eqx.field(default_factory=Actuator)

    def __check_init__(self):
        check_positive("dt", self.dt, "s")
        if not isinstance(self.substeps, int) or self.substeps < 1:
            raise JaxsusError(f"substeps must be an integer >= 1, got {self.substeps!r}")
        if not isinstance(self.terrain, AbstractTerrain):
            raise JaxsusError("terrain must be Rigid(), a Soil or a RutTerrain, got "
                              f"{type(self.terrain).__name__}")
        if not isinstance(self.controller, AbstractController):
            raise JaxsusError("controller must be an AbstractController (Passive, LQR, VIC, "
                              f"Skyhook), got {type(self.controller).__name__}")
        if not isinstance(self.actuator, Actuator):
            raise JaxsusError("actuator must be an Actuator (jaxsus.Actuator(bandwidth_hz=..., "
                              f"force_limit=..., power_limit=...)), got "
                              f"{type(self.actuator).__name__}")
        _check_preview_dt(self.controller, self.dt)
        vehicle = self.vehicle
        if isinstance(vehicle, Convoy):  # every vehicle's checks, then the convoy's own
            vehicle.check(self.terrain)
            vehicle = vehicle.vehicle
        _check_vehicle_dt(vehicle, self.controller, self.dt)
        _check_rut_terrain(self)
        self.contact_strategy.check(vehicle, self.terrain)
        _warn_if_step_too_large(vehicle, self.dt, self.substeps)
        warn_if_dt_too_coarse(self.dt)  # the comfort metrics' Wk band limit (section 9)
        _warn_if_sinkage_too_deep(vehicle, self.terrain.rut.soil
                                  if isinstance(self.terrain, RutTerrain) else self.terrain)

    @property
    def contact_strategy(self) -> AbstractContact:
        """The contact the step uses: `RigidContact()` on rigid ground, `RutContact()` on a
        `RutTerrain`, else `contact`."""
        if isinstance(self.terrain, RutTerrain):
            return RutContact()
        return RigidContact() if isinstance(self.terrain, Rigid) else self.contact


def _check_preview_dt(controller, dt) -> None:
    """A preview law's gains are per road sample: its period must be the model's."""
    if isinstance(controller, (Preview, MLP, CoupledPreview)) and is_concrete(dt) and \
            abs(float(controller.dt) - float(dt)) > 1e-12 * float(dt):
        raise JaxsusError(f"the {type(controller).__name__} controller was made for dt = "
                          f"{controller.dt:g} s but the model's dt is {float(dt):g} s (its "
                          "gains are per road sample)")


def _check_rut_terrain(model) -> None:
    """The rut terrain's cells are v dt / n_sub long: its dt must be the model's; it brings
    its own sub-steps and its own contact."""
    terrain = model.terrain
    if not isinstance(terrain, RutTerrain):
        return
    dt = model.dt
    if is_concrete(dt) and abs(terrain.dt - float(dt)) > 1e-12 * float(dt):
        raise JaxsusError(f"the rut terrain's cells were made for dt = {terrain.dt:g} s but "
                          f"the model's dt is {float(dt):g} s: RutTerrain(dt=...) must equal "
                          "Model(dt=...)")
    if model.substeps != 1:
        raise JaxsusError("substeps must be 1 on a RutTerrain: it sub-steps each period "
                          "itself (RutTerrain(n_sub=...))")
    if model.contact.name != "exact":
        raise JaxsusError(f"contact={model.contact.name!r} is not available on a RutTerrain "
                          "(its contact is the rut soil's own exact solve)")


def _check_vehicle_dt(vehicle, controller, dt) -> None:
    """A half car's wheelbase delay is in periods of its own dt: the model's must match."""
    if vehicle.n_corners == 1:
        return
    if not isinstance(vehicle, AbstractVehicle):
        raise JaxsusError(f"vehicle must be a Vehicle or HalfCar, got {type(vehicle).__name__}")
    if is_concrete(dt) and abs(float(vehicle.dt) - float(dt)) > 1e-12 * float(dt):
        raise JaxsusError(f"the half car's wheelbase delay was made for dt = {vehicle.dt:g} s "
                          f"but the model's dt is {float(dt):g} s: HalfCar(dt=...) must equal "
                          "Model(dt=...)")
    if isinstance(controller, Preview) and controller.sigma_p > 0:
        raise JaxsusError("Preview.sigma_p > 0 (sensor noise) is not available on the half car: "
                          "its rear preview comes from the road the front wheel met")


# RK4's stability interval on the imaginary axis is |h omega| < 2.83; warn before it.
RK4_H_OMEGA_WARN = 2.0


def _warn_if_step_too_large(vehicle: Vehicle, dt, substeps: int) -> None:
    """Warn when the RK4 sub-step is near the stability limit of the wheel-hop mode.

    A run past it need not blow up (lift-off bounds it), so it would otherwise
    return wrong numbers silently. omega uses the rigid-road (stiffest) tire.
    """
    vals = concrete_floats(vehicle.k_s + vehicle.tire.k_t, vehicle.m_u, dt)
    if vals is None:  # batched parameter sets: skip
        return
    k, m_u, dt = vals
    omega = math.sqrt(k / m_u)
    h = dt / substeps
    if h * omega > RK4_H_OMEGA_WARN:
        warn(f"dt / substeps = {h:g} s is near or past RK4's stability limit for the wheel-hop "
             f"mode (omega = sqrt((k_s + k_t)/m_u) = {omega:.1f} rad/s, h omega = {h * omega:.2f} "
             f"> {RK4_H_OMEGA_WARN}): results will be wrong. Use dt <= "
             f"{RK4_H_OMEGA_WARN / omega:.3g} s or more substeps.")


SINKAGE_WARN_FRACTION = 0.25  # of the wheel diameter


def _warn_if_sinkage_too_deep(vehicle: Vehicle, terrain) -> None:
    """Eq. 18 approximates the wheel arc by a parabola: valid for z_0 << D."""
    if isinstance(terrain, Rigid):
        return
    vals = concrete_floats(static_sinkage(vehicle, terrain), vehicle.tire.diameter)
    if vals is None:
        return
    z, D = vals
    if z > SINKAGE_WARN_FRACTION * D:
        warn(f"static sinkage {1e3 * z:.0f} mm on soil {terrain.name!r} exceeds "
             f"{SINKAGE_WARN_FRACTION:g} of the wheel diameter ({1e3 * D:.0f} mm): the rigid-wheel "
             "sinkage formula (paper eq. 18, a small-sinkage approximation) is outside its range.")
