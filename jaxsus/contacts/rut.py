"""The rut soil as the simulator's contact: windows of ground cells that remember.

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
   b dx e(zeta_in, zeta_out) are summed) and a new cell enters at the front: virgin
   (zeta = 0) under the quarter car and the half car's front wheel; under the half car's
   rear wheel the cell the front released `ring_length` sub-steps before (a ring of the
   cells between the two windows, not the whole track). In a convoy (`jaxsus.Convoy`) the
   first wheel takes in the cell the vehicle ahead's last wheel released `inlet_length`
   sub-steps before: the vehicle's inlet ring, read one cell per sub-step; the cells its
   own last wheel releases in the period are collected in its outlet, and after every
   period `pass_cells` writes each vehicle's outlet into the inlet of the one behind.

On an enveloping terrain (`RutTerrain(enveloping=True)`) every cell has its own road height:
`start` takes each wheel's road samples k .. k + `RutTerrain.road_ahead` (`road_lookahead`,
served by the step), joins them to the `road_behind` samples kept in the carry and gives
every sub-step's cell heights (`RutTerrain.cell_heights`), which the solves and the column
update of that sub-step use.

With the viscous soil (`RutTerrain.damped`, `RutSoil.damping` > 0) the sinkage is a state:
the step integrates it with the vehicle's RK4 stages (`integrates`), each stage giving the
tire force k_t max(q - z, 0) and dz/dt = (W - W_soil(z)) / (R b l(z)) at the stage's own
sinkage; no solve runs, and the end of each sub-step takes the integrated sinkage.

Each sub-step also adds the vertical work (W_avg - W_s) dz from the last sub-step's end
solve to its own (dz the change of sinkage, W_avg the mean tire force of the two). The
sums go to the observers as the period's `SoilSignals`.
"""

from __future__ import annotations

from functools import partial
from typing import ClassVar, NamedTuple

import equinox as eqx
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
    """The rut contact's carry from one period to the next (SI units). On the half car the
    per-wheel entries have a leading wheel axis (front, rear)."""

    zeta: Array  # the window's past maxima, m, rear first (`RutSoil.n_cells`)
    z: Array  # the last sinkage, m (a warm start only)
    W_end: Array  # tire force at the last sub-step's end solve, N
    z_end: Array  # sinkage there, m
    met: Array | None = None  # half car: each window cell's past maximum when it entered, m
    ring: Array | None = None  # half car: the cells between the windows (front's output), m
    pos: Array | None = None  # half car: the ring's next cell (int32)
    # a convoy (else None): the cells ahead of the first wheel, released by the vehicle
    # ahead (virgin for the lead), m; the inlet's next cell (int32); the cells the last
    # wheel released this period, in order, m (`RutTerrain.n_sub` of them)
    inlet: Array | None = None
    inlet_pos: Array | None = None
    outlet: Array | None = None
    # enveloping (else None): the road samples k - N_b .. k - 1 behind the wheel's own (m,
    # relative to its road at k = 0; `RutTerrain.road_behind` of them, flat before the start)
    road: Array | None = None


class RutStage(NamedTuple):
    """What the rut contact holds inside a period (SI units)."""

    zeta: Array  # the window, m
    constants: tuple  # `RutSoil.window_constants` of zeta, held over the sub-step
    z: Array  # the last solve's sinkage, m (warm start)
    W_end: Array  # tire force at the last sub-step end solve, N
    z_end: Array  # sinkage there, m
    signals: "SoilSignals"  # the period's sums so far
    met: Array | None = None  # half car, as `RutCarry`
    ring: Array | None = None
    pos: Array | None = None
    inlet: Array | None = None  # a convoy, as `RutCarry`
    inlet_pos: Array | None = None
    outlet: Array | None = None
    # enveloping (else None): the next period's road behind (as `RutCarry.road`), every
    # sub-step's cell heights (`RutTerrain.cell_heights`, m), this sub-step's, its index
    road: Array | None = None
    heights_all: Array | None = None
    heights: Array | None = None
    sub: Array | None = None


class SoilSignals(NamedTuple):
    """One period's sums over its sub-steps (what the rut metrics are made of), SI units."""

    energy: Array  # plastic work on the cells released, b dx e(zeta_in, zeta_out), J
    rebound: Array  # sum of the released cells' rebound (rut) depths, m
    released: Array  # cells released, 1
    vertical_work: Array  # sum over sub-steps of (W_avg - W_s) dz, J


def _steady_excess(z, theta):
    """W_soil(z; steady window of z) - load over flat ground of past maximum zeta_met, N: 0
    at the steady sinkage."""
    from ..multipass import steady_window

    rut, tire, load, zeta_met = theta
    zeta = steady_window(rut, z, zeta_met, tire.diameter)
    return rut.window_force(z, zeta, tire)[0] - load


def _steady(rut, tire, load, zeta_met):
    """The steady sinkage (m) by the soil bin's bisection, with its implicit derivative in
    the soil, tire, load and ground."""
    from ..multipass import steady_sinkage

    theta = (rut, tire, load, zeta_met)
    return _at_root(_steady_excess, jax.lax.stop_gradient(steady_sinkage(*theta)), theta)


def _tires(vehicle):
    """The vehicle's tire, its fields one per wheel on the half car (leading wheel axis)."""
    if vehicle.n_corners == 1:
        return vehicle.tire
    n = vehicle.n_corners
    return jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (n,)), vehicle.tire)


def _per_wheel(vehicle, fn, *args):
    """`fn(*args)` for the quarter car's wheel; mapped over the half car's two wheels."""
    if vehicle.n_corners == 1:
        return fn(*args)
    return jax.vmap(fn)(*args)


def ring_length(vehicle, terrain) -> int:
    """The half car's cells between the windows: a cell the front window releases enters
    the rear window N_L n_sub - n_cells sub-steps later (the wheelbase is N_L n_sub cells)."""
    return vehicle.delay_steps * terrain.n_sub - terrain.rut.n_cells


def inlet_length(gap_steps: int, terrain) -> int:
    """A convoy's cells between one vehicle's last window and the next one's first: a cell
    the last wheel releases enters the next vehicle's first window gap_steps n_sub - n_cells
    sub-steps later (the gap is gap_steps n_sub cells), as `ring_length` for the axles."""
    return gap_steps * terrain.n_sub - terrain.rut.n_cells


def pass_cells(carry: RutCarry) -> RutCarry:
    """After a period of a convoy (`carry` with a leading vehicle axis, the lead first):
    every vehicle's outlet (the n_sub cells its last wheel released) goes into the inlet of
    the vehicle behind, at the cells that vehicle's first window has just taken in; they come
    round again `inlet_length` sub-steps after their release (an inlet of at least n_sub
    cells, `Convoy.check`). The lead's inlet stays virgin ground."""
    n_in, n_sub = carry.inlet.shape[-1], carry.outlet.shape[-1]
    src = jnp.concatenate([jnp.zeros_like(carry.outlet[:1]), carry.outlet[:-1]])
    idx = (carry.inlet_pos[:, None] - n_sub + jnp.arange(n_sub)) % n_in
    inlet = jax.vmap(lambda r, i, x: r.at[i].set(x))(carry.inlet, idx, src)
    return carry._replace(inlet=inlet)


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


@eqx.filter_jit
def _time_constant(contact, vehicle, terrain):
    return contact._time_constant(vehicle, terrain)


def _rtol(x) -> float:
    return SOLVE_RTOL_EPS * float(jnp.finfo(jnp.result_type(x)).eps)


class RutContact(AbstractSubsteppedContact):
    """The contact on a `RutTerrain` (chosen by `Model` for that terrain; no fields)."""

    name: ClassVar[str] = "rut"

    # -- the AbstractContact part ---------------------------------------------------------
    def static_sinkage(self, vehicle, terrain: RutTerrain, ground=None):
        """The steady sinkage under the static load, m: the wheel has been rolling on flat
        ground before t = 0 (no entry transient). The quarter car and the half car's front
        wheel: the steady first pass on virgin ground (or, in a convoy, on `ground`, m: the
        steady rut the vehicle ahead left); the half car's rear wheel: the steady pass over
        the front's steady rut. Memory off: eq. 18's f(W_s)."""
        t = vehicle.tire
        if not terrain.memory:
            return sinkage(terrain.rut.soil, vehicle.static_load, t.width, t.diameter)
        rut, load = terrain.rut, vehicle.static_load
        if vehicle.n_corners == 1:
            return _steady(rut, t, load, jnp.zeros_like(load) if ground is None else ground)
        tires = _tires(vehicle)
        pick = lambda i: jax.tree.map(lambda x: x[i], tires)  # noqa: E731
        z_f = _steady(rut, pick(0), load[0],
                      jnp.zeros_like(load[0]) if ground is None else ground)
        z_r = _steady(rut, pick(1), load[1], z_f)
        return jnp.stack([z_f, z_r])

    def check(self, vehicle, terrain):
        if not isinstance(terrain, RutTerrain):
            raise JaxsusError(f"RutContact needs a RutTerrain, got {type(terrain).__name__}")
        if vehicle.n_corners not in (1, 2):
            raise JaxsusError("the rut soil runs on the quarter car and the half car")
        if vehicle.n_corners == 2:
            if abs(vehicle.speed - terrain.speed) > 1e-12 * terrain.speed:
                raise JaxsusError(f"the half car's speed ({vehicle.speed:g} m/s) must be the "
                                  f"rut terrain's ({terrain.speed:g} m/s)")
            if ring_length(vehicle, terrain) < 1:
                raise JaxsusError(
                    f"the rut windows of the two wheels overlap: the wheelbase spans "
                    f"{vehicle.delay_steps * terrain.n_sub} cells, each window "
                    f"{terrain.rut.n_cells}; shorten RutSoil(window_front=..., "
                    "window_rear=...)")
        if terrain.damped:
            self._check_damped(vehicle, terrain)
        # eq. 18's sinkage bounds the first pass's from above (the rear arc carries a share)
        t = vehicle.tire
        vals = concrete_floats(jnp.max(sinkage(terrain.rut.soil, vehicle.static_load, t.width,
                                               t.diameter)), jnp.min(jnp.asarray(t.diameter)))
        if vals is None:
            return
        z, D = vals
        reach = float(np.sqrt(D * z))  # where the parabola leaves the undisturbed surface
        if reach >= terrain.rut.n_front * terrain.cell_size:
            warn(f"the static contact reaches {reach:.3f} m ahead of the bottom dead centre, "
                 f"past the rut window's front ({terrain.rut.window_front:g} m): make "
                 "RutSoil(window_front=...) longer")

    def time_constant(self, vehicle, terrain: RutTerrain):
        """tau = R b l / (k_t + k_soil), s (one per wheel on the half car): the time constant
        of the viscous soil (`RutSoil.damping` = R) at the static state, the sinkage relaxing
        towards the undamped contact's with the window held; l the loaded length
        (`RutSoil.loaded_length`) and k_soil = dW_soil/dz (`RutSoil.window_force`) at the
        static sinkage over its steady window. 0 where R = 0."""
        return _time_constant(self, vehicle, terrain)

    def _time_constant(self, vehicle, terrain):
        z = self.static_sinkage(vehicle, terrain)
        carry = self.init(vehicle, terrain, z, vehicle.static_tire_deflection + z)
        rut = terrain.rut

        def one(z, zeta, tire):
            k_soil = rut.window_force(z, zeta, tire)[1]
            return rut.damping * tire.width * rut.loaded_length(z, zeta, tire) / (
                tire.k_t + k_soil)
        return _per_wheel(vehicle, one, z, carry.zeta, _tires(vehicle))

    def _check_damped(self, vehicle, terrain):
        # The sinkage's explicit RK4 stages: stable for h / tau below 2.8, accurate to ~1 % of
        # a relaxation below ~0.8; warned past 2 (R under ~5e3 Pa s/m on the default grid).
        try:
            tau = float(np.min(np.asarray(self.time_constant(vehicle, terrain))))
        except (TypeError, jax.errors.ConcretizationTypeError,
                jax.errors.TracerArrayConversionError):
            return  # inside a trace: not checked
        h = terrain.dt / terrain.n_sub
        if h > 2.0 * tau:
            warn(f"the viscous soil's time constant ({tau:.3g} s, RutContact.time_constant) is "
                 f"under half the sub-step ({h:.3g} s): its explicit RK4 stages are inaccurate "
                 "or unstable; raise rut_soil.damping or RutTerrain(n_sub=...)")

    def init(self, vehicle, terrain, z_static, q_static, convoy=None):
        """The carry at k = 0, steady rolling. `convoy`: None, or `(ground, n_inlet)` for a
        vehicle in a convoy: the steady rut the vehicle ahead left (m; 0 for the lead) fills
        its first window's past and its inlet ring of `n_inlet` cells."""
        from ..multipass import steady_window

        rut, tires = terrain.rut, _tires(vehicle)
        W_s = jnp.broadcast_to(vehicle.static_load, jnp.shape(z_static)).astype(z_static.dtype)
        z0 = jax.lax.stop_gradient(z_static)
        extra = {}
        if terrain.enveloping:  # the ground behind each wheel flat at its start height
            extra["road"] = jnp.zeros(jnp.shape(z_static) + (terrain.road_behind,),
                                      z_static.dtype)
        if convoy is not None:
            ground, n_inlet = convoy
            ground = jnp.asarray(ground, z_static.dtype)
            extra.update(inlet=jnp.full((n_inlet,), ground),
                         inlet_pos=jnp.zeros((), jnp.int32),
                         outlet=jnp.zeros((terrain.n_sub,), z_static.dtype))
        if vehicle.n_corners == 1:
            if convoy is None:
                zeta = steady_window(rut, z_static, jnp.zeros_like(z_static), tires.diameter)
                return RutCarry(zeta=zeta, z=z0, W_end=W_s, z_end=z_static, **extra)
            zeta = steady_window(rut, z_static, ground, tires.diameter)
            return RutCarry(zeta=zeta, z=z0, W_end=W_s, z_end=z_static,
                            met=jnp.full(zeta.shape, ground), **extra)
        # The rear wheel rolls in the front's steady rut: every cell between the windows and
        # every cell the rear window took in was released by the front at its steady maximum.
        z_f = z_static[0]
        met = jnp.stack([jnp.zeros_like(z_f) if convoy is None else ground, z_f])
        zeta = jax.vmap(lambda z, m, D: steady_window(rut, z, m, D))(z_static, met,
                                                                     tires.diameter)
        met = jnp.broadcast_to(met[:, None], zeta.shape)
        ring = jnp.full((ring_length(vehicle, terrain),), z_f)
        return RutCarry(zeta=zeta, z=z0, W_end=W_s, z_end=z_static, met=met, ring=ring,
                        pos=jnp.zeros((), jnp.int32), **extra)

    def road_lookahead(self, terrain: RutTerrain) -> int:
        return terrain.road_ahead

    def _solve(self, vehicle, terrain, q, zeta, constants, guess, heights=None):
        tires = _tires(vehicle)
        if not terrain.memory:  # the memoryless soil's eq. 18, exactly
            return soft_contact(q, vehicle.tire, terrain.rut.soil, guess, solver="jax")
        rtol = _rtol(q)

        def one(q, zeta, constants, guess, tire, heights):
            return terrain.rut.contact(q, zeta, tire, guess, iterations=NEWTON_ITERATIONS,
                                       constants=constants, rtol=rtol, heights=heights)
        return _per_wheel(vehicle, one, q, zeta, constants, guess, tires, heights)

    def _constants(self, vehicle, terrain, zeta):
        tires = _tires(vehicle)
        return _per_wheel(vehicle, terrain.rut.window_constants, zeta, tires.width,
                          tires.diameter)

    def start(self, vehicle, terrain, q, carry: RutCarry, road=None):
        """As every contact's; `road` (enveloping only): each wheel's road samples k ..
        k + `road_ahead` (m, relative to its road at k = 0; a leading wheel axis on the half
        car)."""
        q = jnp.asarray(q)
        env = {}
        if terrain.enveloping:
            if road is None:
                raise JaxsusError("the enveloping rut contact needs the road ahead of each "
                                  "wheel (step(..., ahead=...))")
            window = jnp.concatenate([carry.road, jnp.asarray(road, carry.road.dtype)],
                                     axis=-1)
            heights_all = terrain.cell_heights(window)
            env = dict(road=window[..., 1:terrain.road_behind + 1], heights_all=heights_all,
                       heights=heights_all[..., 0, :], sub=jnp.zeros((), jnp.int32))
        constants = self._constants(vehicle, terrain, carry.zeta)
        if terrain.damped:  # the sinkage is a state: the last sub-step's end, carried over
            z = carry.z_end
            W = self._tire_force(vehicle, q, z)
        else:
            W, z = self._solve(vehicle, terrain, q, carry.zeta, constants, carry.z,
                               env.get("heights"))
        zero = jnp.zeros_like(W)
        signals = SoilSignals(energy=zero, rebound=zero, released=zero, vertical_work=zero)
        stage = RutStage(zeta=carry.zeta, constants=constants, z=z, W_end=carry.W_end,
                         z_end=carry.z_end, signals=signals, met=carry.met, ring=carry.ring,
                         pos=carry.pos, inlet=carry.inlet, inlet_pos=carry.inlet_pos,
                         outlet=carry.outlet, **env)
        return W, z, stage, None

    def stage(self, vehicle, terrain, q, stage: RutStage):
        """W at tire compression `q` (damped: at the sub-step start's sinkage)."""
        x = self.state(stage) if terrain.damped else ()
        return self.stage_solve(vehicle, terrain, q, stage, x, stage.z)[0]

    def warm_start(self, stage: RutStage):
        return stage.z

    def stage_solve(self, vehicle, terrain, q, stage: RutStage, x, guess):
        """`(W, dz/dt, guess)`; damped (`x` the stage's sinkage, m): no solve, the guess
        passed on; otherwise dz/dt is `()`."""
        if terrain.damped:
            W, rate = self._damped_rate(vehicle, terrain, q, x, stage)
            return W, rate, guess
        W, z = self._solve(vehicle, terrain, q, stage.zeta, stage.constants, guess,
                           stage.heights)
        return W, (), jax.lax.stop_gradient(z)  # a guess only: no tangent through the loop

    # -- the viscous soil (`RutTerrain.damped`) -------------------------------------------
    def integrates(self, terrain: RutTerrain) -> bool:
        return terrain.damped

    def state(self, stage: RutStage):
        return stage.z_end

    def _tire_force(self, vehicle, q, z):
        """k_t max(q - z, 0), N: the tire in series with the soil; it pushes, never pulls."""
        return _tires(vehicle).k_t * jnp.maximum(q - z, 0.0)

    def _damped_rate(self, vehicle, terrain, q, z, stage: RutStage):
        """`(W, dz/dt)` with the viscous soil: the soil's force W_soil(z) + R b l(z) dz/dt
        balances the tire's W = k_t max(q - z, 0), so dz/dt = (W - W_soil(z)) / (R b l(z)),
        l floored at one cell (a wheel barely touching: the rate stays finite)."""
        rut = terrain.rut

        def one(q, z, zeta, constants, tire, heights):
            W = tire.k_t * jnp.maximum(q - z, 0.0)
            W_soil = rut.window_force(z, zeta, tire, constants, heights=heights)[0]
            length = jnp.maximum(rut.loaded_length(z, zeta, tire, constants, heights),
                                 rut.cell_size)
            return W, (W - W_soil) / (rut.damping * tire.width * length)
        return _per_wheel(vehicle, one, q, z, stage.zeta, stage.constants, _tires(vehicle),
                          stage.heights)

    # -- the sub-steps --------------------------------------------------------------------
    def substeps(self, terrain: RutTerrain) -> int:
        return terrain.n_sub

    def substep_start(self, vehicle, terrain, stage: RutStage):
        # the window's constants, held over the sub-step's four RK4 stages (each a solve)
        return stage._replace(constants=self._constants(vehicle, terrain, stage.zeta))

    def substep_end(self, vehicle, terrain, q, stage: RutStage, x=(), guess=None):
        rut, tires = terrain.rut, _tires(vehicle)
        if not terrain.damped:
            W, z = self._solve(vehicle, terrain, q, stage.zeta, stage.constants,
                               stage.z if guess is None else guess, stage.heights)
        else:  # damped: the sinkage is the RK4 step's, the tire force at it
            z = x
            W = self._tire_force(vehicle, q, z)
        # from the last end solve to this one (the window's advance in between included)
        work = 0.5 * (stage.W_end + W - 2.0 * vehicle.static_load) * (z - stage.z_end)

        def update(zeta, z, W, tire, heights):  # the maxima kept where the wheel bears
            return jnp.where(W > 0, rut.update_window(zeta, z, tire, heights), zeta)
        zeta = _per_wheel(vehicle, update, stage.zeta, z, W, tires, stage.heights)
        env = {}
        if terrain.enveloping:  # the next sub-step's cell heights (the last one's kept after
            # the period's last sub-step: the next period's start brings its own)
            sub = jnp.minimum(stage.sub + 1, terrain.n_sub - 1)
            heights = jax.lax.dynamic_index_in_dim(stage.heights_all, sub, axis=-2,
                                                   keepdims=False)
            env = dict(sub=sub, heights=heights)
        released = zeta[..., 0]
        convoy = stage.inlet is not None
        inlet_pos, outlet = None, None
        if convoy:  # the first wheel's ground from the inlet; the last wheel's release kept
            first_in = stage.inlet[stage.inlet_pos]
            inlet_pos = (stage.inlet_pos + 1) % stage.inlet.shape[0]
            last = released if vehicle.n_corners == 1 else released[-1]
            outlet = jnp.concatenate([stage.outlet[1:], last[None]])
        if vehicle.n_corners == 1:
            ring, pos = None, None
            if convoy:
                zeta_in = stage.met[0]
                entering = first_in
                met = jnp.concatenate([stage.met[1:], entering[None]])
            else:
                zeta_in = jnp.zeros_like(released)  # virgin ground ahead, and behind
                entering = zeta_in
                met = None
        else:
            # The front takes in virgin ground (a convoy: its inlet's); the rear the cell the
            # front released `ring_length` sub-steps ago, and the ring keeps the front's
            # release of now.
            zeta_in = stage.met[:, 0]
            out = stage.ring[stage.pos]
            ring = stage.ring.at[stage.pos].set(released[0])
            pos = (stage.pos + 1) % ring.shape[0]
            entering = jnp.stack([first_in if convoy else jnp.zeros_like(out), out])
            met = jnp.concatenate([stage.met[:, 1:], entering[:, None]], axis=1)
        b, dx = tires.width, rut.cell_size
        s = stage.signals
        signals = SoilSignals(
            energy=s.energy + b * dx * rut.plastic_work(zeta_in, released, b),
            rebound=s.rebound + rut.rebound_depth(released, b),
            released=s.released + 1.0,
            vertical_work=s.vertical_work + work)
        window = jnp.concatenate([zeta[..., 1:], entering[..., None]], axis=-1)  # one cell on
        return stage._replace(zeta=window, z=z, W_end=W, z_end=z, signals=signals, met=met,
                              ring=ring, pos=pos, inlet_pos=inlet_pos, outlet=outlet, **env)

    def finish(self, vehicle, terrain, stage: RutStage):
        return (RutCarry(zeta=stage.zeta, z=jax.lax.stop_gradient(stage.z), W_end=stage.W_end,
                         z_end=stage.z_end, met=stage.met, ring=stage.ring, pos=stage.pos,
                         inlet=stage.inlet, inlet_pos=stage.inlet_pos, outlet=stage.outlet,
                         road=stage.road),
                stage.signals)
