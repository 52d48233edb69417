"""Bekker soil identification from plate-sinkage (Bevameter) tests (paper section 2).

Model: sigma = (k_c/b + k_phi) z^n, b the plate radius (m), z the sinkage (m),
sigma the pressure (Pa); n dimensionless, k_c in N/m^(n+1), k_phi in N/m^(n+2).

Three estimators, all for any number P >= 2 of plates:

**WLS (the paper's method, its eqs. 1-11).** Per plate j, minimise
Q_j = sum_i W_i (ln sigma_i - K_j - n_j ln z_i)^2 with W_i = sigma_i^2 (the
measured pressure). dQ/dK = 0 and dQ/dn = 0 give

    n_j = (sum W * sum W ln(sigma) ln(z) - sum W ln(sigma) * sum W ln(z))
          / (sum W * sum W ln(z)^2 - (sum W ln(z))^2)
    K_j = (sum W ln(sigma) - n_j sum W ln(z)) / sum W

(computed in the algebraically equal centred form, which loses fewer digits).
Then n = mean_j n_j (arithmetic), the K_j are re-evaluated with that n,
K_j = (sum W ln sigma - n sum W ln z) / sum W, and k_c/b_j + k_phi = e^{K_j}
is solved: for two plates exactly,

    k_c   = b_1 b_2 (e^{K_1} - e^{K_2}) / (b_2 - b_1)
    k_phi = (b_2 e^{K_2} - b_1 e^{K_1}) / (b_2 - b_1),

for P > 2 plates by least squares in relative terms, minimising
sum_j ((k_c/b_j + k_phi) / e^{K_j} - 1)^2 (each plate equation divided by
e^{K_j}: to first order an equal-weight fit of the K_j in log space). For
P = 2 this is the exact solve above.

**OLS.** The same pipeline with W_i = 1: the log-linear ordinary least
squares the paper argues against.

**NLS.** A direct nonlinear least-squares fit of sigma = (k_c/b + k_phi) z^n to
all plates at once, minimising sum_i (model_i - sigma_i)^2 (``residual="absolute"``,
the maximum-likelihood fit for additive Gaussian pressure noise) or
sum_i ((model_i - sigma_i)/sigma_i)^2 (``residual="relative"``), by
Levenberg-Marquardt in JAX (jacobian by `jax.jacfwd`, Marquardt column scaling,
QR solve of the damped system). No log transform; started from the WLS estimate.

**Uncertainty.** `bootstrap_ci`: readings are resampled with replacement
within each plate (each plate keeps its number of readings), the estimator is
re-run on each resample (vmapped), and percentile intervals are reported.

The estimators do not constrain the signs: on noisy data k_c (or k_phi) can
come out negative, which says the data cannot resolve it; `Identification.soil()`
then raises (a `Soil` needs k_c, k_phi >= 0). `plate_identifiability` gives the
error amplification behind that.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from functools import partial

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

from ._bevameter import *  # noqa: F401,F403  (re-exported: the synthetic Bevameter and data format)
from ._bevameter import PlateTest, __all__ as _bevameter_all
from ._soil import Soil
from ._validate import JaxsusError

__all__ = list(_bevameter_all) + [
    "IDENTIFY_METHODS",
    "Identification",
    "fit_wls",
    "fit_ols",
    "fit_nls",
    "identify",
    "bootstrap_ci",
    "identify_many",
    "plate_identifiability",
    "format_table1",
    "plot_identification",
]

#: Estimator names accepted by `identify` and `jaxsus identify --method`.
IDENTIFY_METHODS = ("wls", "ols", "nls")
_METHOD_LABEL = {
    "wls": "WLS: log-linear weighted least squares, W_i = sigma_i^2 (paper)",
    "ols": "OLS: log-linear ordinary least squares, W_i = 1",
    "nls": "NLS: nonlinear least squares on sigma, Levenberg-Marquardt",
}


# --------------------------------------------------------------------------------------
# Array layout shared by every estimator: plates as a one-hot (P, N) matrix so that a
# padded/masked batch of tests (bootstrap, Monte Carlo) runs through one vmapped kernel.
# --------------------------------------------------------------------------------------

def _layout(test: PlateTest):
    radii = test.plate_radii
    idx = test.plate_index
    onehot = (idx[None, :] == np.arange(len(radii))[:, None]).astype(np.float64)
    return radii, onehot


@jax.jit
def _log_core(b_plates, onehot, lnz, lns, w):
    """Log-linear fit (WLS or OLS by the weights w, 0 for masked readings).

    Returns (n, k_c, k_phi, n_j, K_j).
    """
    w = w / jnp.max(w)
    S0 = onehot @ w
    xbar = (onehot @ (w * lnz)) / S0
    ybar = (onehot @ (w * lns)) / S0
    dx = lnz - xbar @ onehot
    dy = lns - ybar @ onehot
    n_j = (onehot @ (w * dx * dy)) / (onehot @ (w * dx * dx))
    n = jnp.mean(n_j)
    K_j = ybar - n * xbar  # = (sum W ln sigma - n sum W ln z) / sum W, plate by plate
    e = jnp.exp(K_j)
    if b_plates.shape[0] == 2:  # the paper's closed form
        b1, b2 = b_plates[0], b_plates[1]
        e1, e2 = e[0], e[1]
        k_c = b1 * b2 * (e1 - e2) / (b2 - b1)
        k_phi = (b2 * e2 - b1 * e1) / (b2 - b1)
    else:  # relative least squares over the plates
        A = jnp.stack([1.0 / b_plates, jnp.ones_like(b_plates)], axis=1) / e[:, None]
        sol = jnp.linalg.lstsq(A, jnp.ones_like(b_plates))[0]
        k_c, k_phi = sol[0], sol[1]
    return n, k_c, k_phi, n_j, K_j


@partial(jax.jit, static_argnames=("relative", "max_iter"))
def _nls_core(theta0, b, z, s, mask, *, relative: bool, max_iter: int, xtol: float = 1e-10,
              gtol: float = 1e-10):
    """Levenberg-Marquardt for sigma = (k_c/b + k_phi) z^n; theta = (n, k_c, k_phi) in SI.

    Returns (theta, converged, iterations, cost) with cost = 0.5 sum r_i^2 in scaled units.
    """
    m = mask.astype(theta0.dtype)
    zs = jnp.where(mask, z, 1.0)
    ss = jnp.where(mask, s, 1.0)
    bs = jnp.where(mask, b, 1.0)
    if relative:
        scale = ss
    else:  # a pressure scale only for conditioning; it does not move the minimum
        scale = jnp.sqrt(jnp.sum(m * ss ** 2) / jnp.sum(m))

    def res(th):
        return m * ((th[1] / bs + th[2]) * zs ** th[0] - ss) / scale

    def cost(th):
        r = res(th)
        return 0.5 * jnp.dot(r, r)

    def body(st):
        th, lam, f, it, _, _ = st
        r = res(th)
        J = jax.jacfwd(res)(th)
        d = jnp.sqrt(jnp.sum(J * J, axis=0))
        d = jnp.where(d > 0, d, 1.0)
        Js = J / d
        A = jnp.concatenate([Js, jnp.sqrt(lam) * jnp.eye(3, dtype=J.dtype)])
        rhs = jnp.concatenate([-r, jnp.zeros(3, dtype=J.dtype)])
        q, R = jnp.linalg.qr(A)
        ds = jsl.solve_triangular(R, q.T @ rhs)
        th_new = th + ds / d
        f_new = cost(th_new)
        # accept no-worse steps; a rise at round-off level (a few ulps of f) counts as
        # no worse, so the last Gauss-Newton steps near the minimum are taken
        ok = jnp.isfinite(f_new) & (f_new <= f * (1.0 + 1e-13))
        small_x = jnp.linalg.norm(ds) <= xtol * (jnp.linalg.norm(th * d) + xtol)
        gcos = jnp.max(jnp.abs(Js.T @ r)) / (jnp.linalg.norm(r) + 1e-300)
        # MINPACK-style tests: tiny accepted (nearly Gauss-Newton) step, residual orthogonal
        # to the jacobian columns, zero residual, or no descent direction left at all
        conv = (ok & small_x & (lam <= 1.0)) | (f == 0) | (gcos <= gtol) | (lam > 1e16)
        th = jnp.where(ok, th_new, th)
        f = jnp.where(ok, f_new, f)
        lam = jnp.where(ok, jnp.maximum(lam * 0.3, 1e-12), lam * 10.0)
        return th, lam, f, it + 1, conv, conv | (it + 1 >= max_iter)

    def cond(st):
        return ~st[5]

    st0 = (theta0, jnp.asarray(1e-3, theta0.dtype), cost(theta0), jnp.asarray(0),
           jnp.asarray(False), jnp.asarray(False))
    th, _, f, it, conv, _ = jax.lax.while_loop(cond, body, st0)
    return th, conv, it, f


# --------------------------------------------------------------------------------------
# Result
# --------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True, eq=False)
class Identification:
    """Identified Bekker parameters (SI units) and how they were obtained.

    **Fields:**
    - `n`: sinkage exponent (dimensionless).
    - `k_c`: cohesive modulus, N/m^(n+1).
    - `k_phi`: frictional modulus, N/m^(n+2).
    - `method`: "wls", "ols" or "nls".
    - `plate_radii`: plate radii b_j, m.
    - `plate_counts`: readings per plate.
    - `plate_n`: per-plate exponents n_j of the log-linear fit (WLS/OLS; None for NLS).
    - `plate_K`: K_j = ln(k_c/b_j + k_phi), re-evaluated with the mean n (WLS/OLS),
      or from the fitted parameters (NLS; NaN where k_c/b_j + k_phi <= 0).
    - `rms_residual`: RMS of measured minus fitted pressure, Pa.
    - `info`: solver details (NLS: converged, iterations).
    - `ci`: bootstrap percentile intervals or None: {"level", "n_boot", "seed",
      "n_failed", "resampling", "n": (lo, hi), "k_c": (lo, hi), "k_phi": (lo, hi)}.
    - `samples`: bootstrap replicates, shape (B, 3) columns n, k_c, k_phi (SI), or None.
    - `source`: the data's source.
    """

    n: float
    k_c: float
    k_phi: float
    method: str
    plate_radii: tuple
    plate_counts: tuple
    plate_n: tuple | None
    plate_K: tuple
    rms_residual: float
    info: dict = dataclasses.field(default_factory=dict)
    ci: dict | None = None
    samples: np.ndarray | None = dataclasses.field(default=None, repr=False)
    source: str = ""

    def pressure(self, sinkage, radius) -> np.ndarray:
        """Fitted pressure (k_c/b + k_phi) z^n, Pa, for sinkage z (m) and plate radius b (m)."""
        z = np.asarray(sinkage, dtype=np.float64)
        return (self.k_c / np.asarray(radius, dtype=np.float64) + self.k_phi) * z ** self.n

    @property
    def physical(self) -> bool:
        """True when the result is a valid `Soil` (0 < n < 3, k_c >= 0, k_phi >= 0)."""
        return bool(0 < self.n < 3 and self.k_c >= 0 and self.k_phi >= 0
                    and (self.k_c > 0 or self.k_phi > 0))

    def soil(self, name: str = "identified") -> Soil:
        """The identified soil as a `jaxsus.Soil` (for the simulator).

        Raises `JaxsusError` when a parameter is out of the Soil's range (a negative
        k_c from noisy data, say): the message says which.
        """
        if not self.physical:
            raise JaxsusError(
                f"identified parameters are not a physical soil: n = {self.n:.4g} (valid (0, 3)), "
                f"k_c = {self.k_c:.4g} N/m^(n+1) (valid [0, inf)), k_phi = {self.k_phi:.4g} "
                "N/m^(n+2) (valid [0, inf)); the data cannot resolve them (see "
                "plate_identifiability: plates closer in size or noisier data amplify the errors)"
            )
        return Soil(n=self.n, k_c=self.k_c, k_phi=self.k_phi, name=name)

    def to_dict(self, name: str = "identified") -> dict:
        """SI-unit dict: top-level n, k_c, k_phi, name (loadable by `jaxsus.load_soil`
        when saved as JSON), plus method, units, plates and, if bootstrapped, ci."""
        d = {
            "name": name,
            "n": float(self.n),
            "k_c": float(self.k_c),
            "k_phi": float(self.k_phi),
            "method": self.method,
            "units": {"n": "1", "k_c": "N/m^(n+1)", "k_phi": "N/m^(n+2)"},
            "source": self.source,
            "rms_residual_pa": float(self.rms_residual),
            "plates": [
                {"radius_m": float(b), "readings": int(c),
                 **({"n": float(nj)} if self.plate_n is not None else {}),
                 "K": float(K)}
                for b, c, nj, K in zip(self.plate_radii, self.plate_counts,
                                       self.plate_n or [None] * len(self.plate_radii),
                                       self.plate_K)
            ],
        }
        if self.info:
            d["solver"] = {k: (v if not isinstance(v, np.generic) else v.item())
                           for k, v in self.info.items()}
        if self.ci is not None:
            d["ci"] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.ci.items()}
        return d

    def to_json(self, name: str = "identified") -> str:
        return json.dumps(_json_safe(self.to_dict(name)), indent=2)


def _json_safe(x):
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


# --------------------------------------------------------------------------------------
# Estimators
# --------------------------------------------------------------------------------------

def _check_test(test) -> PlateTest:
    if not isinstance(test, PlateTest):
        raise JaxsusError(
            f"expected a PlateTest (see jaxsus.read_plate_test), got {type(test).__name__}"
        )
    return test


def _log_fit(test: PlateTest, weighted: bool) -> Identification:
    test = _check_test(test)
    radii, onehot = _layout(test)
    w = test.pressure ** 2 if weighted else np.ones_like(test.pressure)
    n, k_c, k_phi, n_j, K_j = _log_core(jnp.asarray(radii), jnp.asarray(onehot),
                                        jnp.log(test.sinkage), jnp.log(test.pressure),
                                        jnp.asarray(w))
    return _result(test, "wls" if weighted else "ols", float(n), float(k_c), float(k_phi),
                   plate_n=tuple(np.asarray(n_j).tolist()), plate_K=tuple(np.asarray(K_j).tolist()))


def _result(test, method, n, k_c, k_phi, plate_n=None, plate_K=None, info=None):
    radii = test.plate_radii
    counts = tuple(int(c) for c in np.bincount(test.plate_index, minlength=len(radii)))
    if plate_K is None:
        with np.errstate(invalid="ignore", divide="ignore"):
            plate_K = tuple(np.log(k_c / radii + k_phi).tolist())
    with np.errstate(all="ignore"):
        fit = (k_c / test.radius + k_phi) * test.sinkage ** n
        rms = float(np.sqrt(np.mean((test.pressure - fit) ** 2)))
    return Identification(n=n, k_c=k_c, k_phi=k_phi, method=method,
                          plate_radii=tuple(radii.tolist()), plate_counts=counts,
                          plate_n=plate_n, plate_K=plate_K, rms_residual=rms,
                          info=info or {}, source=test.source)


def fit_wls(test: PlateTest) -> Identification:
    """The paper's weighted least squares on the log-linearised Bekker law (W_i = sigma_i^2).

    Per-plate n_j and K_j, mean n, K_j re-evaluated with it, then k_c and k_phi from
    k_c/b_j + k_phi = e^{K_j} (exact 2x2 solve for two plates, relative least squares for
    more). See the module docstring for the equations. SI units in and out.
    """
    return _log_fit(test, weighted=True)


def fit_ols(test: PlateTest) -> Identification:
    """`fit_wls` with unit weights: ordinary least squares on ln sigma = K + n ln z."""
    return _log_fit(test, weighted=False)


def _check_residual(residual: str) -> bool:
    if residual not in ("absolute", "relative"):
        raise JaxsusError(f"residual must be 'absolute' or 'relative', got {residual!r}")
    return residual == "relative"


def _check_x0(x0) -> np.ndarray:
    try:
        x = np.asarray(x0, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise JaxsusError("x0 must be (n, k_c, k_phi) numbers in SI units") from None
    if x.shape != (3,) or not np.all(np.isfinite(x)):
        raise JaxsusError(f"x0 must be 3 finite numbers (n, k_c, k_phi) in SI units, got {x0!r}")
    return x


def fit_nls(test: PlateTest, *, x0=None, residual: str = "absolute",
            max_iter: int = 200) -> Identification:
    """Nonlinear least squares of sigma = (k_c/b + k_phi) z^n over all plates (no log transform).

    **Arguments:**
    - `test`: a `PlateTest`.
    - `x0`: start (n, k_c, k_phi) in SI units; default the WLS estimate (OLS, then a
      generic start, if that is not finite).
    - `residual`: "absolute" minimises sum (model - sigma)^2 (Pa^2); "relative" minimises
      sum ((model - sigma)/sigma)^2.
    - `max_iter`: Levenberg-Marquardt iteration limit.

    `info` reports `converged` and `iterations`.
    """
    test = _check_test(test)
    relative = _check_residual(residual)
    if not (isinstance(max_iter, int) and max_iter >= 1):
        raise JaxsusError(f"max_iter must be an integer in [1, inf), got {max_iter!r}")
    if x0 is None:
        x0 = _default_start(test)
    x0 = _check_x0(x0)
    th, conv, it, _ = _nls_core(jnp.asarray(x0), jnp.asarray(test.radius),
                                jnp.asarray(test.sinkage), jnp.asarray(test.pressure),
                                jnp.ones(test.n_readings, dtype=bool),
                                relative=relative, max_iter=max_iter)
    th = np.asarray(th)
    info = {"converged": bool(conv), "iterations": int(it), "residual": residual,
            "x0": [float(v) for v in x0]}
    return _result(test, "nls", float(th[0]), float(th[1]), float(th[2]), info=info)


def _default_start(test: PlateTest) -> np.ndarray:
    for f in (fit_wls, fit_ols):
        r = f(test)
        x = np.array([r.n, r.k_c, r.k_phi])
        if np.all(np.isfinite(x)):
            return x
    return np.array([1.0, 0.0, float(np.median(test.pressure / test.sinkage))])


_FITS = {"wls": fit_wls, "ols": fit_ols, "nls": fit_nls}


def _check_method(method: str) -> str:
    if method not in IDENTIFY_METHODS:
        raise JaxsusError(f"method must be one of {', '.join(IDENTIFY_METHODS)}, got {method!r}")
    return method


def _check_level(level) -> float:
    try:
        level = float(level)
    except (TypeError, ValueError):
        raise JaxsusError("confidence level must be a number in (0, 1)") from None
    if not 0 < level < 1:
        raise JaxsusError(f"confidence level must be in (0, 1), got {level:g}")
    return level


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
    _check_method(method)
    if nls_options and method != "nls":
        raise JaxsusError(f"options {', '.join(nls_options)} apply only to method 'nls'")
    res = _FITS[method](test, **nls_options)
    if bootstrap:
        ci, samples = bootstrap_ci(test, method, n_boot=bootstrap, seed=seed, level=level,
                                   _point=res, **{k: v for k, v in nls_options.items()
                                                  if k in ("residual", "max_iter")})
        res = dataclasses.replace(res, ci=ci, samples=samples)
    return res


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
    Resamples whose fit fails (a plate drawn with a single distinct sinkage, NLS not
    converging) are left out and counted in `n_failed`.

    Returns `(ci, samples)` with `samples` of shape (n_boot, 3) (NaN rows failed).
    """
    test = _check_test(test)
    _check_method(method)
    level = _check_level(level)
    if not (isinstance(n_boot, (int, np.integer)) and not isinstance(n_boot, bool)
            and n_boot >= 2):
        raise JaxsusError(f"bootstrap size must be an integer in [2, inf), got {n_boot!r}")
    rng = np.random.default_rng(seed)
    idx = _bootstrap_indices(test, int(n_boot), rng)
    b, z, s = test.radius[idx], test.sinkage[idx], test.pressure[idx]
    radii, _ = _layout(test)
    pidx = test.plate_index[idx[0]]  # same plate layout in every row
    onehot = (pidx[None, :] == np.arange(len(radii))[:, None]).astype(np.float64)
    if method in ("wls", "ols"):
        w = s ** 2 if method == "wls" else np.ones_like(s)
        f = jax.vmap(_log_core, in_axes=(None, None, 0, 0, 0))
        n, k_c, k_phi, _, _ = f(jnp.asarray(radii), jnp.asarray(onehot), jnp.log(z),
                                jnp.log(s), jnp.asarray(w))
        samples = np.stack([np.asarray(n), np.asarray(k_c), np.asarray(k_phi)], axis=1)
        ok = np.all(np.isfinite(samples), axis=1)
    else:
        point = _point if _point is not None else fit_nls(test, residual=residual,
                                                           max_iter=max_iter)
        x0 = jnp.asarray([point.n, point.k_c, point.k_phi])
        f = jax.vmap(partial(_nls_core, relative=residual == "relative", max_iter=max_iter),
                     in_axes=(None, 0, 0, 0, None))
        th, conv, _, _ = f(x0, jnp.asarray(b), jnp.asarray(z), jnp.asarray(s),
                           jnp.ones(test.n_readings, dtype=bool))
        samples = np.asarray(th)
        ok = np.asarray(conv) & np.all(np.isfinite(samples), axis=1)
    samples = np.where(ok[:, None], samples, np.nan)
    if ok.sum() < 2:
        raise JaxsusError(
            f"bootstrap failed: only {int(ok.sum())} of {n_boot} resamples gave a finite fit; "
            "each plate needs more readings at distinct sinkages"
        )
    q = [(1 - level) / 2, (1 + level) / 2]
    good = samples[ok]
    ci = {"level": level, "n_boot": int(n_boot), "seed": seed, "n_failed": int((~ok).sum()),
          "resampling": "readings resampled with replacement within each plate; percentile"}
    for k, col in zip(("n", "k_c", "k_phi"), good.T):
        lo, hi = np.quantile(col, q)
        ci[k] = (float(lo), float(hi))
    return ci, samples


def identify_many(tests: Sequence[PlateTest], method: str = "wls", *,
                  residual: str = "absolute", max_iter: int = 200) -> dict:
    """Run one estimator on many plate tests at once (vmapped; for Monte Carlo studies).

    All tests must use the same set of plate radii; their numbers of readings may
    differ (they are padded and masked). Returns a dict of numpy arrays, shape (R,):
    `n`, `k_c` (N/m^(n+1)), `k_phi` (N/m^(n+2)) and, for "nls", `converged`.
    NLS starts each test from its own WLS estimate.
    """
    _check_method(method)
    relative = _check_residual(residual)
    tests = [_check_test(t) for t in tests]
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
    if method == "ols":
        n, k_c, k_phi, _, _ = f(jr, onehot, jnp.log(z), jnp.log(s), jnp.asarray(mask * 1.0))
        return {"n": np.asarray(n), "k_c": np.asarray(k_c), "k_phi": np.asarray(k_phi)}
    n, k_c, k_phi, _, _ = f(jr, onehot, jnp.log(z), jnp.log(s), jnp.asarray(mask * s ** 2))
    if method == "wls":
        return {"n": np.asarray(n), "k_c": np.asarray(k_c), "k_phi": np.asarray(k_phi)}
    x0 = jnp.stack([n, k_c, k_phi], axis=1)
    g = jax.vmap(partial(_nls_core, relative=relative, max_iter=max_iter))
    th, conv, _, _ = g(x0, jnp.asarray(b), jnp.asarray(z), jnp.asarray(s), jnp.asarray(mask))
    th = np.asarray(th)
    return {"n": th[:, 0], "k_c": th[:, 1], "k_phi": th[:, 2], "converged": np.asarray(conv)}


def plate_identifiability(soil: Soil, radii: Sequence[float]) -> dict:
    """First-order amplification of relative plate-modulus errors into k_c and k_phi.

    With e_j = k_c/b_j + k_phi the plate moduli (what a fit of each plate determines,
    as K_j = ln e_j), a relative error d_j in every e_j (|d_j| <= d) moves k_c by at
    most `kappa_c * d` relative and k_phi by at most `kappa_phi * d`, with
    kappa = sum_j |d ln k / d ln e_j| (the estimators' relative least squares over the
    plates; for two plates kappa_c = b_1 b_2 (e_1 + e_2) / (|b_2 - b_1| k_c)). Large
    kappa_c means k_c is poorly identifiable: k_c/b is a small part of the modulus,
    or the plates are too similar in size. Returns {"kappa_c", "kappa_phi", "moduli"}.
    """
    if not isinstance(soil, Soil):
        raise JaxsusError(f"soil must be a jaxsus.Soil, got {type(soil).__name__}")
    from ._bevameter import _check_radii
    b = _check_radii(radii)
    k_c, k_phi = float(soil.k_c), float(soil.k_phi)
    e = k_c / b + k_phi
    A = np.stack([1.0 / b, np.ones_like(b)], axis=1) / e[:, None]
    S = np.linalg.pinv(A)  # d(k_c, k_phi) / d(relative change of e_j), since A k = 1 scaled
    with np.errstate(divide="ignore"):
        kappa_c = float(np.sum(np.abs(S[0])) / abs(k_c)) if k_c else math.inf
        kappa_phi = float(np.sum(np.abs(S[1])) / abs(k_phi)) if k_phi else math.inf
    return {"kappa_c": kappa_c, "kappa_phi": kappa_phi, "moduli": e.tolist()}


# --------------------------------------------------------------------------------------
# Presentation: the paper's Table 1 and Fig. 2
# --------------------------------------------------------------------------------------

def format_table1(result: Identification) -> str:
    """The paper's Table 1 layout: n, k_c in kN/m^(n+1), k_phi in kN/m^(n+2) (+ CI, per plate)."""
    r = result
    P, N = len(r.plate_radii), sum(r.plate_counts)
    has_ci = r.ci is not None
    lines = ["Table 1. Identification results of Bekker model parameters",
             f"({_METHOD_LABEL[r.method]}; {P} plates, {N} readings"
             + (f"; {r.source}" if r.source else "") + ")", ""]
    head = f"  {'Parameter':<10} {'Value':>12}  {'Unit':<12}"
    if has_ci:
        head += f"  {int(round(r.ci['level'] * 100))} % CI (bootstrap, B = {r.ci['n_boot']})"
    head = head.rstrip()
    lines += [head, "  " + "-" * (len(head) - 2)]
    rows = [("n", r.n, 1.0, "-"), ("k_c", r.k_c, 1e-3, "kN/m^(n+1)"),
            ("k_phi", r.k_phi, 1e-3, "kN/m^(n+2)")]
    for key, v, f, unit in rows:
        line = f"  {key:<10} {v * f:>12.5g}  {unit:<12}"
        if has_ci:
            lo, hi = r.ci[key]
            line += f"  [{lo * f:.5g}, {hi * f:.5g}]"
        lines.append(line)
    lines.append("")
    for j, (b, c, K) in enumerate(zip(r.plate_radii, r.plate_counts, r.plate_K)):
        nj = f"n_j = {r.plate_n[j]:.4f}, " if r.plate_n is not None else ""
        lines.append(f"  plate {j + 1}: radius {b * 1e3:g} mm, {c} readings, {nj}"
                     f"K_j = ln(k_c/b + k_phi) = {K:.5f}")
    lines.append(f"  RMS pressure residual: {r.rms_residual / 1e3:.4g} kPa")
    if r.method == "nls":
        state = "converged" if r.info.get("converged") else "NOT converged"
        lines.append(f"  Levenberg-Marquardt: {state} in {r.info.get('iterations')} iterations "
                     f"({r.info.get('residual')} residuals)")
    if has_ci and r.ci.get("n_failed"):
        lines.append(f"  bootstrap: {r.ci['n_failed']} of {r.ci['n_boot']} resamples failed "
                     "and were left out")
    if not r.physical:
        lines.append("  warning: not a physical soil (need 0 < n < 3, k_c >= 0, k_phi >= 0): the "
                     "data do not resolve these parameters")
    return "\n".join(ln.rstrip() for ln in lines)


def plot_identification(test: PlateTest, result: Identification, path: str | None = None,
                        *, title: str | None = None):
    """The paper's Fig. 2: measured pressure-sinkage points per plate and the fitted curves.

    Sinkage in mm, pressure in kPa. With bootstrap samples in `result`, each curve gets its
    pointwise percentile band. Writes a PNG to `path` if given; returns the matplotlib Figure.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.6), dpi=130)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    zmax = float(np.max(test.sinkage)) * 1.05
    zz = np.linspace(0.0, zmax, 300)
    colors = ["C0", "C3", "C2", "C1", "C4", "C5", "C6", "C7"]
    for j, b in enumerate(test.plate_radii):
        c = colors[j % len(colors)]
        zj, sj = test.plate(j)
        ax.plot(zj * 1e3, sj / 1e3, "o", ms=4, color=c, alpha=0.75,
                label=f"measured, plate radius {b * 1e3:g} mm")
        ax.plot(zz * 1e3, result.pressure(zz, b) / 1e3, "-", color=c, lw=1.8,
                label=f"fit, plate radius {b * 1e3:g} mm")
        if result.samples is not None:
            S = result.samples[np.all(np.isfinite(result.samples), axis=1)]
            curves = (S[:, 1:2] / b + S[:, 2:3]) * zz[None, :] ** S[:, 0:1]
            lvl = result.ci["level"]
            lo, hi = np.quantile(curves, [(1 - lvl) / 2, (1 + lvl) / 2], axis=0)
            ax.fill_between(zz * 1e3, lo / 1e3, hi / 1e3, color=c, alpha=0.18, lw=0,
                            label=f"{int(round(lvl * 100))} % bootstrap band" if j == 0 else None)
    ax.set_xlabel("sinkage z (mm)")
    ax.set_ylabel("pressure $\\sigma$ (kPa)")
    ax.set_xlim(0, zmax * 1e3)
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    if title is None:
        title = (f"Pressure-sinkage, {result.method.upper()} fit: $n$ = {result.n:.3f}, "
                 f"$k_c$ = {result.k_c / 1e3:.3g} kN/m$^{{n+1}}$, "
                 f"$k_\\phi$ = {result.k_phi / 1e3:.4g} kN/m$^{{n+2}}$")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    if path is not None:
        try:
            fig.savefig(path)
        except (FileNotFoundError, PermissionError, OSError) as e:
            raise JaxsusError(f"cannot write plot {path}: {e}") from None
    return fig
