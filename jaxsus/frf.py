"""Frequency response road -> body acceleration (docs/model.md section 11, the paper's Fig. 10).

Two estimates of H(f) = a_s / z_r, both transformations of the library's physics:

- `linearise`: `jax.jacfwd` of the continuous-time right-hand side (`rhs`) about the
  static equilibrium on the terrain in use. The contact is the exact solve, so the
  soil's tangent stiffness enters by itself, in series with the tire
  (k_eq = k_t k_soil / (k_t + k_soil), docs/model.md section 2.4).
- `simulated_frf`: the H1 estimate (Welch cross spectrum over auto spectrum,
  `jax.scipy.signal`) from random roads of small amplitude run through `simulate`.

Controllers enter through `controller.force`, evaluated continuously (the
simulator holds it over each control period dt; at 1 ms that is a delay of
dt/2, a phase lag of 2 degrees at 11 Hz). A controller's memory is held at its
value at rest. For VIC that is a = |a_s| = 0, and with d = |z_s - z_u| = 0 the
adaptation laws enter the force only through products with F_e, v_s and x_e,
which all vanish at rest: the linearisation is the fixed impedance the laws
give at d = 0, a = 0 (M_d = M_base + gamma delta_ref, C_d = C_base + lambda
delta_ref - epsilon a_ref, K_d = K_base, each clipped). The kinks of |.| at 0
do not matter for the same reason.

On a `RutTerrain` (the soil with memory) the soil's impedance is complex and frequency
dependent: `linearise` returns a `RutLinearisation`, the vector field's Jacobians at a given
tire force (`field_at_force`) closed per frequency with the tire in series with
`SoilImpedance` (docs/rut-soil.md, "The frequency response with memory"); `sine_dwell`
checks it (or any quarter car's linearisation) against the simulator at single frequencies.
The half car on that soil has no linearisation (its rear wheel reloads the front's rut over
a band narrower than a cell): its response is `sine_dwell`'s, simulated (heave and pitch over
the front wheel's road), which `run_frf` and `jaxsus frf --terrain rut --vehicle half` draw
against the memoryless half car's linearisation on the same soil (`memoryless_equivalent`).

`frf_table`, `frf_json` and `plot_frf` tabulate, serialise and draw what `run_frf` returns
(`jaxsus frf` and `jaxsus paper` pass the paper's numbers as their `reference`).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Complex, Float

from ._io import ensure_parent
from ._model import Model
from ._progress import Progress
from ._soil import wheel_coefficient
from ._road import DEFAULT_F_MIN, DEFAULT_SPEED, Road, generate_roads, n_steps_for
from ._simulate import simulate
from ._step import State, init_state
from ._validate import JaxsusError, is_concrete
from .contacts import contact
from .controllers import Deviation

PEAK_BAND_HZ = (0.5, 30.0)  # docs/model.md section 11: peaks are local maxima in this band
DEFAULT_F_HZ = (0.1, 50.0)  # the linearisation's grid, Hz (log-spaced)
DEFAULT_N_F = 2000  # grid points: 0.3 % spacing, refined further by `find_peaks`

# The simulated estimate: roads small enough that the motion stays linear (the dynamic tire
# load stays within about 1 % of W_s for the default car). Welch segments of 32.8 s
# (0.03 Hz bins): with 8 s segments the estimate's own resolution bias lowers the body
# peak (half-power bandwidth about 0.5 Hz) by 0.3 dB.
DEFAULT_ROUGHNESS = 1e-8  # G_d(n0), m^3: 1/1600 of ISO class A's PSD (1/40 of its amplitude)
DEFAULT_N_ROADS = 8
DEFAULT_SEGMENT_S = 32.768  # s per Welch segment (32768 periods at 1 ms)
DEFAULT_DURATION = 4 * DEFAULT_SEGMENT_S  # s per road: 7 half-overlapping segments
DEFAULT_F_MAX_SIM = 50.0  # Hz: the simulated estimate is kept up to here
EQUILIBRIUM_TOL = 1e-6  # m/s^2: largest acceleration accepted as "at rest"


# --- the continuous-time right-hand side and its linearisation -----------------------------

def rhs(model: Model, rest: State, y, z_r):
    """Continuous-time right-hand side d(z_s, v_s, z_u, v_u)/dt at state `y` and road `z_r`.

    The vehicle's own vector field (`vehicles/`), the one the step integrates: the
    controller force from the deviations from `rest` (evaluated here, not held over a
    period), with the controller's memory held at `rest.memory`; the tire force from the
    exact contact solve, whatever `model.contact` says (the unit delay is a discrete-time
    shortcut with no continuous-time counterpart).

    **Arguments:** `rest` the `State` at rest (`init_state`), `y` a 4-tuple in m and m/s,
    `z_r` the road elevation, m. **Returns:** a 4-tuple (v_s, a_s, v_u, a_u), SI.
    """
    veh = model.vehicle
    W, _ = contact(veh.tire_compression(y, z_r), veh.tire, model.terrain)
    return field_at_force(model, rest, y, z_r, W)


def field_at_force(model: Model, rest: State, y, z_r, W):
    """The vehicle's vector field with the tire force `W` (N) given rather than solved:
    what `rhs` evaluates once the contact has answered (the controller's force as there).
    The frequency response with soil memory differentiates it in `W` and closes the loop
    with a complex, frequency-dependent contact stiffness (`RutLinearisation`)."""
    veh = model.vehicle
    (z_s, v_s, z_u, v_u), = veh.corner_states(y, rest.rest)
    dev = Deviation(z_s=z_s, v_s=v_s, z_u=z_u, v_u=v_u, z_r=z_r - rest.z_r0)
    F = model.controller.force(veh, dev, rest.memory)
    return veh.vector_field(y, F, W)


class Linearisation(eqx.Module):
    """The linearised quarter car about its static equilibrium (SI units).

    y' = A y + B z_r and a_s = C y + D z_r, with y the deviations of (z_s, v_s, z_u, v_u)
    from rest and z_r the road elevation's deviation, m.

    **Fields:** `A` (4, 4) 1/s and 1/s^2; `B` (4,); `C` (4,) (the a_s row of A); `D` ()
    (the a_s entry of B: non-zero when the controller feeds the road through, as the
    LQR's tire-deflection state does); `k_eq` dW/dq at rest, N/m (k_t on a rigid road).
    """

    A: Float[Array, "4 4"]
    B: Float[Array, "4"]
    C: Float[Array, "4"]
    D: Float[Array, ""]
    k_eq: Float[Array, ""]

    def response(self, f_hz) -> Complex[Array, "..."]:
        """H(j 2 pi f) = a_s / z_r, 1/s^2, at frequencies `f_hz` in Hz."""
        return _response(self.A, self.B, self.C, self.D,
                         jnp.asarray(f_hz, dtype=jnp.result_type(float)))

    def gain_db(self, f_hz) -> Float[Array, "..."]:
        """|H| in dB re 1 s^-2 (20 log10)."""
        return 20.0 * jnp.log10(jnp.abs(self.response(f_hz)))

    def state_response(self, f_hz) -> Complex[Array, "... 4"]:
        """Y(j 2 pi f) / z_r = (sI - A)^-1 B: the state's deviations per unit road."""
        s = 2j * math.pi * jnp.asarray(f_hz, dtype=jnp.result_type(float))
        n = self.A.shape[0]
        M = s[..., None, None] * jnp.eye(n, dtype=s.dtype) - self.A.astype(s.dtype)
        rhs_ = jnp.broadcast_to(self.B.astype(s.dtype), s.shape + (n,))[..., None]
        return jnp.linalg.solve(M, rhs_)[..., 0]

    def modes(self) -> list[dict]:
        """Oscillatory modes (eigenvalue pairs of A), by frequency: `f_hz` (the modulus of
        the eigenvalue over 2 pi) and `damping_ratio` (-Re/|lambda|)."""
        lam = np.linalg.eigvals(np.asarray(self.A))
        lam = lam[lam.imag > 0]
        lam = lam[np.argsort(np.abs(lam))]
        return [{"f_hz": float(abs(x) / (2 * np.pi)), "damping_ratio": float(-x.real / abs(x))}
                for x in lam]


@jax.jit
def _response(A, B, C, D, f_hz):
    # C (sI - A)^-1 B + D at s = j 2 pi f: one n x n solve per frequency (n = 4, 8).
    s = 2j * math.pi * f_hz
    n = A.shape[0]
    M = s[..., None, None] * jnp.eye(n, dtype=s.dtype) - A.astype(s.dtype)
    rhs_ = jnp.broadcast_to(B.astype(s.dtype), s.shape + (n,))[..., None]
    return jnp.linalg.solve(M, rhs_)[..., 0] @ C.astype(s.dtype) + D


class HalfCarLinearisation(eqx.Module):
    """The linearised half car about its static equilibrium (SI units).

    y' = A y + B (z_r,f, z_r,r), y the deviations of (z_b, v_b, theta, omega, z_u,f,
    z_u,r, v_u,f, v_u,r) from rest; one road profile, met by the rear wheel `delay` s
    after the front (L_eff / v), so with the front's road z(t) the rear's is z(t - delay).

    **Fields:** `A` (8, 8); `B` (8, 2) (front, rear); `k_eq` (2,) dW/dq per wheel at rest,
    N/m; `delay` s.
    """

    A: Float[Array, "8 8"]
    B: Float[Array, "8 2"]
    k_eq: Float[Array, "2"]
    delay: float = eqx.field(static=True)

    def response(self, f_hz, output: str = "heave") -> Complex[Array, "..."]:
        """H(j 2 pi f) of `output` over the front wheel's road z: "heave" a_cg / z
        (1/s^2) or "pitch" alpha / z (rad/(m s^2)), at frequencies `f_hz` (Hz), the rear
        wheel's road delayed by `delay`."""
        if output not in HALF_CAR_OUTPUTS:
            raise JaxsusError(f"output must be one of {', '.join(HALF_CAR_OUTPUTS)}, got "
                              f"{output!r}")
        row = HALF_CAR_ROWS[output]
        f_hz = jnp.asarray(f_hz, dtype=jnp.result_type(float))
        s = 2j * math.pi * f_hz
        H_f = _response(self.A, self.B[:, 0], self.A[row], self.B[row, 0], f_hz)
        H_r = _response(self.A, self.B[:, 1], self.A[row], self.B[row, 1], f_hz)
        return H_f + H_r * jnp.exp(-s * self.delay)

    def gain_db(self, f_hz, output: str = "heave") -> Float[Array, "..."]:
        """|H| in dB (20 log10) re 1 s^-2 (heave) or 1 rad/(m s^2) (pitch)."""
        return 20.0 * jnp.log10(jnp.abs(self.response(f_hz, output)))

    def state_response(self, f_hz) -> Complex[Array, "... 8"]:
        """Y(j 2 pi f) / z = (sI - A)^-1 (B_f + B_r e^{-s delay}): the state's deviations per
        unit road at the front wheel (the rear's delayed by `delay`)."""
        s = 2j * math.pi * jnp.asarray(f_hz, dtype=jnp.result_type(float))
        n = self.A.shape[0]
        M = s[..., None, None] * jnp.eye(n, dtype=s.dtype) - self.A.astype(s.dtype)
        b = (self.B[:, 0].astype(s.dtype)
             + self.B[:, 1].astype(s.dtype) * jnp.exp(-s * self.delay)[..., None])
        return jnp.linalg.solve(M, jnp.broadcast_to(b, s.shape + (n,))[..., None])[..., 0]

    def modes(self) -> list[dict]:
        """Oscillatory modes (eigenvalue pairs of A), by frequency: `f_hz` (|lambda| / 2 pi)
        and `damping_ratio` (-Re/|lambda|)."""
        return Linearisation.modes(self)


class SoilImpedance(eqx.Module):
    """The rut soil's small-signal impedance under a wheel rolling steadily on virgin ground
    (docs/rut-soil.md, "Frequency response with memory"), SI units.

    K_soil(s) = g'(z1) + b [ (n k_w z1^(n-1) - k_u) x_r phi(s x_r / v) + k_u x_r ] with
    phi(a) = (1 - exp(-a)) / a: the front arc is Bekker's virgin load g(z) (eq. 18) and
    the rear arc, over x_r = sqrt(D p0 / k_u) behind the bottom dead centre, a hereditary
    element (each rear cell remembers the sinkage it had when it passed the bottom dead
    centre, x / v ago). Without memory (`memory=False`) only g'(z0), z0 eq. 18's sinkage.

    **Fields:** `g_slope` g'(z1), N/m; `width` b, m; `n`; `k_w` N/m^(n+2); `z1` the steady
    sinkage, m; `k_u` the unloading stiffness at z1, Pa/m; `x_r` the rear-arc length, m;
    `speed` v, m/s; `memory`.
    """

    g_slope: Float[Array, ""]
    width: Float[Array, ""]
    n: Float[Array, ""]
    k_w: Float[Array, ""]
    z1: Float[Array, ""]
    k_u: Float[Array, ""]
    x_r: Float[Array, ""]
    speed: float = eqx.field(static=True)
    memory: bool = eqx.field(static=True)

    def rear(self, s) -> Complex[Array, "..."]:
        """dW_rear/dz at the Laplace variable `s` (1/s, complex), N/m."""
        s = jnp.asarray(s, dtype=jnp.result_type(complex))
        a = s * self.x_r / self.speed
        small = jnp.abs(a) < 1e-6
        a_safe = jnp.where(small, 1.0, a)
        phi = jnp.where(small, 1.0 - a / 2.0 + a * a / 6.0, -jnp.expm1(-a_safe) / a_safe)
        elastic = self.n * self.k_w * self.z1 ** (self.n - 1.0)
        out = self.width * ((elastic - self.k_u) * self.x_r * phi + self.k_u * self.x_r)
        return out if self.memory else jnp.zeros_like(out)

    def __call__(self, s) -> Complex[Array, "..."]:
        """K_soil(s), N/m."""
        return self.g_slope + self.rear(s)

    @property
    def spring(self) -> Float[Array, ""]:
        """The small-frequency spring of the rear arc, b n k_w z1^(n-1) x_r, N/m."""
        return (self.width * self.n * self.k_w * self.z1 ** (self.n - 1.0) * self.x_r
                if self.memory else jnp.zeros(()))

    @property
    def damper(self) -> Float[Array, ""]:
        """The small-frequency damper of the rear arc, b (k_u - n k_w z1^(n-1)) x_r^2 /
        (2 v), N s/m: b D p0 / (2 v) up to the factor 1 - n k_w z1^(n-1) / k_u."""
        if not self.memory:
            return jnp.zeros(())
        return (self.width * (self.k_u - self.n * self.k_w * self.z1 ** (self.n - 1.0))
                * self.x_r ** 2 / (2.0 * self.speed))


def soil_impedance(model: Model) -> SoilImpedance:
    """The `SoilImpedance` of `model`'s `RutTerrain` under its quarter car's static load,
    about the library's steady first pass (`RutContact.static_sinkage`)."""
    check_rut_frf(model)
    terrain = model.terrain
    return SoilImpedance(*_impedance_arrays(model), speed=terrain.speed, memory=terrain.memory)


# The half car's rear wheel rolls in the front's rut: its small-signal stiffness hangs on a
# reload band narrower than a cell, so no analytic impedance exists for it.
HALF_CAR_RUT_REFUSAL = (
    "the linearisation with soil memory covers the quarter car only (the half car's rear "
    "wheel reloads the front's rut over a band narrower than a cell): for the half car use "
    "the simulated sine dwell, frf.sine_dwell(model, f_hz) or `jaxsus frf --terrain rut "
    "--vehicle half`")


def check_rut_frf(model: Model) -> None:
    """Raise `JaxsusError` unless the frequency response with soil memory covers `model`: a
    quarter car on a `RutTerrain` with a constant unloading stiffness (A_u = 0). (The half
    car on that soil has the simulated `sine_dwell` instead.)"""
    from .rut_soil import RutTerrain

    terrain, veh = model.terrain, model.vehicle
    if not isinstance(terrain, RutTerrain):
        raise JaxsusError("soil_impedance needs a model on a RutTerrain")
    if veh.n_corners != 1:
        raise JaxsusError(HALF_CAR_RUT_REFUSAL)
    if terrain.enveloping:
        raise JaxsusError("the frequency response with soil memory is the point road's "
                          "(RutTerrain(enveloping=False))")
    if terrain.damped:
        raise JaxsusError("the frequency response with soil memory has no viscous soil term: "
                          "rut_soil.damping must be 0")
    rut = terrain.rut
    if terrain.memory and is_concrete(rut.A_u) and float(rut.A_u) != 0.0:
        raise JaxsusError("the frequency response with soil memory needs A_u = 0 (a constant "
                          "unloading stiffness)")


@eqx.filter_jit
def _impedance_arrays(model: Model):
    """g'(z1), b, n, k_w, z1, k_u(z1), x_r: `SoilImpedance`'s arrays (one program)."""
    veh, terrain = model.vehicle, model.terrain
    rut, tire = terrain.rut, veh.tire
    b, D, n = jnp.asarray(tire.width), jnp.asarray(tire.diameter), jnp.asarray(rut.soil.n)
    z1 = model.contact_strategy.static_sinkage(veh, terrain)
    C, m = wheel_coefficient(rut.soil, b, D)
    g_slope = m * C * z1 ** (m - 1.0)  # g'(z1), g(z) = C z^m eq. 18's load
    k_w = rut.column_modulus(b)
    k_u = rut.unloading_stiffness(z1, b)
    p0 = k_w * z1 ** n
    x_r = jnp.sqrt(D * p0 / k_u)
    return g_slope, b, n, k_w, z1, k_u, x_r


class RutLinearisation(eqx.Module):
    """The quarter car linearised about its steady rolling on a `RutTerrain` (SI units).

    The soil's impedance is complex and frequency dependent, so the response is not one
    state-space model: with y the deviations of (z_s, v_s, z_u, v_u), the vector field's
    Jacobians at a given tire force (`field_at_force`) are y' = A0 y + B0 z_r + b_W dW,
    the tire compression dq = q_y y + q_z z_r, and the contact closes the loop per
    frequency with dW = K_c(s) dq, K_c = k_t K_soil / (k_t + K_soil) (tire and soil in
    series). With K_c real this is `linearise`'s A = A0 + b_W q_y K_c.

    **Fields:** `A0` (4, 4), `B0` (4,), `b_W` (4,) (per N), `q_y` (4,), `q_z` (),
    `k_t` N/m, `soil` the `SoilImpedance`.
    """

    A0: Float[Array, "4 4"]
    B0: Float[Array, "4"]
    b_W: Float[Array, "4"]
    q_y: Float[Array, "4"]
    q_z: Float[Array, ""]
    k_t: Float[Array, ""]
    soil: SoilImpedance

    def contact_stiffness(self, s) -> Complex[Array, "..."]:
        """K_c(s) = k_t K_soil / (k_t + K_soil), N/m, at the Laplace variable `s`."""
        K = self.soil(s)
        return self.k_t * K / (self.k_t + K)

    @property
    def k_eq(self) -> Float[Array, ""]:
        """K_c at zero frequency, N/m (the static stiffness of tire and soil in series)."""
        return jnp.real(self.contact_stiffness(jnp.zeros((), jnp.result_type(complex))))

    def matrices(self, s):
        """(A, B) at `s`: the state-space matrices with the contact stiffness K_c(s)."""
        k = self.contact_stiffness(s)[..., None]
        A = self.A0 + (self.b_W[:, None] * self.q_y[None, :]) * k[..., None]
        B = self.B0 + self.b_W * self.q_z * k
        return A, B

    def response(self, f_hz) -> Complex[Array, "..."]:
        """H(j 2 pi f) = a_s / z_r, 1/s^2, at frequencies `f_hz` in Hz."""
        return _rut_response(self, jnp.asarray(f_hz, dtype=jnp.result_type(float)))[0]

    def state_response(self, f_hz) -> Complex[Array, "... 4"]:
        """Y(j 2 pi f) / z_r: the deviations of (z_s, v_s, z_u, v_u) per unit road."""
        return _rut_response(self, jnp.asarray(f_hz, dtype=jnp.result_type(float)))[1]

    def gain_db(self, f_hz) -> Float[Array, "..."]:
        """|H| in dB re 1 s^-2 (20 log10)."""
        return 20.0 * jnp.log10(jnp.abs(self.response(f_hz)))

    def modes(self, iterations: int = 50) -> list[dict]:
        """Oscillatory modes: the roots lambda of det(lambda I - A(lambda)) = 0 (the
        contact stiffness taken at the mode's own lambda), each found by iterating on the
        eigenvalues of A(lambda) from those with the static stiffness; `f_hz` |lambda| /
        2 pi and `damping_ratio` -Re/|lambda|, by frequency."""
        A0 = np.asarray(self.matrices(jnp.zeros((), jnp.result_type(complex)))[0])
        lam0 = np.linalg.eigvals(A0.real)
        lam0 = lam0[lam0.imag > 0]
        out = []
        for lam in lam0:
            for _ in range(iterations):
                ev = np.linalg.eigvals(np.asarray(self.matrices(jnp.asarray(lam))[0]))
                lam = ev[np.argmin(np.abs(ev - lam))]
            out.append(lam)
        out = sorted(out, key=abs)
        return [{"f_hz": float(abs(x) / (2 * np.pi)), "damping_ratio": float(-x.real / abs(x))}
                for x in out]


@eqx.filter_jit
def _rut_response(lin: RutLinearisation, f_hz):
    """(a_s / z_r, Y / z_r) at `f_hz`: one 4 x 4 complex solve per frequency."""
    s = 2j * math.pi * f_hz
    A, B = lin.matrices(s)
    M = s[..., None, None] * jnp.eye(lin.A0.shape[0], dtype=s.dtype) - A
    y = jnp.linalg.solve(M, B[..., None])[..., 0]
    return jnp.sum(y * A[..., 1, :], axis=-1) + B[..., 1], y


@eqx.filter_jit
def _rut_jacobians(model: Model):
    """A0, B0, b_W, q_y, q_z and the vector field at rest on a `RutTerrain` (quarter car)."""
    rest = rest_state(model)
    veh = model.vehicle
    y0 = jnp.stack(rest.y)
    W0 = veh.static_load

    def f(y, z_r, W):
        return jnp.stack(field_at_force(model, rest, tuple(y), z_r, W))

    def q(y, z_r):
        return veh.tire_compression(tuple(y), z_r)

    A0, B0, b_W = jax.jacfwd(f, argnums=(0, 1, 2))(y0, rest.z_r0, W0)
    q_y, q_z = jax.jacfwd(q, argnums=(0, 1))(y0, rest.z_r0)
    # the controller's memory, only to check that the force at rest ignores it (`linearise`)
    leaves = jax.tree.leaves(rest.memory)
    d_memory = None
    if leaves and all(eqx.is_inexact_array(x) for x in leaves):
        def g(memory):
            return jnp.stack(field_at_force(model, rest._replace(memory=memory), rest.y,
                                            rest.z_r0, W0))
        d_memory = jax.jacfwd(g)(rest.memory)
    return A0, B0, b_W, q_y, q_z, f(y0, rest.z_r0, W0), d_memory


def _check_no_lag(model: Model) -> None:
    # A lag is a fifth state the right-hand side does not carry. Force and power limits
    # are inactive about rest (the slope of a clip inside its range is 1).
    if model.actuator.bandwidth_hz is not None:
        raise JaxsusError("the frequency response covers an actuator without a bandwidth "
                          "limit (Actuator(bandwidth_hz=None))")


def _check_at_rest(model: Model, ydot0, d_memory) -> None:
    """Refuse a controller that pushes at rest or whose force at rest depends on its memory
    (no checks inside a trace, e.g. a gradient over parameters)."""
    if not is_concrete(ydot0):
        return
    name = type(model.controller).__name__
    worst = float(jnp.max(jnp.abs(ydot0)))
    if not worst <= EQUILIBRIUM_TOL:
        raise JaxsusError(f"the static equilibrium is not at rest under {name} "
                          f"(|acceleration| {worst:.3g} m/s^2): the frequency response "
                          "needs a controller with F = 0 at rest")
    if any(bool(jnp.any(x != 0)) for x in jax.tree.leaves(d_memory)):
        raise JaxsusError(f"{name}'s force at rest depends on its memory: the "
                          "continuous-time linearisation would miss that delay")


def linearise_rut(model: Model) -> RutLinearisation:
    """The frequency response with soil memory: `RutLinearisation` of a quarter car on a
    `RutTerrain` (`linearise` calls it for that terrain). Checks as `linearise`."""
    _check_no_lag(model)
    soil = soil_impedance(model)
    A0, B0, b_W, q_y, q_z, ydot0, d_memory = _rut_jacobians(model)
    _check_at_rest(model, ydot0, d_memory)
    return RutLinearisation(A0=A0, B0=B0, b_W=b_W, q_y=q_y, q_z=q_z,
                            k_t=jnp.asarray(model.vehicle.tire.k_t), soil=soil)


HALF_CAR_OUTPUTS = ("heave", "pitch")  # a_cg / z (1/s^2), alpha / z (rad/(m s^2))
HALF_CAR_ROWS = {"heave": 1, "pitch": 3}  # the rows of dv_b/dt and domega/dt in A
HALF_CAR_UNITS = {"heave": "dB re 1 s^-2", "pitch": "dB re 1 rad m^-1 s^-2"}


def rest_state(model: Model) -> State:
    """The static equilibrium on the terrain in use, road at 0 (where a simulation starts)."""
    shape = () if model.vehicle.n_corners == 1 else (model.vehicle.n_corners,)
    return init_state(model, jnp.zeros(shape, jnp.result_type(float)))


def linearise(model: Model) -> Linearisation:
    """`jax.jacfwd` of `rhs` about the static equilibrium of `model` (docs/model.md section 11).

    Differentiable in the model's parameters. Raises `JaxsusError` when the equilibrium
    is not one (a controller that pushes at rest) or when the controller's force at rest
    depends on its memory (dynamics this linearisation would miss).

    On a `RutTerrain`: the quarter car's `RutLinearisation` (`linearise_rut`); the half car
    with the memory off, the memoryless half car's (`memoryless_equivalent`); the half car
    with the memory on is refused (its response is `sine_dwell`'s).
    """
    from .rut_soil import RutTerrain
    from .vehicles.convoy import refuse_convoy

    refuse_convoy(model.vehicle, "frf.linearise")
    if isinstance(model.terrain, RutTerrain):
        if model.vehicle.n_corners > 1 and not model.terrain.memory:
            # memory off: every solve is eq. 18 on rut.soil, the memoryless half car exactly
            return linearise(memoryless_equivalent(model))
        return linearise_rut(model)
    _check_no_lag(model)
    A, B, k_eq, ydot0, d_memory = _jacobians(model)
    _check_at_rest(model, ydot0, d_memory)
    if model.vehicle.n_corners > 1:
        veh = model.vehicle
        return HalfCarLinearisation(A=A, B=B, k_eq=k_eq,
                                    delay=veh.wheelbase_eff / veh.speed)
    return Linearisation(A=A, B=B, C=A[1], D=B[1], k_eq=k_eq)


@eqx.filter_jit
def _jacobians(model: Model):
    """A, B (the vector field's Jacobians in the state and the road at rest), k_eq, the
    vector field at rest and its derivative in the controller's memory (None without
    memory). The state (a tuple of arrays of any shape: one corner's scalars, or the half
    car's corners) is flattened to one vector (`ravel_pytree`), the road one sample per
    corner."""
    from jax.flatten_util import ravel_pytree

    rest = rest_state(model)
    y0, unravel = ravel_pytree(rest.y)
    # The memory is differentiated too, only to check that the force at rest ignores it.
    leaves = jax.tree.leaves(rest.memory)
    with_memory = bool(leaves) and all(eqx.is_inexact_array(x) for x in leaves)

    def f(y, z_r, memory):
        return ravel_pytree(rhs(model, rest._replace(memory=memory), unravel(y), z_r))[0]

    if with_memory:
        A, B, d_memory = jax.jacfwd(f, argnums=(0, 1, 2))(y0, rest.z_r0, rest.memory)
    else:
        A, B = jax.jacfwd(f, argnums=(0, 1))(y0, rest.z_r0, rest.memory)
        d_memory = None
    veh = model.vehicle
    q0 = veh.tire_compression(rest.y, rest.z_r0)
    k_eq = jax.grad(lambda q: contact(q, veh.tire, model.terrain)[0].sum())(q0)
    return A, B, k_eq, f(y0, rest.z_r0, rest.memory), d_memory


def frequency_grid(lo: float = DEFAULT_F_HZ[0], hi: float = DEFAULT_F_HZ[1],
                   n: int = DEFAULT_N_F) -> np.ndarray:
    """Log-spaced frequencies, Hz."""
    return np.geomspace(lo, hi, int(n))


def find_peaks(f_hz, gain_db, band=PEAK_BAND_HZ) -> tuple[np.ndarray, np.ndarray]:
    """Local maxima of `gain_db` with `band[0] <= f <= band[1]` (Hz), each refined by a
    parabola through it and its neighbours in (log f, dB). Returns `(peaks_hz, peaks_db)`."""
    f = np.asarray(f_hz, dtype=float)
    g = np.asarray(gain_db, dtype=float)
    i = np.nonzero((g[1:-1] > g[:-2]) & (g[1:-1] >= g[2:]))[0] + 1
    x = np.log(f)
    out_f, out_g = [], []
    for k in i:
        x0, x1, x2 = x[k - 1:k + 2]
        g0, g1, g2 = g[k - 1:k + 2]
        # Vertex of the parabola through the three points.
        d0, d2 = (g1 - g0) / (x1 - x0), (g2 - g1) / (x2 - x1)
        curv = (d2 - d0) / (x2 - x0)
        xv = float(np.clip(0.5 * (x0 + x1) - d0 / (2 * curv), x0, x2)) if curv < 0 else x1
        gv = g0 + d0 * (xv - x0) + curv * (xv - x0) * (xv - x1)
        fv = math.exp(xv)
        if band[0] <= fv <= band[1]:
            out_f.append(fv)
            out_g.append(gv)
    return np.array(out_f), np.array(out_g)


# --- the simulated (H1) estimate -----------------------------------------------------------

class SimulatedFRF(NamedTuple):
    """H1 estimate from simulation (numpy arrays, SI units).

    **Fields:** `f_hz` (Hz), `H` (complex, 1/s^2), `coherence` (|S_xy|^2 / (S_xx S_yy),
    1 for a linear noise-free system), `n_roads`, `duration_s` (per road), `nperseg`
    (periods per Welch segment), `road` (the `Road` the roads were drawn from).
    """

    f_hz: np.ndarray
    H: np.ndarray
    coherence: np.ndarray
    n_roads: int
    duration_s: float
    nperseg: int
    road: Road

    @property
    def gain_db(self) -> np.ndarray:
        return 20.0 * np.log10(np.abs(self.H))


def small_amplitude_road(roughness: float = DEFAULT_ROUGHNESS,
                         speed: float = DEFAULT_SPEED) -> Road:
    """The random road of the simulated estimate: ISO 8608 shape, tiny roughness."""
    return Road(roughness=roughness, speed=speed, f_min=DEFAULT_F_MIN)


def simulated_frf(model: Model, *, n_roads: int = DEFAULT_N_ROADS,
                  duration: float = DEFAULT_DURATION, seed: int = 0, road: Road | None = None,
                  nperseg: int | None = None, f_max: float = DEFAULT_F_MAX_SIM,
                  batch_size: int = 4, progress: bool = False,
                  label: str = "frf") -> SimulatedFRF:
    """H1 = S_{z_r a_s} / S_{z_r z_r} from `n_roads` random roads of `duration` s each.

    For a `HalfCar`, a dict output -> `SimulatedFRF` of "heave" (a_cg) and "pitch"
    (alpha) over the front wheel's road (the rear's the same profile N_L periods later).

    The roads are `generate_roads(seed, road, ...)` (default `small_amplitude_road()`),
    run through `simulate` with trajectories; the spectra are Welch's (Hann window,
    `nperseg` periods per segment, default 32.768 s worth, at most the road length), from
    `jax.scipy.signal`, averaged over roads. Batches of `batch_size` roads, all of one
    shape (the last padded), with a progress bar on stderr when `progress`.
    """
    road = small_amplitude_road() if road is None else road
    dt = float(model.dt)
    n_steps = n_steps_for(duration, dt)
    if int(n_roads) < 1:
        raise JaxsusError(f"n_roads must be >= 1, got {n_roads}")
    if n_steps < 256:
        raise JaxsusError(f"duration {duration:g} s is too short for a spectrum "
                          f"(at least 256 periods of {dt:g} s)")
    if nperseg is None:
        nperseg = int(round(DEFAULT_SEGMENT_S / dt))
    nperseg = min(int(nperseg), n_steps)
    veh = model.vehicle
    half = veh.n_corners > 1
    # the half car: the front wheel's road is the input, N_L samples ahead of the rear's
    roads = np.asarray(generate_roads(seed, road, int(n_roads), n_steps + veh.delay_steps, dt))
    batch = max(1, min(int(batch_size), len(roads)))
    bar = Progress(len(roads), label, "roads", enabled=progress)
    names = HALF_CAR_OUTPUTS if half else ("a_s",)
    Sxy, Sxx, Syy = ({k: 0.0 for k in names} for _ in range(3))
    for i in range(0, len(roads), batch):
        chunk = roads[i:i + batch]
        n_real = len(chunk)
        if n_real < batch:  # one shape for every batch: one compilation
            chunk = np.concatenate([chunk, np.repeat(chunk[-1:], batch - n_real, axis=0)])
        obs = simulate(model, chunk, trajectory=True).trajectory
        if half:
            x = obs.z_r[..., 0]
            ys = _heave_and_pitch(veh, obs.a_s[..., 0], obs.a_s[..., 1])
        else:
            x, ys = obs.z_r, {"a_s": obs.a_s}
        for k, y in ys.items():
            f, xy, xx, yy = _spectra(x, y, 1.0 / dt, nperseg)
            Sxy[k] = Sxy[k] + np.asarray(xy)[:n_real].sum(0)
            Sxx[k] = Sxx[k] + np.asarray(xx)[:n_real].sum(0)
            Syy[k] = Syy[k] + np.asarray(yy)[:n_real].sum(0)
        bar.update(i + n_real)
    bar.close()
    f = np.asarray(f)
    keep = (f > 0) & (f <= f_max)
    out = {}
    for k in names:
        H = Sxy[k][keep] / Sxx[k][keep]
        coh = np.abs(Sxy[k][keep]) ** 2 / (Sxx[k][keep] * Syy[k][keep])
        out[k] = SimulatedFRF(f_hz=f[keep], H=H, coherence=coh, n_roads=int(n_roads),
                              duration_s=n_steps * dt, nperseg=nperseg, road=road)
    return out if half else out["a_s"]


def _heave_and_pitch(veh, a_f, a_r) -> dict:
    """The half car's heave a_cg and pitch alpha from the body's acceleration over the front
    and the rear axle (the effective arms l_f, l_r; SI units)."""
    l_f, l_r = float(veh.l_f_eff), float(veh.l_r_eff)
    return {"heave": (l_r * a_f + l_f * a_r) / (l_f + l_r), "pitch": (a_f - a_r) / (l_f + l_r)}


@functools.partial(jax.jit, static_argnums=(2, 3))
def _spectra(x, y, fs, nperseg):
    from jax.scipy.signal import csd, welch

    f, Sxy = csd(x, y, fs=fs, nperseg=nperseg)
    _, Sxx = welch(x, fs=fs, nperseg=nperseg)
    _, Syy = welch(y, fs=fs, nperseg=nperseg)
    return f, Sxy, Sxx, Syy


# --- the sine dwell (a simulated check of the linearisation at single frequencies) -----------

DEFAULT_DWELL_AMPLITUDE = 5e-4  # m: 0.5 mm, within the rut soil's linear range at 20 m/s
DEFAULT_DWELL_S = 1.5  # s per frequency
DEFAULT_DWELL_SETTLE_S = 0.3  # s left out at the start of each dwell
# the half car's corner outputs of a dwell besides heave and pitch: the body's acceleration
# over the front and the rear axle, a_f / z and a_r / z (1/s^2)
HALF_CAR_CORNER_OUTPUTS = ("front", "rear")


def memoryless_equivalent(model: Model) -> Model:
    """`model` with its `RutTerrain` replaced by the memoryless soil it is built on
    (`terrain.rut.soil`, eq. 18): the same vehicle, load, controller and actuator. What
    `RutTerrain(memory=False)` computes, as a model `linearise` covers for every vehicle."""
    from .rut_soil import RutTerrain

    if not isinstance(model.terrain, RutTerrain):
        return model
    return Model(vehicle=model.vehicle, terrain=model.terrain.rut.soil,
                 controller=model.controller, dt=model.dt, actuator=model.actuator)


def _check_dwell(f, dt, amplitude, duration, settle) -> None:
    if f.size == 0 or not np.all(np.isfinite(f)) or np.any(f <= 0) or np.any(f >= 0.5 / dt):
        raise JaxsusError(f"sine_dwell f_hz must be in (0, {0.5 / dt:g}) Hz (below Nyquist at "
                          f"dt {dt:g} s), got {np.array2string(f, precision=4)}")
    if not (math.isfinite(amplitude) and amplitude > 0):
        raise JaxsusError(f"sine_dwell amplitude must be in (0, inf) m, got {amplitude:g}")
    if not (math.isfinite(settle) and settle >= 0):
        raise JaxsusError(f"sine_dwell settle must be in [0, duration) s, got {settle:g}")
    period = 1.0 / float(np.min(f))
    if not (math.isfinite(duration) and duration - settle >= period - 0.5 * dt):
        raise JaxsusError(f"sine_dwell duration - settle ({duration:g} - {settle:g} s) must hold "
                          f"one period of the lowest frequency: duration must be in "
                          f"[settle + {period:g}, inf) s")


def sine_dwell(model: Model, f_hz, *, amplitude: float = DEFAULT_DWELL_AMPLITUDE,
               duration: float = DEFAULT_DWELL_S,
               settle: float = DEFAULT_DWELL_SETTLE_S):
    """The response simulated at single frequencies: the road z = amplitude sin(2 pi f t),
    one road per frequency of `f_hz` (Hz, below Nyquist), all run as one batch through the
    library's step, `duration` s each.

    The quarter car: returns complex H = a_s / z_r (1/s^2), one per frequency. The half car:
    the same road at the front wheel and at the rear wheel the wheelbase later (z(t -
    N_L dt), the half car's own road delay); returns a dict of complex arrays over the
    FRONT wheel's road z, as `HalfCarLinearisation.response`: "heave" a_cg / z (1/s^2),
    "pitch" alpha / z (rad/(m s^2)), and "front", "rear" the body's acceleration over each
    axle / z (1/s^2).

    Start: from a linearisation's steady sinusoidal state (positions and velocities; the
    soil's window at its steady pass), so the vehicle's own modes are hardly excited: the
    model's own linearisation where it has one (rigid, memoryless soil, the quarter car on a
    `RutTerrain`); the half car on a `RutTerrain` from the memoryless half car's on the same
    soil (`memoryless_equivalent`: exact with the memory off). With the memory on that start
    is off by only the difference of the two steady responses (the rear wheel's stiffer,
    compacted ground), a smaller transient than a start from rest, which excites the lightly
    damped body modes at the full response. The first `settle` s are left out and the rest,
    cut to whole periods, is projected onto exp(j 2 pi f t), for the acceleration and the held
    road sample alike; `duration - settle` must hold one period of the lowest frequency."""
    from ._simulate import cast_model, lookahead_steps
    from .vehicles.convoy import refuse_convoy

    refuse_convoy(model.vehicle, "frf.sine_dwell")
    veh = model.vehicle
    half = veh.n_corners > 1
    f = np.atleast_1d(np.asarray(f_hz, dtype=float))
    dt = float(model.dt)
    _check_dwell(f, dt, float(amplitude), float(duration), float(settle))
    n = int(round(duration / dt))
    t = np.arange(n) * dt
    dtype = jnp.result_type(float)
    model = cast_model(model, dtype)
    # road sample j is met by the last (rear) wheel at period j and by the front wheel at
    # period j - N_L: with t_j = (j - N_L) dt the front's road is amplitude sin(w t)
    n_l, n_ahead = veh.delay_steps, lookahead_steps(model)
    t_road = (np.arange(n + n_ahead) - n_l) * dt
    roads = amplitude * np.sin(2 * np.pi * f[:, None] * t_road[None, :])
    ref = memoryless_equivalent(model) if half else model
    lin = linearise(ref)
    # z = Re(-j amplitude e^{j w t}): the steady state's deviations at t = 0
    dy0 = np.real(np.asarray(lin.state_response(f)) * (-1j * amplitude))
    a_s, z_r = _dwell_run(model, jnp.asarray(dy0, dtype), jnp.asarray(roads, dtype))
    a_s, z_r = np.asarray(a_s), np.asarray(z_r)
    if half:
        a_f, a_r = a_s[..., 0], a_s[..., 1]
        ys = {**_heave_and_pitch(veh, a_f, a_r), "front": a_f, "rear": a_r}
        x = z_r[..., 0]  # the front wheel's held road sample
    else:
        ys, x = {"a_s": a_s}, z_r
    out = {k: [] for k in ys}
    i0 = int(round(settle / dt))
    for k, fk in enumerate(f):
        whole = int(np.floor((n - i0) * dt * fk + 1e-9)) / fk  # s: whole periods
        i1 = i0 + max(1, int(round(whole / dt)))
        e = np.exp(-2j * np.pi * fk * t[i0:i1])
        zx = np.sum(x[k, i0:i1] * e)
        for name, y in ys.items():
            out[name].append(np.sum(y[k, i0:i1] * e) / zx)
    out = {k: np.array(v) for k, v in out.items()}
    return out if half else out["a_s"]


def _dwell_run(model, dy0, roads):
    """`_dwell`, the batch split over the local devices when there are several (the CLI's
    one CPU device per core): the rut step is costly, and a batch on one device runs on one
    core."""
    from ._sharding import road_mesh, run_sharded

    devs = jax.local_devices()
    if len(devs) < 2 or roads.shape[0] < 2:
        return _dwell(model, dy0, roads)
    packed = jnp.concatenate([dy0, roads], axis=1)  # one sharded array: start and road
    return run_sharded(_dwell_packed, model, packed, road_mesh(devs), dy0.shape[1])


def _dwell_packed(model, packed, n_y):
    return _dwell(model, packed[:, :n_y], packed[:, n_y:])


@eqx.filter_jit
def _dwell(model, dy0, roads):
    from jax.flatten_util import ravel_pytree

    from ._simulate import advance
    from ._step import init_state

    shape = () if model.vehicle.n_corners == 1 else (model.vehicle.n_corners,)

    def one(dy, road):
        # at rest on the road at 0 (the linearisation's rest), then the steady deviations
        st = init_state(model, jnp.zeros(shape, road.dtype))
        y0, unravel = ravel_pytree(st.y)
        st = st._replace(y=unravel(y0 + dy))
        _, obs = advance(model, st, road, trajectory=True)
        return obs.a_s, obs.z_r
    return jax.vmap(one)(dy0, roads)


# --- what `jaxsus frf` computes, per terrain ----------------------------------------------
# The half car on the rut soil with memory: a sine dwell per frequency (no linearisation).
# The grid is coarse because the rut half-car step costs two to three hundred memoryless
# ones: 32 log-spaced points over 0.5-25 Hz, 2.5 s each (0.5 s settle: whole periods from
# 0.5 Hz up), one batch.
DEFAULT_RUT_DWELL_BAND = (0.5, 25.0)  # Hz
DEFAULT_RUT_DWELL_N = 32
DEFAULT_RUT_DWELL_S = 2.5  # s per frequency
DEFAULT_RUT_DWELL_SETTLE_S = 0.5  # s


def dwell_grid(lo: float = DEFAULT_RUT_DWELL_BAND[0], hi: float = DEFAULT_RUT_DWELL_BAND[1],
               n: int = DEFAULT_RUT_DWELL_N) -> np.ndarray:
    """The half car's rut dwell frequencies, Hz (log-spaced, `n` >= 1 of them)."""
    if not (0 < lo <= hi and math.isfinite(hi)):
        raise JaxsusError(f"the dwell band must satisfy 0 < f_min <= f_max < inf Hz, got "
                          f"{lo:g}, {hi:g}")
    if int(n) < 1:
        raise JaxsusError(f"the dwell's number of frequencies must be in [1, inf), got {n}")
    return np.geomspace(lo, hi, int(n))


def _is_rut_with_memory(model) -> bool:
    from .rut_soil import RutTerrain

    return isinstance(model.terrain, RutTerrain) and model.terrain.memory


def run_frf(models: dict[str, Model], *, simulate_estimate: bool = True, seed: int = 0,
            n_roads: int = DEFAULT_N_ROADS, duration: float = DEFAULT_DURATION,
            f_hz=None, progress: bool = False, passive_reference: bool = True,
            dwell_f_hz=None, dwell_amplitude: float = DEFAULT_DWELL_AMPLITUDE,
            dwell_duration: float = DEFAULT_RUT_DWELL_S,
            dwell_settle: float = DEFAULT_RUT_DWELL_SETTLE_S) -> dict:
    """Linearisation (and simulated estimate) for each model, keyed by terrain name.

    `models`: terrain name ("rigid", "soft") -> `Model`. Returns terrain ->
    {"model", "lin", "f_hz", "H", "peaks_hz", "peaks_db", "sim" (a `SimulatedFRF` or None),
    "passive" (the passive car's linearisation on that terrain, for reference, when the
    model's controller is not passive and `passive_reference`)}. For a `HalfCar`:
    {"model", "lin" (a `HalfCarLinearisation`), "f_hz", "outputs": {"heave" | "pitch":
    {"H", "peaks_hz", "peaks_db", "sim"}}, "passive"}.

    The half car on a `RutTerrain` with memory has no linearisation: its entry is the
    simulated `sine_dwell` at `dwell_f_hz` (default `dwell_grid()`, Hz), `dwell_amplitude`
    m, `dwell_duration` s each with `dwell_settle` s left out: {"model", "lin": None,
    "f_hz" (the dwell's), "outputs": {"heave" | "pitch": {"H", "peaks_hz", "peaks_db",
    "sim": None}}, "corners": {"front" | "rear": H}, "dwell": {"amplitude_m",
    "duration_s", "settle_s"}, "reference" (the memoryless half car's entry on the same
    soil and load, linearised on `f_hz`), "passive": None}.
    """
    from .controllers import Passive

    f = frequency_grid() if f_hz is None else np.asarray(f_hz, dtype=float)
    out = {}
    for name, model in models.items():
        if model.vehicle.n_corners > 1 and _is_rut_with_memory(model):
            fd = dwell_grid() if dwell_f_hz is None else np.asarray(dwell_f_hz, dtype=float)
            out[name] = _half_car_rut_entry(name, model, f, fd, dwell_amplitude,
                                            dwell_duration, dwell_settle)
            continue
        if model.vehicle.n_corners > 1:
            out[name] = _half_car_entry(name, model, f, simulate_estimate, seed, n_roads,
                                        duration, progress, passive_reference)
            continue
        lin = linearise(model)
        H = np.asarray(lin.response(f))
        pk_f, pk_g = find_peaks(f, 20 * np.log10(np.abs(H)))
        entry = {"model": model, "lin": lin, "f_hz": f, "H": H, "peaks_hz": pk_f,
                 "peaks_db": pk_g, "sim": None, "passive": None}
        if passive_reference and not isinstance(model.controller, Passive):
            entry["passive"] = linearise(eqx.tree_at(lambda m: m.controller, model, Passive()))
        if simulate_estimate:
            entry["sim"] = simulated_frf(model, n_roads=n_roads, duration=duration, seed=seed,
                                         progress=progress, label=f"frf {name}")
        out[name] = entry
    return out


def _half_car_entry(name, model, f, simulate_estimate, seed, n_roads, duration, progress,
                    passive_reference) -> dict:
    from .controllers import Passive

    lin = linearise(model)
    sims = (simulated_frf(model, n_roads=n_roads, duration=duration, seed=seed,
                          progress=progress, label=f"frf {name}") if simulate_estimate else {})
    outputs = {}
    for k in HALF_CAR_OUTPUTS:
        H = np.asarray(lin.response(f, k))
        pk_f, pk_g = find_peaks(f, 20 * np.log10(np.abs(H)))
        outputs[k] = {"H": H, "peaks_hz": pk_f, "peaks_db": pk_g, "sim": sims.get(k)}
    passive = None
    if passive_reference and not isinstance(model.controller, Passive):
        passive = linearise(eqx.tree_at(lambda m: m.controller, model, Passive()))
    return {"model": model, "lin": lin, "f_hz": f, "outputs": outputs, "passive": passive,
            "sim": None}


def _half_car_rut_entry(name, model, f, f_dwell, amplitude, duration, settle) -> dict:
    """The half car on the rut soil with memory: the simulated sine dwell, with the
    memoryless half car's linearisation (same soil, same load) as its reference."""
    ref = _half_car_entry(name, memoryless_equivalent(model), f, False, 0, 1, 1.0, False,
                          False)
    H = sine_dwell(model, f_dwell, amplitude=amplitude, duration=duration, settle=settle)
    outputs = {}
    for k in HALF_CAR_OUTPUTS:
        pk_f, pk_g = find_peaks(f_dwell, _gain_db(H[k]))
        outputs[k] = {"H": H[k], "peaks_hz": pk_f, "peaks_db": pk_g, "sim": None}
    return {"model": model, "lin": None, "f_hz": np.asarray(f_dwell, dtype=float),
            "outputs": outputs, "corners": {k: H[k] for k in HALF_CAR_CORNER_OUTPUTS},
            "dwell": {"amplitude_m": float(amplitude), "duration_s": float(duration),
                      "settle_s": float(settle)},
            "reference": ref, "passive": None, "sim": None}


def _is_half(entry) -> bool:
    return "outputs" in entry


def _is_dwell(entry) -> bool:
    return "dwell" in entry


def body_and_wheel_peaks(entry: dict) -> dict:
    """The largest peak below and above the split frequency sqrt(f_body f_wheel), with the
    uncoupled undamped frequencies f_body = sqrt(k_s k_eq / (k_s + k_eq) / m_s) / 2 pi and
    f_wheel = sqrt((k_s + k_eq) / m_u) / 2 pi: `{"body": (Hz, dB) | None, "wheel": ...}`."""
    veh, k_eq = entry["model"].vehicle, float(entry["lin"].k_eq)
    k_s, m_s, m_u = float(veh.k_s), float(veh.m_s), float(veh.m_u)
    f_b = math.sqrt(k_s * k_eq / (k_s + k_eq) / m_s) / (2 * math.pi)
    f_w = math.sqrt((k_s + k_eq) / m_u) / (2 * math.pi)
    split = math.sqrt(f_b * f_w)
    res = {}
    for key, sel in (("body", entry["peaks_hz"] < split), ("wheel", entry["peaks_hz"] >= split)):
        if not sel.any():
            res[key] = None
            continue
        j = np.argmax(np.where(sel, entry["peaks_db"], -np.inf))
        res[key] = (float(entry["peaks_hz"][j]), float(entry["peaks_db"][j]))
    return res


# --- drawing and tabulating `run_frf` (`jaxsus frf`, `jaxsus paper`) ------------------------

FRF_COLORS = {"rigid": "tab:blue", "soft": "tab:orange", "rut": "tab:green"}  # per terrain


def _gain_db(H):
    return 20.0 * np.log10(np.abs(H))


def _is_rigid(entry) -> bool:
    from ._soil import Rigid

    return isinstance(entry["model"].terrain, Rigid)


def _controller_name(entry) -> str:
    return type(entry["model"].controller).__name__.lower()


def simulated_near(entry: dict, f0: float) -> float:
    """The simulated estimate's gain at the bin nearest `f0` Hz, dB (NaN without one)."""
    sim = entry["sim"]
    if sim is None:
        return float("nan")
    return float(sim.gain_db[np.argmin(np.abs(sim.f_hz - f0))])


def frf_json(result: dict) -> dict:
    """The `--json` object: terrain -> {f_hz, gain_db, peaks_hz, peaks_db (the
    linearisation), simulated: {f_hz, gain_db, coherence, ...} or null, ...}; Hz, dB re 1 s^-2.
    For the half car the same per output: terrain -> {"heave": {f_hz, gain_db, peaks_hz,
    peaks_db, unit, simulated}, "pitch": {...}, modes, k_eq_n_per_m (front, rear),
    delay_s, wheelbase_eff_m, speed_m_s, ...}. The half car on the rut soil with memory
    (`run_frf`'s dwell entry): {"method": "sine_dwell", "note" (a simulated dwell at amplitude
    A, not a linearisation), amplitude_m, duration_s, settle_s, "heave" | "pitch" | "front" |
    "rear": {f_hz, gain_db, phase_deg, unit (heave, pitch: peaks_hz, peaks_db)},
    "memoryless_reference": the memoryless half car's object, ...}."""
    out = {}
    for name, e in result.items():
        if _is_half(e):
            out[name] = _half_car_json(e)
            continue
        d = {"controller": _controller_name(e), "soil": None if _is_rigid(e) else
             e["model"].terrain.name,
             "f_hz": e["f_hz"].tolist(), "gain_db": _gain_db(e["H"]).tolist(),
             "peaks_hz": e["peaks_hz"].tolist(), "peaks_db": e["peaks_db"].tolist(),
             "k_eq_n_per_m": float(e["lin"].k_eq), "modes": e["lin"].modes()}
        sim = e["sim"]
        d["simulated"] = None if sim is None else {
            "f_hz": sim.f_hz.tolist(), "gain_db": sim.gain_db.tolist(),
            "coherence": sim.coherence.tolist(), "n_roads": sim.n_roads,
            "duration_s": sim.duration_s, "nperseg": sim.nperseg,
            "roughness_m3": float(sim.road.roughness), "speed_m_s": float(sim.road.speed)}
        out[name] = d
    return out


def _sim_json(sim):
    return None if sim is None else {
        "f_hz": sim.f_hz.tolist(), "gain_db": sim.gain_db.tolist(),
        "coherence": sim.coherence.tolist(), "n_roads": sim.n_roads,
        "duration_s": sim.duration_s, "nperseg": sim.nperseg,
        "roughness_m3": float(sim.road.roughness), "speed_m_s": float(sim.road.speed)}


def _dwell_json(e) -> dict:
    """The half car on the rut soil with memory: the sine dwell's curves (gain and phase)
    and peaks, and the memoryless reference's `_half_car_json` under "memoryless_reference"."""
    veh, dw = e["model"].vehicle, e["dwell"]
    d = {"controller": _controller_name(e), "vehicle": "half", "soil": e["model"].terrain.name,
         "method": "sine_dwell",
         "note": (f"simulated sine dwell at amplitude {dw['amplitude_m']:g} m (the road z = A "
                  "sin(2 pi f t) at the front wheel, the rear's the wheelbase later), not a "
                  "linearisation"),
         "amplitude_m": dw["amplitude_m"], "duration_s": dw["duration_s"],
         "settle_s": dw["settle_s"], "speed_m_s": veh.speed, "delay_steps": veh.delay_steps,
         "delay_s": veh.delay_steps * float(e["model"].dt),
         "wheelbase_eff_m": veh.wheelbase_eff}
    outs = {**{k: o["H"] for k, o in e["outputs"].items()}, **e["corners"]}
    for k, H in outs.items():
        d[k] = {"unit": HALF_CAR_UNITS.get(k, HALF_CAR_UNITS["heave"]),
                "f_hz": e["f_hz"].tolist(), "gain_db": _gain_db(H).tolist(),
                "phase_deg": np.degrees(np.angle(H)).tolist()}
        if k in e["outputs"]:
            d[k].update(peaks_hz=e["outputs"][k]["peaks_hz"].tolist(),
                        peaks_db=e["outputs"][k]["peaks_db"].tolist())
    ref = _half_car_json(e["reference"])
    ref["note"] = "the memoryless half car on the same soil and load: linearisation"
    d["memoryless_reference"] = ref
    return d


def _half_car_json(e) -> dict:
    if _is_dwell(e):
        return _dwell_json(e)
    veh, lin = e["model"].vehicle, e["lin"]
    d = {"controller": _controller_name(e), "vehicle": "half",
         "soil": None if _is_rigid(e) else e["model"].terrain.name,
         "speed_m_s": veh.speed, "delay_steps": veh.delay_steps, "delay_s": lin.delay,
         "wheelbase_eff_m": veh.wheelbase_eff,
         "k_eq_n_per_m": np.asarray(lin.k_eq).tolist(), "modes": lin.modes()}
    for k, o in e["outputs"].items():
        d[k] = {"unit": HALF_CAR_UNITS[k], "f_hz": e["f_hz"].tolist(),
                "gain_db": _gain_db(o["H"]).tolist(), "peaks_hz": o["peaks_hz"].tolist(),
                "peaks_db": o["peaks_db"].tolist(), "simulated": _sim_json(o["sim"])}
    return d


def half_car_table(result: dict) -> str:
    """The half car's modes and its heave and pitch peaks per terrain (`run_frf`'s result),
    with the simulated estimate at each peak where there is one."""
    lines = []
    for name, e in result.items():
        veh = e["model"].vehicle
        if _is_dwell(e):
            lines.extend(_dwell_table(name, e))
            continue
        lines.append(f"{_label(name, e)}: modes " + ", ".join(
            f"{m['f_hz']:.3f} Hz (zeta {m['damping_ratio']:.2f})" for m in e["lin"].modes())
            + f"; rear road {veh.delay_steps} periods after the front (L_eff "
              f"{veh.wheelbase_eff:.3f} m at {veh.speed:g} m/s)")
        for k, o in e["outputs"].items():
            sim = o["sim"]
            pk = []
            for fk, gk in zip(o["peaks_hz"], o["peaks_db"]):
                txt = f"{fk:.2f} Hz {gk:.1f} dB"
                if sim is not None:
                    txt += f" (sim {float(sim.gain_db[np.argmin(np.abs(sim.f_hz - fk))]):.1f})"
                pk.append(txt)
            lines.append(f"  {k:<6} peaks ({HALF_CAR_UNITS[k]}): " + ("; ".join(pk) or "none"))
    return "\n".join(lines)


def _peaks_text(f, g) -> str:
    return "; ".join(f"{fk:.2f} Hz {gk:.1f} dB" for fk, gk in zip(f, g)) or "none"


def _dwell_table(name, e) -> list[str]:
    """The rut half car's lines: the dwell's peaks per output, then the memoryless
    reference's modes and peaks (its linearisation), labelled as such."""
    veh, dw, ref, f = e["model"].vehicle, e["dwell"], e["reference"], e["f_hz"]
    lines = [f"{_label(name, e)}: simulated sine dwell (not a linearisation) at amplitude "
             f"{dw['amplitude_m']:g} m, {len(f)} frequencies {f[0]:g}-{f[-1]:g} Hz, "
             f"{dw['duration_s']:g} s each ({dw['settle_s']:g} s settle); rear road "
             f"{veh.delay_steps} periods after the front (L_eff {veh.wheelbase_eff:.3f} m at "
             f"{veh.speed:g} m/s)"]
    for k, o in e["outputs"].items():
        lines.append(f"  {k:<6} dwell peaks ({HALF_CAR_UNITS[k]}): "
                     + _peaks_text(o["peaks_hz"], o["peaks_db"]))
    lines.append(f"  memoryless reference ({ref['model'].terrain.name}, same load; "
                 "linearisation): modes " + ", ".join(
                     f"{m['f_hz']:.3f} Hz (zeta {m['damping_ratio']:.2f})"
                     for m in ref["lin"].modes()))
    for k, o in ref["outputs"].items():
        lines.append(f"  {k:<6} reference peaks ({HALF_CAR_UNITS[k]}): "
                     + _peaks_text(o["peaks_hz"], o["peaks_db"]))
    return lines


def frf_table(result: dict, reference: dict | None = None) -> str:
    """The body and wheel-hop peaks of `run_frf`'s `result`, with the simulated estimate at
    each peak; with `reference` (the keys of `jaxsus.paper.PAPER_FREQUENCY`: rigid-road
    body and wheel-hop Hz, wheel-hop dB rigid and soft) beside those reference values."""
    rows = [("terrain", "controller", "peak", "f [Hz]", "gain [dB]", "sim. [dB]")
            + (("paper f [Hz]", "paper [dB]") if reference else ())]
    P = reference or {}
    paper = {} if not reference else {
        ("rigid", "body"): (f"~{P['body_resonance_hz']:g}", "-"),
        ("rigid", "wheel"): (f"~{P['wheel_hop_hz']:g}", f"~{P['wheel_hop_peak_db_rigid']:g}"),
        ("soft", "body"): ("lower", "-"),
        ("soft", "wheel"): ("lower", f"~{P['wheel_hop_peak_db_soft']:g}")}
    for name, e in result.items():
        pk = body_and_wheel_peaks(e)
        for key, label in (("body", "body"), ("wheel", "wheel hop")):
            ref = paper.get((name, key), ("-", "-")) if reference else ()
            if pk[key] is None:
                rows.append((name, _controller_name(e), label, "none", "-", "-", *ref))
                continue
            fk, gk = pk[key]
            sim = simulated_near(e, fk)
            rows.append((name, _controller_name(e), label, f"{fk:.2f}", f"{gk:.1f}",
                         "-" if math.isnan(sim) else f"{sim:.1f}", *ref))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) if i < 3 else c.rjust(w)
                               for i, (c, w) in enumerate(zip(r, widths))) for r in rows)


def _label(name, e) -> str:
    return name if _is_rigid(e) else f"{name} ({e['model'].terrain.name})"


def _log_thinned(f, per_decade):
    """Indices of `f` (increasing, > 0) at most `per_decade` per decade."""
    k = np.floor(np.log10(f) * per_decade)
    return np.nonzero(np.r_[True, k[1:] != k[:-1]])[0]


def plot_frf(result: dict, path: str, reference: dict | None = None) -> str:
    """|a_s / z_r| in dB against frequency: `run_frf`'s linearisation (lines, peaks marked),
    the simulated H1 estimate (dots), the passive car for reference (dotted, when the
    controller is another) and, with `reference` (as in `frf_table`), the paper's resonances
    and wheel-hop peaks; below, the simulation's coherence. Writes a PNG; returns `path`."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 7.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax, axc = fig.subplots(2, 1, sharex=True, height_ratios=(3, 1))
    for name, e in result.items():
        c, where = FRF_COLORS.get(name), _label(name, e)
        ax.semilogx(e["f_hz"], _gain_db(e["H"]), color=c, lw=1.6,
                    label=f"{where}: linearisation (k_eq = {float(e['lin'].k_eq) / 1e3:.0f} kN/m)")
        if e["passive"] is not None:
            ax.semilogx(e["f_hz"], _gain_db(np.asarray(e["passive"].response(e["f_hz"]))),
                        color=c, lw=1.0, ls=":", label=f"{where}: passive, for reference")
        sim = e["sim"]
        if sim is not None:
            # About 60 bins per decade: the dots stay visible on the line.
            pick = _log_thinned(sim.f_hz, 60)
            ax.semilogx(sim.f_hz[pick], sim.gain_db[pick], "o", color=c, ms=3.5, mfc="none",
                        mew=0.8, label=f"{where}: simulated H1 ({sim.n_roads} roads x "
                              f"{sim.duration_s:.0f} s)")
            axc.semilogx(sim.f_hz, sim.coherence, color=c, lw=1.0, label=where)
        ax.plot(e["peaks_hz"], e["peaks_db"], "v", color=c, ms=7, mec="k")
        for fk, gk in zip(e["peaks_hz"], e["peaks_db"]):
            right = name == "rigid"  # the two body peaks are close: labels on either side
            ax.annotate(f"{fk:.2f} Hz, {gk:.1f} dB", (fk, gk), textcoords="offset points",
                        xytext=(6 if right else -6, 7), ha="left" if right else "right",
                        fontsize=8, color=c,
                        bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none",
                              "alpha": 0.8})
    if reference:
        _draw_reference(ax, reference)
    for lim in PEAK_BAND_HZ:
        ax.axvline(lim, color="0.75", lw=0.8)
        axc.axvline(lim, color="0.75", lw=0.8)
    hi = max(float(np.max(_gain_db(e["H"]))) for e in result.values())
    ctrls = ", ".join(sorted({_controller_name(e) for e in result.values()}))
    ax.set(ylim=(hi - 35, hi + 5), ylabel="|a_s / z_r| [dB re 1 s$^{-2}$]",
           title=f"Road displacement to body acceleration, {ctrls} (cf. paper Fig. 10); "
                 f"peaks in {PEAK_BAND_HZ[0]:g}-{PEAK_BAND_HZ[1]:g} Hz")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7.5, loc="upper left")  # the empty corner: below 0.5 Hz, high dB
    axc.set(xlabel="frequency f [Hz]", ylabel="coherence [-]", ylim=(0.9, 1.005),
            title="Coherence of the simulated estimate (1: linear, noise free)")
    axc.grid(True, which="both", alpha=0.3)
    if any(e["sim"] is not None for e in result.values()):
        axc.legend(fontsize=7.5, loc="lower right")
    f = next(iter(result.values()))["f_hz"]
    ax.set_xlim(f[0], f[-1])
    fig.savefig(ensure_parent(path), dpi=110)
    return path




def plot_half_car_frf(result: dict, path: str) -> str:
    """The half car's heave |a_cg / z| and pitch |alpha / z| in dB against frequency (the
    front wheel's road z, the rear's delayed by L_eff / v): the linearisation per terrain
    (lines, peaks marked), the simulated H1 estimate (dots), the passive car for reference
    (dotted, when the controller is another). Writes a PNG; returns `path`."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 7.5), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 1, sharex=True)
    for ax, k in zip(axes, HALF_CAR_OUTPUTS):
        for name, e in result.items():
            c, where, o = FRF_COLORS.get(name), _label(name, e), e["outputs"][k]
            if _is_dwell(e):
                _draw_dwell(ax, k, where, e)
                continue
            ax.semilogx(e["f_hz"], _gain_db(o["H"]), color=c, lw=1.6,
                        label=f"{where}: linearisation")
            if e["passive"] is not None:
                ax.semilogx(e["f_hz"], _gain_db(np.asarray(e["passive"].response(e["f_hz"], k))),
                            color=c, lw=1.0, ls=":", label=f"{where}: passive, for reference")
            sim = o["sim"]
            if sim is not None:
                pick = _log_thinned(sim.f_hz, 60)
                ax.semilogx(sim.f_hz[pick], sim.gain_db[pick], "o", color=c, ms=3.5,
                            mfc="none", mew=0.8, label=f"{where}: simulated H1")
            ax.plot(o["peaks_hz"], o["peaks_db"], "v", color=c, ms=7, mec="k")
        e0 = next(iter(result.values()))
        delay = e0["model"].vehicle.delay_steps * float(e0["model"].dt)
        ax.set(ylabel=f"|{'a_cg' if k == 'heave' else 'alpha'} / z| [{HALF_CAR_UNITS[k]}]",
               title=f"half car, {k}: road at the front wheel, the rear's "
                     f"{delay * 1e3:.0f} ms later")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7.5, loc="lower left")
    f = next(iter(result.values()))["f_hz"]
    axes[1].set(xlabel="frequency f [Hz]", xlim=(f[0], f[-1]))
    fig.savefig(ensure_parent(path), dpi=110)
    return path


def _draw_dwell(ax, k, where, e) -> None:
    """The rut half car's dwell (dots joined, the terrain's colour) and the memoryless
    reference's linearisation (a line, the soft soil's colour), each labelled."""
    ref, dw, o = e["reference"], e["dwell"], e["outputs"][k]
    c, c_ref = FRF_COLORS["rut"], FRF_COLORS["soft"]
    ax.semilogx(ref["f_hz"], _gain_db(ref["outputs"][k]["H"]), color=c_ref, lw=1.4,
                label=f"memoryless {ref['model'].terrain.name}, same load: linearisation "
                      "(reference)")
    ax.plot(ref["outputs"][k]["peaks_hz"], ref["outputs"][k]["peaks_db"], "v", color=c_ref,
            ms=6, mec="k")
    ax.semilogx(e["f_hz"], _gain_db(o["H"]), "o-", color=c, lw=1.0, ms=4,
                label=f"{where}: simulated sine dwell ({dw['amplitude_m'] * 1e3:g} mm, "
                      f"{dw['duration_s']:g} s per frequency)")
    ax.plot(o["peaks_hz"], o["peaks_db"], "v", color=c, ms=7, mec="k")


def _draw_reference(ax, P: dict) -> None:
    """The paper's rigid-road resonances and wheel-hop peaks on the gain axes."""
    for k, fp in enumerate((P["body_resonance_hz"], P["wheel_hop_hz"])):
        ax.axvline(fp, color="k", lw=0.8, ls=(0, (1, 3)),
                   label=None if k else f"paper: rigid-road resonances (~{P['body_resonance_hz']:g}"
                                        f" and ~{P['wheel_hop_hz']:g} Hz)")
    ax.plot([P["wheel_hop_hz"]], [P["wheel_hop_peak_db_rigid"]], "kx", ms=9, mew=2,
            label=f"paper: rigid-road wheel hop (~{P['wheel_hop_hz']:g} Hz, "
                  f"~{P['wheel_hop_peak_db_rigid']:g} dB)")
    ax.axhline(P["wheel_hop_peak_db_soft"], color="0.4", lw=0.8, ls="--",
               label=f"paper: soft-soil wheel-hop peak (~{P['wheel_hop_peak_db_soft']:g} dB)")
