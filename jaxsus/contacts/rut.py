"""The rut soil as the simulator's contact: a window of ground cells that remember.

`RutContact` is the contact the step uses on a `RutTerrain` (docs/rut-soil.md, "Time
stepping"). Its carry per road is the window of the cells' past maxima zeta (rear first)
under the wheel and the last sinkage (a warm start). Per control period the step runs
n_sub = `RutTerrain.n_sub` sub-steps of dt / n_sub; in each:

1. the window's constants (p_max, k_u, line offsets) from zeta, held over the sub-step;
2. one RK4 step of the vehicle, the contact (`RutSoil.contact`, the tire in series)
   solved at every stage;
3. a solve at the sub-step's end state, then zeta <- max(zeta, d) over the window where
   the wheel carries load (W > 0);
4. the window advances one cell: the rear cell leaves (its rebound depth and plastic work
   b dx e(0, zeta) are summed) and a virgin cell (zeta = 0) enters at the front.

Each sub-step also adds the vertical work (W_avg - W_s) dz from the last sub-step's end
solve to its own (dz the change of sinkage, W_avg the mean tire force of the two). The
sums go to the observers as the period's `SoilSignals`.
"""

from __future__ import annotations

from functools import partial
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._soil import sinkage
from .._validate import JaxsusError, warn
from ..rut_soil import NEWTON_ITERATIONS, RutTerrain
from ._base import AbstractSubsteppedContact, concrete_floats
from .exact import soft_contact

SOLVE_RTOL_EPS = 64.0  # a solve stops once its step is below this many eps times z


class RutCarry(NamedTuple):
    """The rut contact's carry from one period to the next (SI units)."""

    zeta: Array  # the window's past maxima, m, rear first (`RutSoil.n_cells`)
    z: Array  # the last sinkage, m (a warm start only)
    W_end: Array  # tire force at the last sub-step's end solve, N
    z_end: Array  # sinkage there, m


class RutStage(NamedTuple):
    """What the rut contact holds inside a period (SI units)."""

    zeta: Array  # the window, m
    constants: tuple  # `RutSoil.window_constants` of zeta, held over the sub-step
    z: Array  # the last solve's sinkage, m (warm start)
    W_end: Array  # tire force at the last sub-step end solve, N
    z_end: Array  # sinkage there, m
    signals: "SoilSignals"  # the period's sums so far


class SoilSignals(NamedTuple):
    """One period's sums over its sub-steps (what the rut metrics are made of), SI units."""

    energy: Array  # plastic work on the cells released, b dx e(zeta_in, zeta_out), J
    rebound: Array  # sum of the released cells' rebound (rut) depths, m
    released: Array  # cells released, 1
    track: Array  # track length rolled, m
    vertical_work: Array  # sum over sub-steps of (W_avg - W_s) dz, J


def _steady_excess(z, theta):
    """W_soil(z; steady window of z) - load on virgin ground, N: 0 at the steady sinkage."""
    from ..multipass import steady_window

    rut, tire, load = theta
    zeta = steady_window(rut, z, jnp.zeros_like(z), tire.diameter)
    return rut.window_force(z, zeta, tire)[0] - load


@partial(jax.custom_jvp, nondiff_argnums=(0,))
def _at_root(excess, z, theta):
    """`z`, a root of `excess(z, theta)` found without derivatives, with the implicit
    derivative dz = -(d excess/d theta . dtheta) / (d excess/dz)."""
    return z


@_at_root.defjvp
def _at_root_jvp(excess, primals, tangents):
    z, theta = primals
    slope = jax.grad(lambda x: excess(x, jax.lax.stop_gradient(theta)))(z)
    _, d = jax.jvp(lambda th: excess(z, th), (theta,), (tangents[1],))
    return z, -d / slope


def _rtol(x) -> float:
    return SOLVE_RTOL_EPS * float(jnp.finfo(jnp.result_type(x)).eps)


class RutContact(AbstractSubsteppedContact):
    """The contact on a `RutTerrain` (chosen by `Model` for that terrain; no fields)."""

    name: ClassVar[str] = "rut"

    # -- the AbstractContact part ---------------------------------------------------------
    def static_sinkage(self, vehicle, terrain: RutTerrain):
        """The steady first-pass sinkage under the static load on virgin flat ground, m:
        the wheel has been rolling before t = 0 (no entry transient). Memory off: eq. 18's
        f(W_s)."""
        from ..multipass import steady_sinkage

        t = vehicle.tire
        if not terrain.memory:
            return sinkage(terrain.rut.soil, vehicle.static_load, t.width, t.diameter)
        theta = (terrain.rut, t, vehicle.static_load)
        # the bisection's root, with its implicit derivative in the soil, tire and load
        return _at_root(_steady_excess, jax.lax.stop_gradient(steady_sinkage(*theta, 0.0)),
                        theta)

    def check(self, vehicle, terrain):
        if not isinstance(terrain, RutTerrain):
            raise JaxsusError(f"RutContact needs a RutTerrain, got {type(terrain).__name__}")
        if vehicle.n_corners != 1:
            raise JaxsusError("the rut soil runs on the quarter car only (the half car's "
                              "between-axle ring buffer is not built yet)")
        # eq. 18's sinkage bounds the steady one from above (the rear arc carries a share)
        t = vehicle.tire
        vals = concrete_floats(sinkage(terrain.rut.soil, vehicle.static_load, t.width,
                                       t.diameter), t.diameter)
        if vals is None:
            return
        z, D = vals
        reach = float(np.sqrt(D * z))  # where the parabola leaves the undisturbed surface
        if reach >= terrain.rut.n_front * terrain.cell_size:
            warn(f"the static contact reaches {reach:.3f} m ahead of the bottom dead centre, "
                 f"past the rut window's front ({terrain.rut.window_front:g} m): make "
                 "RutSoil(window_front=...) longer")

    def init(self, vehicle, terrain, z_static, q_static):
        from ..multipass import steady_window

        zeta = steady_window(terrain.rut, z_static, jnp.zeros_like(z_static),
                             vehicle.tire.diameter)
        W_s = jnp.broadcast_to(vehicle.static_load, jnp.shape(z_static)).astype(z_static.dtype)
        return RutCarry(zeta=zeta, z=jax.lax.stop_gradient(z_static), W_end=W_s, z_end=z_static)

    def _solve(self, vehicle, terrain, q, zeta, constants, guess):
        if not terrain.memory:  # the memoryless soil's eq. 18, exactly
            return soft_contact(q, vehicle.tire, terrain.rut.soil, guess, solver="jax")
        return terrain.rut.contact(q, zeta, vehicle.tire, guess, iterations=NEWTON_ITERATIONS,
                                   constants=constants, rtol=_rtol(q))

    def start(self, vehicle, terrain, q, carry: RutCarry):
        q = jnp.asarray(q)
        constants = terrain.rut.window_constants(carry.zeta, vehicle.tire.width)
        W, z = self._solve(vehicle, terrain, q, carry.zeta, constants, carry.z)
        zero = jnp.zeros_like(W)
        signals = SoilSignals(energy=zero, rebound=zero, released=zero, track=zero,
                              vertical_work=zero)
        stage = RutStage(zeta=carry.zeta, constants=constants, z=z, W_end=carry.W_end,
                         z_end=carry.z_end, signals=signals)
        return W, z, stage, None

    def stage(self, vehicle, terrain, q, stage: RutStage):
        return self._solve(vehicle, terrain, q, stage.zeta, stage.constants, stage.z)[0]

    # -- the sub-steps --------------------------------------------------------------------
    def substeps(self, terrain: RutTerrain) -> int:
        return terrain.n_sub

    def substep_start(self, vehicle, terrain, q, stage: RutStage):
        constants = terrain.rut.window_constants(stage.zeta, vehicle.tire.width)
        W, z = self._solve(vehicle, terrain, q, stage.zeta, constants, stage.z)
        return W, stage._replace(constants=constants, z=z)

    def substep_end(self, vehicle, terrain, q, stage: RutStage):
        rut, tire = terrain.rut, vehicle.tire
        W, z = self._solve(vehicle, terrain, q, stage.zeta, stage.constants, stage.z)
        # from the last end solve to this one (the window's advance in between included)
        work = 0.5 * (stage.W_end + W - 2.0 * vehicle.static_load) * (z - stage.z_end)
        zeta = jnp.where(W > 0, rut.update_window(stage.zeta, z, tire), stage.zeta)
        released = zeta[0]
        ground = jnp.zeros_like(released)  # virgin ground ahead
        b, dx = tire.width, rut.cell_size
        s = stage.signals
        signals = SoilSignals(
            energy=s.energy + b * dx * rut.plastic_work(ground, released, b),
            rebound=s.rebound + rut.rebound_depth(released, b),
            released=s.released + 1.0, track=s.track + dx,
            vertical_work=s.vertical_work + work)
        window = jnp.concatenate([zeta[1:], ground[None]])  # advance one cell
        return stage._replace(zeta=window, z=z, W_end=W, z_end=z, signals=signals)

    def finish(self, vehicle, terrain, stage: RutStage):
        return (RutCarry(zeta=stage.zeta, z=jax.lax.stop_gradient(stage.z), W_end=stage.W_end,
                         z_end=stage.z_end), stage.signals)
