"""The exact tire-soil contact: the algebraic loop between tire force W and sinkage z_0.

With q = q_s + z_r - z_u the tire compression against the undisturbed surface,

    W = k_t max(0, q - z_0),   z_0 = f(W)   (docs/model.md section 2).

Writing f's inverse W = C z^m, the sinkage is the unique root in (0, q) of

    r(z) = C z^m + k_t z - k_t q,

which is increasing (r(0) = -k_t q < 0 < r(q) = C q^m). We solve it with a
bracketed (safeguarded) Halley iteration to a dtype-aware tolerance, and
differentiate it implicitly: dz = -(dr/dtheta) / r'(z), exact at the root and
finite everywhere (r' >= k_t > 0). q <= 0 is lift-off: W = 0, z_0 = 0, with
zero gradient (double-where, so the untaken branch never sees q <= 0).
"""

from __future__ import annotations

from functools import partial
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero
from jaxtyping import Array

from .._params import Tire
from .._soil import Soil, wheel_coefficient
from .._validate import JaxsusError
from . import native as _native
from ._base import AbstractSoilContact

MAX_ITERS = 60  # bisection fallback halves the bracket: 60 covers float64


def _tiny(x):
    return jnp.finfo(jnp.result_type(x)).tiny


def _halley_root(q, k_t, C, m, z_guess):
    """Root of r(z) = C z^m + k_t z - k_t q on (0, q), for q > 0 (elementwise).

    Safeguarded Halley iteration (cubic convergence; every derivative of r
    comes from the one power z^m). Returns `(z, dz/dq, d2z/dq2)`; the slopes are
    taken at the last iterate (a predictor for the next solve, not used for
    gradients).
    """
    eps = jnp.finfo(jnp.result_type(q)).eps
    tol = 8.0 * eps * q
    tiny = _tiny(q)

    def update(carry):
        z, lo, hi, err, _, _, it = carry
        active = ~(err <= tol)  # converged entries stay put; NaN counts as not converged
        zs = jnp.maximum(z, tiny)
        # exp(m log z), not z**m: XLA's pow costs more than its exp and log together
        # (forward 1.2x faster in float64, 1.4x in float32 here), and z > 0 here.
        Czm = C * jnp.exp(m * jnp.log(zs))
        r = Czm + k_t * (z - q)
        t = m * Czm / zs
        r1 = t + k_t  # dr/dz >= k_t > 0
        # (d2r/dz2) / (2 dr/dz), without z^2 (it underflows for tiny z)
        a2 = (m - 1.0) * (t / r1) / (2.0 * zs)
        a3 = (m - 2.0) * a2 / (3.0 * zs)  # (d3r/dz3) / (6 dr/dz)
        lo = jnp.where(r < 0, z, lo)
        hi = jnp.where(r >= 0, z, hi)
        newton = -r / r1
        d = 1.0 + a2 * newton
        # Far from the root (or at a tiny z, where r'' is huge) Halley's correction is
        # unreliable: plain Newton there.
        halley = (d > 0.5) & (d < 2.0)
        dz = jnp.where(halley, newton / jnp.where(halley, d, 1.0), newton)
        z_new = z + dz
        inside = (z_new >= lo) & (z_new <= hi)
        # Leave the bracket -> bisect; guarantees convergence for any n.
        z_new = jnp.where(inside, z_new, 0.5 * (lo + hi))
        # Error left after this step: a bound on the leading term of the method's
        # error, (a2^2 + |a3|) dz^3 (Halley; not |a2^2 - a3|, which can vanish far
        # from the root) or |a2| dz^2 (Newton), or the bracket after a bisection. A
        # step larger than z/4 is outside that local model: it counts in full.
        adz = jnp.abs(dz)
        err_new = jnp.where(halley, (a2 * a2 + jnp.abs(a3)) * adz, jnp.abs(a2)) * adz * adz
        err_new = jnp.where(adz > 0.25 * zs, jnp.maximum(err_new, adz), err_new)
        err_new = jnp.where(inside, err_new, hi - lo)
        dzdq = k_t / r1
        return (jnp.where(active, z_new, z), lo, hi, jnp.where(active, err_new, 0.0),
                dzdq, -2.0 * a2 * dzdq * dzdq, it + 1)

    z0 = jnp.clip(z_guess, 0.0, q)
    z0 = jnp.where((z0 > 0) & (z0 < q), z0, q)  # from the right: monotone for n >= 0.5
    inf = jnp.full_like(q, jnp.inf)
    zero = jnp.zeros_like(q)
    carry = (z0, zero, q, inf, jnp.ones_like(q), zero, 0)
    # From a second-order predicted warm start one Halley step is at machine
    # precision: take it unrolled, then let a loop finish any straggler.
    carry = update(carry)
    carry = jax.lax.while_loop(
        lambda c: jnp.any(~(c[3] <= tol)) & (c[6] < MAX_ITERS), update, carry)
    return carry[0], carry[4], carry[5]


SOLVERS = ("auto", "jax")


def _predict(guess, q):
    """The warm start at compression q from a `Predictor`-like `(z0, q0, dz/dq, d2z/dq2)`."""
    z0, q0, s1, s2 = guess
    dq = q - q0
    return z0 + dq * (s1 + 0.5 * s2 * dq)


def _jax_solve(q, k_t, C, m, guess):
    """`(W, z_0, (dz_0/dq, d2z_0/dq2))` by `_halley_root`; q <= 0 is lift-off (all 0)."""
    pos = q > 0
    q_safe = jnp.where(pos, q, 1.0)  # the untaken branch never sees q <= 0
    z_guess = _predict(guess, q)
    z, dzdq, d2zdq2 = _halley_root(q_safe, k_t, C, m, jnp.where(pos, z_guess, q_safe))
    return (jnp.where(pos, k_t * (q_safe - z), 0.0), jnp.where(pos, z, 0.0),
            (jnp.where(pos, dzdq, 0.0), jnp.where(pos, d2zdq2, 0.0)))


def _native_solve(q, k_t, C, m, guess):
    W, z, dzdq, d2zdq2 = _native.solve(q, k_t, C, m, *guess)
    # The kernel already zeroes lift-off; the select ties W and z to q's type, which
    # older JAX (0.6) does not give a custom call's outputs inside shard_map (its
    # varying-axes check then rejects the JVP rule's tangents).
    pos = q > 0
    return jnp.where(pos, W, 0.0), jnp.where(pos, z, 0.0), (dzdq, d2zdq2)


@partial(jax.custom_jvp, nondiff_argnums=(5,))
def _contact_solve(q, k_t, C, m, guess, solver="auto"):
    """`(W, z_0, (dz_0/dq, d2z_0/dq2))` for any q; q <= 0 is lift-off (all 0).

    `guess`: `(z0, q0, dz/dq, d2z/dq2)`, the warm start's Taylor predictor (not
    differentiated). `solver` "auto": on CPU the native kernel (`native/`, the
    same iteration, lift-off and predictor included), where it is built; "jax":
    `_halley_root` everywhere.
    """
    # The kernel is consulted (loaded) only where the default backend is the CPU.
    if (solver == "auto" and jnp.dtype(jnp.result_type(q)).name in _native.TARGETS
            and jax.default_backend() == "cpu" and _native.available()):
        # Lowered per platform: CPU runs the kernel, any other backend the JAX solver.
        return jax.lax.platform_dependent(q, k_t, C, m, guess, cpu=_native_solve,
                                          default=_jax_solve)
    return _jax_solve(q, k_t, C, m, guess)


def _contact_solve_jvp(solver, primals, tangents):
    # Implicit derivative of the root of r = C z^m + k_t (z - q): dz = -dr / r'(z).
    # symbolic_zeros: a simulation differentiated only in controller gains carries
    # no soil or tire tangents, so their terms (a log among them) are skipped.
    q, k_t, C, m, guess = primals
    dq, dk_t, dC, dm, _ = tangents
    W, z, dzdq = _contact_solve(q, k_t, C, m, guess, solver)
    pos = q > 0
    zs = jnp.maximum(z, _tiny(z))
    # At the root C z^m = W, so r' = C m z^(m-1) + k_t needs no power (the costly op).
    # Lift-off is folded into the gain: zero there, so the tangents need no mask.
    inv_slope = jnp.where(pos, 1.0 / (m * W / zs + k_t), 0.0)
    on = pos.astype(W.dtype)
    nonzero = lambda t: not isinstance(t, SymbolicZero)
    dz = jnp.zeros_like(z)
    dW = jnp.zeros_like(W)
    if nonzero(dq):
        g = k_t * inv_slope
        dz = dz + g * dq
        dW = dW + (k_t * (on - g)) * dq
    if nonzero(dk_t):
        gap = jnp.where(pos, q - z, 0.0)  # = W / k_t
        dz = dz + (gap * inv_slope) * dk_t
        dW = dW + (gap * (1.0 - k_t * inv_slope)) * dk_t
    if nonzero(dC):
        g = -(W / C) * inv_slope
        dz = dz + g * dC
        dW = dW - (k_t * g) * dC
    if nonzero(dm):
        g = -W * jnp.log(zs) * inv_slope
        dz = dz + g * dm
        dW = dW - (k_t * g) * dm
    return (W, z, dzdq), (dW, dz, jax.tree.map(jnp.zeros_like, dzdq))


_contact_solve.defjvp(_contact_solve_jvp, symbolic_zeros=True)


def soft_contact(q, tire: Tire, soil: Soil, z_guess=None, *, with_slope: bool = False,
                 solver: str = "auto"):
    """Exact tire force and sinkage on soft soil.

    **Arguments:** `q` tire compression against the undisturbed surface, m;
    `z_guess` optional warm start for the sinkage, m (any value is safe; it
    changes the iteration count, not the answer); `with_slope` also return
    `(dz_0/dq, d2z_0/dq2)` (1 and 1/m, not differentiated), the predictor the
    step uses; `solver` "auto" (the native kernel on CPU where it is built, else
    the JAX solver) or "jax" (always the JAX solver); both agree to a few ulp.

    **Returns:** `(W, z_0)`: tire force, N (>= 0) and sinkage, m (>= 0)
    (and the slopes when `with_slope`).
    """
    q = jnp.asarray(q)
    C, m = wheel_coefficient(soil, tire.width, tire.diameter)
    guess = q if z_guess is None else jax.lax.stop_gradient(jnp.asarray(z_guess))
    zero = jnp.zeros((), q.dtype)
    return _soft_contact(q, tire, C, m, (guess, jax.lax.stop_gradient(q), zero, zero),
                         with_slope, solver)


def _soft_contact(q, tire: Tire, C, m, predictor, with_slope, solver):
    if solver not in SOLVERS:
        raise JaxsusError(f"solver must be one of {SOLVERS}, got {solver!r}")
    W, z0, dzdq = _contact_solve(q, tire.k_t, C, m, predictor, solver)
    if with_slope:
        return W, z0, jax.lax.stop_gradient(dzdq)
    return W, z0


class Predictor(NamedTuple):
    """Where the last period-start root was found, for a second-order Taylor warm start."""

    z0: Array  # sinkage there, m
    q0: Array  # tire compression there, m
    dzdq: Array  # dz0/dq there, 1
    d2zdq2: Array  # d2z0/dq2 there, 1/m


class ExactContact(AbstractSoilContact):
    """The algebraic loop solved to machine precision at every evaluation (the default).

    Carry: a `Predictor` from the last period-start root. The stages of a period
    predict from that period's start; the answer never depends on the guess,
    only the iteration count does.

    **Field:** `solver`: "auto" (default: on CPU the native kernel of
    `contacts/native/`, where it could be built, else the JAX solver) or "jax"
    (the pure-JAX solver everywhere). The two run the same iteration and agree
    to a few ulp (docs/performance.md).
    """

    name: ClassVar[str] = "exact"
    solver: str = "auto"

    def __check_init__(self):
        if self.solver not in SOLVERS:
            raise JaxsusError(f"ExactContact solver must be one of {SOLVERS}, "
                              f"got {self.solver!r}")

    def check(self, vehicle, terrain):
        pass  # solved to machine precision: no regime to warn about

    def init(self, vehicle, terrain, z_static, q_static):
        zero = jnp.zeros_like(z_static)
        return Predictor(z0=z_static, q0=q_static, dzdq=zero, d2zdq2=zero)

    def _solve(self, vehicle, terrain, q, predictor: Predictor, with_slope):
        C, m = wheel_coefficient(terrain, vehicle.tire.width, vehicle.tire.diameter)
        # The predictor goes to the solve whole (the native kernel evaluates it per lane).
        return _soft_contact(jnp.asarray(q), vehicle.tire, C, m,
                             jax.lax.stop_gradient(tuple(predictor)), with_slope, self.solver)

    def start(self, vehicle, terrain, q, carry: Predictor):
        W, z0, (dzdq, d2zdq2) = self._solve(vehicle, terrain, q, carry, True)
        stage = Predictor(z0=z0, q0=q, dzdq=dzdq, d2zdq2=d2zdq2)
        # Only a warm start from here on (the answer does not depend on it): carrying
        # no tangent for it keeps it out of the gradient's work.
        sg = jax.lax.stop_gradient
        return W, z0, stage, Predictor(z0=sg(z0), q0=sg(q), dzdq=dzdq, d2zdq2=d2zdq2)

    def stage(self, vehicle, terrain, q, stage: Predictor):
        return self._solve(vehicle, terrain, q, stage, False)[0]
