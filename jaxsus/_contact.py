"""Tire-soil contact: the algebraic loop between tire force W and sinkage z_0.

With q = q_s + z_r - z_u the tire compression against the undisturbed surface,

    W = k_t max(0, q - z_0),   z_0 = f(W)   (MODEL.md section 2).

Writing f's inverse W = C z^m, the sinkage is the unique root in (0, q) of

    r(z) = C z^m + k_t z - k_t q,

which is increasing (r(0) = -k_t q < 0 < r(q) = C q^m). We solve it with a
bracketed (safeguarded) Newton iteration to a dtype-aware tolerance, and
differentiate it implicitly: dz = -(dr/dtheta) / r'(z), exact at the root and
finite everywhere (r' >= k_t > 0). q <= 0 is lift-off: W = 0, z_0 = 0, with
zero gradient (double-where, so the untaken branch never sees q <= 0).
"""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._params import Tire, Vehicle
from ._soil import Rigid, Soil, sinkage, soil_stiffness, wheel_coefficient

MAX_NEWTON_ITERS = 60  # bisection fallback halves the bracket: 60 covers float64


def _tiny(x):
    return jnp.finfo(jnp.result_type(x)).tiny


def _newton_root(q, k_t, C, m, z_guess):
    """Root of C z^m + k_t z - k_t q on (0, q), for q > 0 (elementwise-scalar)."""
    eps = jnp.finfo(jnp.result_type(q)).eps
    tol = 8.0 * eps * q
    tiny = _tiny(q)

    def r_and_slope(z):
        zs = jnp.maximum(z, tiny)
        zm = zs**m
        return C * zm + k_t * (z - q), C * m * zm / zs + k_t

    def cond(carry):
        _, _, _, dz, it = carry
        return jnp.any(jnp.abs(dz) > tol) & (it < MAX_NEWTON_ITERS)

    def body(carry):
        z, lo, hi, dz, it = carry
        active = jnp.abs(dz) > tol  # converged entries of an array call stay put
        r, slope = r_and_slope(z)
        lo = jnp.where(r < 0, z, lo)
        hi = jnp.where(r >= 0, z, hi)
        z_new = z - r / slope
        # Leave the bracket -> bisect; guarantees convergence for any n.
        z_new = jnp.where((z_new >= lo) & (z_new <= hi), z_new, 0.5 * (lo + hi))
        z_new = jnp.where(active, z_new, z)
        return z_new, lo, hi, jnp.where(active, z_new - z, 0.0), it + 1

    z0 = jnp.clip(z_guess, 0.0, q)
    z0 = jnp.where((z0 > 0) & (z0 < q), z0, q)  # from the right: monotone for n >= 0.5
    init = (z0, jnp.zeros_like(q), q, jnp.full_like(q, jnp.inf), 0)
    z, *_ = jax.lax.while_loop(cond, body, init)
    return z


@jax.custom_jvp
def _sinkage_root(q, k_t, C, m, z_guess):
    return _newton_root(q, k_t, C, m, z_guess)


@_sinkage_root.defjvp
def _sinkage_root_jvp(primals, tangents):
    q, k_t, C, m, z_guess = primals
    dq, dk_t, dC, dm, _ = tangents
    z = _sinkage_root(q, k_t, C, m, z_guess)
    zs = jnp.maximum(z, _tiny(z))
    zm = zs**m
    slope = C * m * zm / zs + k_t
    dr = -k_t * dq + (z - q) * dk_t + zm * dC + C * zm * jnp.log(zs) * dm
    return z, -dr / slope


def soft_contact(q, tire: Tire, soil: Soil, z_guess=None):
    """Exact tire force and sinkage on soft soil.

    **Arguments:** `q` tire compression against the undisturbed surface, m;
    `z_guess` optional warm start for the sinkage, m (any value is safe).

    **Returns:** `(W, z_0)`: tire force, N (>= 0) and sinkage, m (>= 0).
    """
    q = jnp.asarray(q)
    C, m = wheel_coefficient(soil, tire.width, tire.diameter)
    pos = q > 0
    q_safe = jnp.where(pos, q, 1.0)
    guess = q_safe if z_guess is None else jnp.where(pos, z_guess, q_safe)
    z = _sinkage_root(q_safe, tire.k_t, C, m, guess)
    z0 = jnp.where(pos, z, 0.0)
    W = jnp.where(pos, tire.k_t * (q_safe - z), 0.0)
    return W, z0


def rigid_contact(q, tire: Tire):
    """Tire force on a rigid road, W = k_t max(0, q), N; sinkage 0."""
    q = jnp.asarray(q)
    return tire.k_t * jnp.maximum(q, 0.0), jnp.zeros_like(q)


def contact(q, tire: Tire, terrain, z_guess=None):
    """`(W, z_0)` for either terrain (`Rigid()` or a `Soil`)."""
    if isinstance(terrain, Rigid):
        return rigid_contact(q, tire)
    return soft_contact(q, tire, terrain, z_guess)


def unit_delay_contact(q, tire: Tire, terrain, z0_prev):
    """The paper's ECU shortcut: W from the previous step's sinkage, then z_0 = f(W).

    A fixed-point iteration with slope -k_t / k_soil: it diverges (period-2
    oscillation) when the soil is softer than the tire. Returns `(W, z_0_new)`.
    """
    if isinstance(terrain, Rigid):
        return rigid_contact(q, tire)
    W = tire.k_t * jnp.maximum(q - z0_prev, 0.0)
    return W, sinkage(terrain, W, tire.width, tire.diameter)


def static_sinkage(vehicle: Vehicle, terrain) -> Float[Array, ""]:
    """Sinkage at rest, f(W_s), m (0 on a rigid road)."""
    if isinstance(terrain, Rigid):
        return jnp.zeros(())
    t = vehicle.tire
    return sinkage(terrain, vehicle.static_load, t.width, t.diameter)


def static_soil_stiffness(vehicle: Vehicle, soil: Soil) -> Float[Array, ""]:
    """k_soil = dW/dz_0 at the static load, N/m (MODEL.md section 2)."""
    t = vehicle.tire
    return soil_stiffness(soil, vehicle.static_load, t.width, t.diameter)


def warn_if_unit_delay_diverges(vehicle: Vehicle, terrain) -> bool:
    """Warn (and return True) when the unit-delay loop diverges: k_t > k_soil."""
    if isinstance(terrain, Rigid):
        return False
    try:
        k_soil = float(static_soil_stiffness(vehicle, terrain))
        k_t = float(vehicle.tire.k_t)
    except (TypeError, jax.errors.ConcretizationTypeError):
        return False
    if k_t > k_soil:
        warnings.warn(
            f"contact='unit_delay' diverges on this soil: the tire (k_t = {k_t / 1e3:.0f} kN/m) "
            f"is stiffer than the soil under the static load (k_soil = {k_soil / 1e3:.0f} kN/m), "
            "so the delayed sinkage oscillates with period 2. Use contact='exact'.",
            RuntimeWarning,
            stacklevel=3,
        )
        return True
    return False
