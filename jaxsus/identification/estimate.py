"""The estimators behind one call: `identify` (one plate test, optional bootstrap) and
`identify_many` (many tests at once, vmapped, for Monte Carlo studies)."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from .._validate import JaxsusError
from ._common import check_max_iter, check_method, check_residual, check_test
from .bootstrap import bootstrap_ci
from .log_linear import _log_core, fit_ols, fit_wls
from .nonlinear import NLS_STATUSES, _nls_core, fit_nls
from .plate_test import PlateTest
from .result import Identification

_FITS = {"wls": fit_wls, "ols": fit_ols, "nls": fit_nls}


def identify(test: PlateTest, method: str = "wls", *, bootstrap: int = 0, seed: int = 0,
             level: float = 0.95, **nls_options) -> Identification:
    """Identify n, k_c (N/m^(n+1)) and k_phi (N/m^(n+2)) from a plate test.

    **Arguments:**
    - `test`: a `PlateTest` (e.g. from `read_plate_test` or `synthetic_plate_test`).
    - `method`: "wls" (paper), "ols" or "nls".
    - `bootstrap`: number of bootstrap resamples (0: none); adds `ci` and `samples`.
    - `seed`: bootstrap seed (numpy Generator).
    - `level`: confidence level of the percentile intervals, in (0, 1).
    - `nls_options`: `residual`, `max_iter`, `x0` for method "nls".
    """
    check_method(method)
    if nls_options and method != "nls":
        raise JaxsusError(f"options {', '.join(nls_options)} apply only to method 'nls'")
    res = _FITS[method](test, **nls_options)
    if bootstrap:
        ci, samples = bootstrap_ci(test, method, n_boot=bootstrap, seed=seed, level=level,
                                   _point=res, **{k: v for k, v in nls_options.items()
                                                  if k in ("residual", "max_iter")})
        res = dataclasses.replace(res, ci=ci, samples=samples)
    return res


def identify_many(tests: Sequence[PlateTest], method: str = "wls", *,
                  residual: str = "absolute", max_iter: int = 200) -> dict:
    """Run one estimator on many plate tests at once (vmapped; for Monte Carlo studies).

    All tests must use the same set of plate radii; their numbers of readings may
    differ (they are padded and masked). Returns a dict of numpy arrays, shape (R,):
    `n`, `k_c` (N/m^(n+1)), `k_phi` (N/m^(n+2)), `failed` (True where the fit failed:
    a non-finite estimate, or for NLS a fit that did not converge; leave those out of
    any statistic) and, for "nls", `converged` and `status` (names from `NLS_STATUSES`).
    NLS starts each test from the n of its own WLS estimate.
    """
    check_method(method)
    relative = check_residual(residual)
    max_iter = check_max_iter(max_iter)
    tests = [check_test(t) for t in tests]
    if not tests:
        raise JaxsusError("identify_many needs at least one plate test")
    radii = tests[0].plate_radii
    for k, t in enumerate(tests):
        if t.n_plates != len(radii) or not np.array_equal(t.plate_radii, radii):
            raise JaxsusError(
                f"identify_many: test {k} has plate radii {t.plate_radii.tolist()} m, test 0 has "
                f"{radii.tolist()} m; all tests must use the same plates"
            )
    R, N = len(tests), max(t.n_readings for t in tests)
    b = np.ones((R, N))
    z = np.ones((R, N))
    s = np.ones((R, N))
    mask = np.zeros((R, N), dtype=bool)
    onehot = np.zeros((R, len(radii), N))
    for k, t in enumerate(tests):
        m = t.n_readings
        b[k, :m], z[k, :m], s[k, :m], mask[k, :m] = t.radius, t.sinkage, t.pressure, True
        onehot[k, t.plate_index, np.arange(m)] = 1.0
    f = jax.vmap(_log_core, in_axes=(None, 0, 0, 0, 0))
    jr = jnp.asarray(radii)
    w = mask * 1.0 if method == "ols" else mask * s ** 2
    n, k_c, k_phi, _, _ = f(jr, onehot, jnp.log(z), jnp.log(s), jnp.asarray(w))
    if method != "nls":
        out = {"n": np.asarray(n), "k_c": np.asarray(k_c), "k_phi": np.asarray(k_phi)}
        out["failed"] = ~np.all(np.isfinite(np.stack([out["n"], out["k_c"], out["k_phi"]])),
                                axis=0)
        return out
    # the start rule of fit_nls: the WLS n (else the OLS n, else 1), off the edges of (0, 3)
    n_ols = f(jr, onehot, jnp.log(z), jnp.log(s), jnp.asarray(mask * 1.0))[0]
    n0 = jnp.where(jnp.isfinite(n), n, jnp.where(jnp.isfinite(n_ols), n_ols, 1.0))
    n0 = jnp.clip(n0, 0.05, 2.95)
    g = jax.vmap(partial(_nls_core, relative=relative), in_axes=(0, 0, 0, 0, 0, None))
    th, status, _, _ = g(n0, jnp.asarray(b), jnp.asarray(z), jnp.asarray(s), jnp.asarray(mask),
                         max_iter)
    th, status = np.asarray(th), np.asarray(status)
    converged = status == NLS_STATUSES.index("converged")
    return {"n": th[:, 0], "k_c": th[:, 1], "k_phi": th[:, 2], "converged": converged,
            "status": np.asarray(NLS_STATUSES)[status],
            "failed": ~converged | ~np.all(np.isfinite(th), axis=1)}
