"""The nonlinear least-squares estimator (NLS): sigma = (k_c/b + k_phi) z^n fitted to all
plates at once, with no log transform, over physical soils only.

Objective: sum_i (model_i - sigma_i)^2 (``residual="absolute"``, the maximum-likelihood
fit for additive Gaussian pressure noise) or sum_i ((model_i - sigma_i)/sigma_i)^2
(``residual="relative"``), subject to the ranges a `Soil` accepts: 0 < n < 3,
k_c >= 0, k_phi >= 0.

Solver (Levenberg-Marquardt in JAX, on one variable):

- The model is linear in (k_c, k_phi). For a given n they are the nonnegative least-squares
  solution of a two-column problem, solved in closed form (variable projection): a
  Gram-Schmidt QR of the two columns, and when that solution has a negative entry, the
  better of the two one-column fits on the faces k_c = 0 and k_phi = 0.
- n = 3 sigmoid(u), and Levenberg-Marquardt runs on u alone: jacobian of the projected
  residual by forward-mode autodiff (through the linear solve), Marquardt scaling,
  steps of at most 2 in u, a step accepted when the cost does not rise. |u| is capped
  so that n stays strictly inside (0, 3) in floating point.

So every iterate is a physical soil, and the start's k_c, k_phi play no part. The former
three-parameter loop on raw (n, k_c, k_phi) did not have that: from a bad start (n near
3, huge k_c) n ran off to ~4e9, z^n underflowed, the jacobian vanished, and the zero
gradient passed its convergence test, as did an exploded damping parameter.

Outcome codes (`NLS_STATUSES`, `info["status"]`; `converged` means "converged"):

- "converged": an accepted, nearly Gauss-Newton step (damping <= 1) below `xtol` in u,
  or the residual orthogonal to the jacobian (cosine <= `gtol`), or the data fitted to
  round-off; with a jacobian that has not vanished and n off the edges of (0, 3).
- "max_iter": the iteration limit came first.
- "damping_exploded": no step lowered the cost even with the damping at 1e16.
- "n_at_bound": n ran to the edge of (0, 3): the data want n <= 0 or n >= 3.
- "jacobian_vanished": the residual does not depend on n (relative to the data), so a
  stationary point says nothing.

A fit that ends with k_c = 0 or k_phi = 0 is a converged constrained minimum; those
parameters are listed in `info["at_bound"]` (a negative unconstrained estimate, which
WLS or OLS would return, says the data cannot resolve that modulus).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from .._validate import JaxsusError
from ._common import check_max_iter, check_residual, check_test
from .log_linear import fit_ols, fit_wls
from .plate_test import PlateTest
from .result import Identification, _result

#: `info["status"]` of `fit_nls` (index = the solver's integer code).
NLS_STATUSES = ("converged", "max_iter", "damping_exploded", "n_at_bound", "jacobian_vanished")
_MESSAGES = {
    "converged": "converged",
    "max_iter": "iteration limit reached before convergence",
    "damping_exploded": "no step lowers the cost even with the damping at 1e16",
    "n_at_bound": "n ran to the edge of (0, 3): the data do not follow a Bekker law "
                  "with 0 < n < 3",
    "jacobian_vanished": "the residual does not depend on n (vanishing jacobian), so the "
                         "stationary point is meaningless",
}
_CONVERGED, _MAX_ITER, _DAMPING, _N_AT_BOUND, _JAC_VANISHED = range(5)
_DAMPING_MAX = 1e16
_DU_MAX = 2.0  # largest step in u = logit(n / 3)


def _u_max(dtype) -> float:
    """Cap on |u|: 3 sigmoid(u) stays strictly inside (0, 3) in this dtype (28.8 in float64)."""
    return float(-0.8 * np.log(np.finfo(dtype).eps))


def _moduli(n, b, z, s, m, scale):
    """(k_c, k_phi, residual) at exponent n: the nonnegative least-squares moduli.

    Columns a1 = z^n/b, a2 = z^n, data s, all divided by `scale` and masked by m.
    """
    a2 = m * z ** n / scale
    a1 = a2 / b
    y = m * s / scale
    # Modified Gram-Schmidt with the right-hand side carried along: as stable as
    # Householder for two columns, and cheap inside vmap.
    r11 = jnp.sqrt(a1 @ a1)
    q1 = a1 / r11
    r12 = q1 @ a2
    v = a2 - r12 * q1
    r22 = jnp.sqrt(v @ v)
    c1 = q1 @ y
    c2 = (v / r22) @ (y - c1 * q1)
    k_phi = c2 / r22
    k_c = (c1 - r12 * k_phi) / r11
    # Outside the nonnegative quadrant the constrained minimum of this convex problem lies
    # on a face: the better one-column fit. (Data are > 0, so not both moduli come out 0.)
    kc_face = jnp.maximum((a1 @ y) / (a1 @ a1), 0.0)
    kp_face = jnp.maximum((a2 @ y) / (a2 @ a2), 0.0)
    r_in = a1 * k_c + a2 * k_phi - y
    r_c = a1 * kc_face - y
    r_p = a2 * kp_face - y
    inside = (k_c >= 0) & (k_phi >= 0)  # False for NaN too: a degenerate solve takes a face
    c_face = (r_c @ r_c) < (r_p @ r_p)
    k_c = jnp.where(inside, k_c, jnp.where(c_face, kc_face, 0.0))
    k_phi = jnp.where(inside, k_phi, jnp.where(c_face, 0.0, kp_face))
    r = jnp.where(inside, r_in, jnp.where(c_face, r_c, r_p))
    return k_c, k_phi, r


@partial(jax.jit, static_argnames=("relative", "xtol", "gtol"))
def _nls_core(n0, b, z, s, mask, max_iter, *, relative: bool, xtol: float = 1e-10,
              gtol: float = 1e-10):
    """Projected Levenberg-Marquardt on u, n = 3 sigmoid(u); (k_c, k_phi) solved at each n.

    `n0` in (0, 3) is the start; `mask` marks real readings (padding is ignored).
    Returns (theta = (n, k_c, k_phi) in SI, status code, iterations, cost) with
    cost = 0.5 sum r_i^2 in scaled units.
    """
    dtype = z.dtype
    tiny = jnp.finfo(dtype).tiny
    u_max = _u_max(dtype)
    # tolerances no finer than the dtype resolves (they matter for float32 only)
    eps = float(jnp.finfo(dtype).eps)
    xtol, gtol, rtol_fit, f_slack = (max(xtol, 100 * eps), max(gtol, 100 * eps),
                                     max(1e-13, 100 * eps), max(1e-13, 10 * eps))
    m = mask.astype(dtype)
    zs = jnp.where(mask, z, 1.0)
    ss = jnp.where(mask, s, 1.0)
    bs = jnp.where(mask, b, 1.0)
    if relative:
        scale = ss
    else:  # a pressure scale only for conditioning; it does not move the minimum
        scale = jnp.sqrt(jnp.sum(m * ss ** 2) / jnp.sum(m))
    y_norm = jnp.sqrt(jnp.sum((m * ss / scale) ** 2))

    def n_of(u):
        return 3.0 * jax.nn.sigmoid(u)

    def res(u):
        return _moduli(n_of(u), bs, zs, ss, m, scale)[2]

    def cost(u):
        r = res(u)
        return 0.5 * (r @ r)

    def body(st):
        u, lam, f, it, conv, _ = st
        r, J = jax.jvp(res, (u,), (jnp.ones_like(u),))
        H = J @ J
        g = J @ r
        # Marquardt scaling in one variable: (H + lam diag H) du = -g. |du| <= 2 is a trust
        # region: where the sigmoid saturates, J is small and a Gauss-Newton step would jump
        # across the whole of (0, 3).
        du = jnp.clip(-g / (H * (1.0 + lam) + tiny), -_DU_MAX, _DU_MAX)
        u_new = jnp.clip(u + du, -u_max, u_max)
        f_new = cost(u_new)
        # accept no-worse steps; a rise at round-off level (a few ulps of f) counts as
        # no worse, so the last Gauss-Newton steps near the minimum are taken
        ok = jnp.isfinite(f_new) & (f_new <= f * (1.0 + f_slack))
        # the step actually taken (after the cap), so a capped u does not pass as converged
        # on a small step: the n_at_bound check after the loop catches it
        small_x = ok & (jnp.abs(u_new - u) <= xtol * (jnp.abs(u) + xtol)) & (lam <= 1.0)
        gcos = jnp.abs(g) / (jnp.sqrt(H) * jnp.sqrt(2.0 * f) + tiny)
        exact = jnp.sqrt(2.0 * f) <= rtol_fit * y_norm
        conv = small_x | (gcos <= gtol) | exact
        u = jnp.where(ok, u_new, u)
        f = jnp.where(ok, f_new, f)
        lam = jnp.where(ok, jnp.maximum(lam * 0.3, 1e-12), lam * 10.0)
        stop = conv | (lam > _DAMPING_MAX) | (it + 1 >= max_iter)
        return u, lam, f, it + 1, conv, stop

    n0 = jnp.asarray(n0, dtype)
    u0 = jnp.clip(jnp.log(n0) - jnp.log(3.0 - n0), -u_max, u_max)
    st0 = (u0, jnp.asarray(1e-3, dtype), cost(u0), jnp.asarray(0), jnp.asarray(False),
           jnp.asarray(False))
    u, lam, f, it, conv, _ = jax.lax.while_loop(lambda st: ~st[5], body, st0)

    # Classify the end point: a stationarity test is only evidence of a minimum where the
    # jacobian in n is alive and n is not pinned at an edge of (0, 3).
    n = n_of(u)
    k_c, k_phi, _ = _moduli(n, bs, zs, ss, m, scale)
    _, J_u = jax.jvp(res, (u,), (jnp.ones_like(u),))
    J_n = jnp.sqrt(J_u @ J_u) / (n * (3.0 - n) / 3.0)  # dn/du = n (3 - n) / 3
    at_edge = jnp.abs(u) >= u_max * (1.0 - 1e-12)
    dead = ~(J_n > 1e-10 * y_norm)  # NaN counts as dead
    status = jnp.where(
        at_edge, _N_AT_BOUND,
        jnp.where(dead, _JAC_VANISHED,
                  jnp.where(conv, _CONVERGED,
                            jnp.where(lam > _DAMPING_MAX, _DAMPING, _MAX_ITER))))
    return jnp.stack([n, k_c, k_phi]), status, it, f


def _check_x0(x0) -> float:
    """The start exponent n0 from x0 = n or (n, k_c, k_phi); k_c, k_phi are checked, unused."""
    try:
        x = np.asarray(x0, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise JaxsusError("x0 must be n or (n, k_c, k_phi): numbers in SI units") from None
    if x.shape not in ((1,), (3,)) or not np.all(np.isfinite(x)):
        raise JaxsusError(f"x0 must be n or 3 finite numbers (n, k_c, k_phi) in SI units, "
                          f"got {x0!r}")
    if not 0 < x[0] < 3:
        raise JaxsusError(f"x0: n must be in (0, 3), got {x[0]:g}")
    return float(x[0])


def _default_start(test: PlateTest) -> float:
    """n of the WLS estimate (OLS if that is not finite), kept off the edges of (0, 3)."""
    for f in (fit_wls, fit_ols):
        n = f(test).n
        if np.isfinite(n):
            return float(np.clip(n, 0.05, 2.95))
    return 1.0


def nls_info(status: int, iterations: int, k_c: float, k_phi: float) -> dict:
    """The solver part of `Identification.info` for one fit."""
    name = NLS_STATUSES[int(status)]
    return {"converged": name == "converged", "status": name, "message": _MESSAGES[name],
            "iterations": int(iterations),
            "at_bound": [k for k, v in (("k_c", k_c), ("k_phi", k_phi)) if v == 0.0]}


def fit_nls(test: PlateTest, *, x0=None, residual: str = "absolute",
            max_iter: int = 200) -> Identification:
    """Nonlinear least squares of sigma = (k_c/b + k_phi) z^n over all plates (no log
    transform), restricted to physical soils: 0 < n < 3, k_c >= 0, k_phi >= 0.

    **Arguments:**
    - `test`: a `PlateTest`.
    - `x0`: start n, or (n, k_c, k_phi) in SI units (only n is used: k_c and k_phi are
      solved for at every n); n must be in (0, 3). Default: n of the WLS estimate (OLS if
      that is not finite), clipped to [0.05, 2.95].
    - `residual`: "absolute" minimises sum (model - sigma)^2 (Pa^2); "relative" minimises
      sum ((model - sigma)/sigma)^2.
    - `max_iter`: Levenberg-Marquardt iteration limit.

    `info` reports `converged` (True only for status "converged"), `status` (one of
    `NLS_STATUSES`, see the module docstring), `message`, `iterations`, `at_bound`
    (moduli that ended on their bound 0), `residual` and `x0`. A non-converged fit still
    returns its last iterate (always a physical soil); do not use it as an estimate.
    """
    test = check_test(test)
    relative = check_residual(residual)
    max_iter = check_max_iter(max_iter)
    n0 = _default_start(test) if x0 is None else _check_x0(x0)
    th, status, it, _ = _nls_core(n0, jnp.asarray(test.radius), jnp.asarray(test.sinkage),
                                  jnp.asarray(test.pressure),
                                  jnp.ones(test.n_readings, dtype=bool), max_iter,
                                  relative=relative)
    n, k_c, k_phi = (float(v) for v in np.asarray(th))
    info = nls_info(status, it, k_c, k_phi)
    info.update(residual=residual,
                x0=[float(v) for v in np.ravel(x0)] if x0 is not None else [n0])
    return _result(test, "nls", n, k_c, k_phi, info=info)
