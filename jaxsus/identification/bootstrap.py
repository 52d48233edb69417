"""Percentile bootstrap intervals for n, k_c and k_phi, with resampling within each plate.

Readings are resampled with replacement within each plate (each plate keeps its number
of readings, so the plate layout, and with it the vmapped kernel, is the same for every
resample), the estimator is re-run on every resample at once (vmapped), and the
(1 - level)/2 and (1 + level)/2 quantiles of the replicates are the interval.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from .._validate import JaxsusError
from ._common import (check_level, check_max_iter, check_method, check_residual, check_test,
                      plate_layout)
from .log_linear import _log_core
from .nonlinear import NLS_STATUSES, _nls_core, fit_nls
from .plate_test import PlateTest
from .result import Identification


def _bootstrap_indices(test: PlateTest, n_boot: int, rng: np.random.Generator):
    """(B, N) reading indices: each plate's readings resampled with replacement within
    the plate (the plate keeps its count), columns grouped plate by plate."""
    cols = []
    for j in range(test.n_plates):
        members = np.flatnonzero(test.plate_index == j)
        cols.append(members[rng.integers(0, len(members), size=(n_boot, len(members)))])
    return np.concatenate(cols, axis=1)


def bootstrap_ci(test: PlateTest, method: str = "wls", *, n_boot: int = 1000, seed: int = 0,
                 level: float = 0.95, residual: str = "absolute", max_iter: int = 200,
                 _point: Identification | None = None) -> tuple[dict, np.ndarray]:
    """Percentile bootstrap intervals for n, k_c and k_phi (SI units).

    Readings are resampled with replacement within each plate (each plate keeps its
    number of readings), the estimator is re-run on every resample, and the
    (1 - level)/2 and (1 + level)/2 quantiles of the replicates are the interval.
    A resample whose fit fails is left out of the quantiles and counted in `n_failed`:
    a non-finite estimate (a plate drawn with a single distinct sinkage), or for NLS
    any fit whose status is not "converged" (`failures` counts the failed
    resamples by reason). NLS
    starts every resample from the point estimate's n (`_point`, else `fit_nls`).

    Returns `(ci, samples)` with `samples` of shape (n_boot, 3) (NaN rows failed).
    """
    test = check_test(test)
    check_method(method)
    level = check_level(level)
    relative = check_residual(residual)
    max_iter = check_max_iter(max_iter)
    if not (isinstance(n_boot, (int, np.integer)) and not isinstance(n_boot, bool)
            and n_boot >= 2):
        raise JaxsusError(f"bootstrap size must be an integer in [2, inf), got {n_boot!r}")
    rng = np.random.default_rng(seed)
    idx = _bootstrap_indices(test, int(n_boot), rng)
    b, z, s = test.radius[idx], test.sinkage[idx], test.pressure[idx]
    radii, _ = plate_layout(test)
    pidx = test.plate_index[idx[0]]  # same plate layout in every row
    onehot = (pidx[None, :] == np.arange(len(radii))[:, None]).astype(np.float64)
    if method in ("wls", "ols"):
        w = s ** 2 if method == "wls" else np.ones_like(s)
        f = jax.vmap(_log_core, in_axes=(None, None, 0, 0, 0))
        n, k_c, k_phi, _, _ = f(jnp.asarray(radii), jnp.asarray(onehot), jnp.log(z),
                                jnp.log(s), jnp.asarray(w))
        samples = np.stack([np.asarray(n), np.asarray(k_c), np.asarray(k_phi)], axis=1)
        ok = np.all(np.isfinite(samples), axis=1)
        failures = {"non_finite": int((~ok).sum())} if not ok.all() else {}
    else:
        point = _point if _point is not None else fit_nls(test, residual=residual,
                                                           max_iter=max_iter)
        n0 = float(np.clip(point.n, 0.05, 2.95))
        f = jax.vmap(partial(_nls_core, relative=relative), in_axes=(None, 0, 0, 0, None, None))
        th, status, _, _ = f(n0, jnp.asarray(b), jnp.asarray(z), jnp.asarray(s),
                             jnp.ones(test.n_readings, dtype=bool), max_iter)
        samples = np.asarray(th)
        status = np.asarray(status)
        finite = np.all(np.isfinite(samples), axis=1)
        converged = status == NLS_STATUSES.index("converged")
        ok = converged & finite
        failures = {name: int(np.sum(status == k)) for k, name in enumerate(NLS_STATUSES)
                    if name != "converged" and np.any(status == k)}
        if np.any(converged & ~finite):
            failures["non_finite"] = int(np.sum(converged & ~finite))
    samples = np.where(ok[:, None], samples, np.nan)
    if ok.sum() < 2:
        why = ", ".join(f"{k} {v}" for k, v in failures.items())
        raise JaxsusError(
            f"bootstrap failed: only {int(ok.sum())} of {n_boot} resamples gave a finite, "
            f"converged fit (failed: {why}); each plate needs more readings at distinct "
            "sinkages" + (", or raise max_iter" if "max_iter" in failures else "")
        )
    q = [(1 - level) / 2, (1 + level) / 2]
    good = samples[ok]
    ci = {"level": level, "n_boot": int(n_boot), "seed": seed, "n_failed": int((~ok).sum()),
          "failures": failures,
          "resampling": "readings resampled with replacement within each plate; percentile"}
    for k, col in zip(("n", "k_c", "k_phi"), good.T):
        lo, hi = np.quantile(col, q)
        ci[k] = (float(lo), float(hi))
    return ci, samples
