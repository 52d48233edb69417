"""The log-linear estimators: the paper's weighted least squares (WLS, its eqs. 1-11) and
ordinary least squares (OLS) on ln sigma = K_j + n ln z, for any number P >= 2 of plates.

**WLS.** Per plate j, minimise Q_j = sum_i W_i (ln sigma_i - K_j - n_j ln z_i)^2 with
W_i = sigma_i^2 (the measured pressure). dQ/dK = 0 and dQ/dn = 0 give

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

**OLS.** The same pipeline with W_i = 1: the log-linear ordinary least squares
the paper argues against.

Neither constrains the signs: on noisy data k_c (or k_phi) can come out negative,
which says the data cannot resolve it; `Identification.physical` is then False and
`Identification.soil()` raises. `plate_identifiability` gives the error amplification
behind that.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ._common import check_test, plate_layout
from .plate_test import PlateTest
from .result import Identification, _result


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


def _log_fit(test: PlateTest, weighted: bool) -> Identification:
    test = check_test(test)
    radii, onehot = plate_layout(test)
    w = test.pressure ** 2 if weighted else np.ones_like(test.pressure)
    n, k_c, k_phi, n_j, K_j = _log_core(jnp.asarray(radii), jnp.asarray(onehot),
                                        jnp.log(test.sinkage), jnp.log(test.pressure),
                                        jnp.asarray(w))
    return _result(test, "wls" if weighted else "ols", float(n), float(k_c), float(k_phi),
                   plate_n=tuple(np.asarray(n_j).tolist()), plate_K=tuple(np.asarray(K_j).tolist()))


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
