"""Soil identification from plate-sinkage tests (`jaxsus.identification`): estimators,
data format, synthetic Bevameter, bootstrap and the `identify` / `soil-test` CLI.

Every correctness check is against something independent of the code under test:
the generating soil, closed forms re-derived here, numpy.polyfit, numpy.linalg,
scipy.optimize.least_squares (unbounded and bounded) and the stated noise model.
Where a tolerance is tighter than the documented requirement (docs/identification.md),
the comment gives both: the requirement, and the agreement reached with its margin.
Seeds are fixed.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import least_squares
from scipy.stats import chi2

import jaxsus
from jaxsus import JaxsusError
from jaxsus.cli import main as _cli_main
from jaxsus.identification import NLS_STATUSES
from jaxsus.identification.bootstrap import _bootstrap_indices
from png_check import assert_drawn_png

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXAMPLE = os.path.join(ROOT, "jaxsus", "data", "plate_test_example.csv")

# Soils whose two-plate system (radii 50/100 mm) is well enough conditioned for the
# documented noise-free 1e-8 requirement (kappa_c up to ~300: dry sand). grenville_loam_24
# (kappa_c ~ 2e4) is tested separately as the ill-conditioned case.
SOILS = ["sandy_loam_15", "sandy_loam_11", "lete_sand", "snow_sweden", "heavy_clay_25",
         "clayey_soil_38", "dry_sand"]


def truth(soil):
    return np.array([float(soil.n), float(soil.k_c), float(soil.k_phi)])


def est(r):
    return np.array([r.n, r.k_c, r.k_phi])


def generic_start(test):
    """A start that knows nothing of the soil: n = 1, k_c = 0, k_phi from the data."""
    return [1.0, 0.0, float(np.median(test.pressure / test.sinkage))]


# ---------------------------------------------------------------------------------------
# Noise-free recovery
# ---------------------------------------------------------------------------------------

# Noise-free recovery: documented requirement 1e-8 relative. Reached in float64: WLS/OLS
# 1.7e-13 (dry sand, kappa_c 312), NLS 5e-15; asserted with margins of 60x and 200x.
NOISE_FREE_RTOL = {"wls": 1e-11, "ols": 1e-11, "nls": 1e-12}


@pytest.mark.parametrize("name", SOILS)
@pytest.mark.parametrize("method", ["wls", "ols", "nls"])
def test_noise_free_recovery(name, method):
    soil = jaxsus.get_soil(name)
    test = jaxsus.synthetic_plate_test(soil)  # noise-free by default
    kw = {"x0": generic_start(test)} if method == "nls" else {}
    r = jaxsus.identify(test, method, **kw)
    np.testing.assert_allclose(est(r), truth(soil), rtol=NOISE_FREE_RTOL[method], atol=0)
    if method == "nls":
        assert r.info["converged"] and r.info["status"] == "converged"


@pytest.mark.parametrize("method", ["wls", "ols", "nls"])
@pytest.mark.parametrize("radii", [(0.05, 0.08, 0.12), (0.03, 0.05, 0.1, 0.15)])
def test_noise_free_recovery_more_plates(method, radii):
    soil = jaxsus.get_soil("lete_sand")
    test = jaxsus.synthetic_plate_test(soil, radii, n_points=12)
    kw = {"x0": generic_start(test)} if method == "nls" else {}
    r = jaxsus.identify(test, method, **kw)
    assert r.plate_radii == tuple(sorted(radii))
    # requirement 1e-8; reached 1.3e-14 (WLS), 2e-15 (NLS)
    np.testing.assert_allclose(est(r), truth(soil), rtol=NOISE_FREE_RTOL[method], atol=0)


def test_ill_conditioned_soil_is_flagged():
    """grenville_loam_24: k_c/b is ~2e-4 of the modulus, so k_c is amplified ~2e4 times."""
    soil = jaxsus.get_soil("grenville_loam_24")
    b1, b2 = 0.05, 0.10
    e1, e2 = 60 / b1 + 5.88e6, 60 / b2 + 5.88e6
    kappa = jaxsus.plate_identifiability(soil, (b1, b2))["kappa_c"]
    assert kappa == pytest.approx(b1 * b2 * (e1 + e2) / ((b2 - b1) * 60.0), rel=1e-12)
    assert kappa > 1e4
    # noise-free, float64 still gets k_phi and n; k_c only to ~kappa * 1e-15 (reached
    # 3.4e-11 with WLS, 3e-14 with NLS; asserted with a 30x margin)
    for r in (jaxsus.fit_wls(jaxsus.synthetic_plate_test(soil)),
              jaxsus.fit_nls(jaxsus.synthetic_plate_test(soil))):
        assert r.n == pytest.approx(1.01, rel=1e-13)
        assert r.k_phi == pytest.approx(5.88e6, rel=1e-13)
        assert r.k_c == pytest.approx(60.0, rel=1e-9)


def test_identifiability_two_plate_closed_form():
    soil = jaxsus.get_soil("sandy_loam_15")
    b1, b2, kc, kp = 0.05, 0.1, 5270.0, 1515040.0
    e1, e2 = kc / b1 + kp, kc / b2 + kp
    d = jaxsus.plate_identifiability(soil, (b1, b2))
    # a pseudo-inverse against the closed form: agreement to a few ulps (~1e-15)
    assert d["kappa_c"] == pytest.approx(b1 * b2 * (e1 + e2) / ((b2 - b1) * kc), rel=1e-13)
    # k_phi = (b2 e2 - b1 e1)/(b2 - b1): d k_phi / d ln e_j = +-b_j e_j / (b2 - b1)
    assert d["kappa_phi"] == pytest.approx((b1 * e1 + b2 * e2) / ((b2 - b1) * kp), rel=1e-13)


# ---------------------------------------------------------------------------------------
# The paper's WLS (and OLS) against independent re-derivations
# ---------------------------------------------------------------------------------------

def noisy_test(name="sandy_loam_11", radii=(0.05, 0.10), seed=7, **kw):
    return jaxsus.synthetic_plate_test(jaxsus.get_soil(name), radii,
                                       noise=jaxsus.DEFAULT_BEVAMETER_NOISE, seed=seed, **kw)


@pytest.mark.parametrize("weighted", [True, False])
def test_log_fits_match_polyfit_and_paper_closed_form(weighted):
    test = noisy_test()
    r = jaxsus.fit_wls(test) if weighted else jaxsus.fit_ols(test)
    n_j, Sx, Sy, S0 = [], [], [], []
    for j in range(2):
        z, s = test.plate(j)
        W = s ** 2 if weighted else np.ones_like(s)
        # polyfit's w multiplies the residuals: w = sqrt(W_i) minimises sum W_i res^2
        slope, _ = np.polyfit(np.log(z), np.log(s), 1, w=np.sqrt(W))
        n_j.append(slope)
        Sx.append(np.sum(W * np.log(z)))
        Sy.append(np.sum(W * np.log(s)))
        S0.append(np.sum(W))
    # Reached: n_j 4e-15, K_j 2e-16, k_c and k_phi 6e-15 relative (round-off, times
    # kappa_c ~ 7 for k_c); asserted with margins of 15-50x.
    np.testing.assert_allclose(r.plate_n, n_j, rtol=1e-13)
    nbar = np.mean(n_j)
    assert r.n == pytest.approx(nbar, rel=1e-13)
    K = [(Sy[j] - nbar * Sx[j]) / S0[j] for j in range(2)]  # paper: re-evaluated K_j
    np.testing.assert_allclose(r.plate_K, K, rtol=1e-14)
    b1, b2 = test.plate_radii
    e1, e2 = math.exp(K[0]), math.exp(K[1])
    assert r.k_c == pytest.approx(b1 * b2 * (e1 - e2) / (b2 - b1), rel=1e-13)
    assert r.k_phi == pytest.approx((b2 * e2 - b1 * e1) / (b2 - b1), rel=1e-13)
    # the closed form is the 2x2 solve of k_c/b_j + k_phi = e^{K_j}
    sol = np.linalg.solve([[1 / b1, 1.0], [1 / b2, 1.0]], [e1, e2])
    np.testing.assert_allclose([r.k_c, r.k_phi], sol, rtol=1e-13)


def test_wls_more_plates_relative_least_squares():
    test = noisy_test("lete_sand", radii=(0.04, 0.07, 0.1), seed=3)
    r = jaxsus.fit_wls(test)
    n_j, K_parts = [], []
    for j in range(3):
        z, s = test.plate(j)
        n_j.append(np.polyfit(np.log(z), np.log(s), 1, w=s)[0])
        K_parts.append((np.sum(s ** 2 * np.log(s)), np.sum(s ** 2 * np.log(z)), np.sum(s ** 2)))
    nbar = np.mean(n_j)
    e = np.array([math.exp((a - nbar * b) / c) for a, b, c in K_parts])
    b = test.plate_radii
    A = np.stack([1 / b, np.ones(3)], axis=1) / e[:, None]
    kc, kp = np.linalg.lstsq(A, np.ones(3), rcond=None)[0]
    # reached: n exact, k_c and k_phi 3.6e-14 (lstsq against lstsq); margins 100x and 30x
    assert r.n == pytest.approx(nbar, rel=1e-13)
    np.testing.assert_allclose([r.k_c, r.k_phi], [kc, kp], rtol=1e-12)


# ---------------------------------------------------------------------------------------
# NLS against scipy
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("residual", ["absolute", "relative"])
@pytest.mark.parametrize("seed", [1, 2])
def test_nls_matches_scipy_least_squares(residual, seed):
    test = noisy_test("sandy_loam_15", seed=seed)
    b, z, s = test.radius, test.sinkage, test.pressure
    scale = s if residual == "relative" else 1.0

    def res(x):
        return ((x[1] / b + x[2]) * z ** x[0] - s) / scale

    x0 = generic_start(test)
    ref = least_squares(res, x0, method="lm", x_scale="jac", xtol=1e-15, ftol=1e-15,
                        gtol=1e-15, max_nfev=100000)
    r = jaxsus.fit_nls(test, x0=x0, residual=residual)
    assert r.info["converged"]
    # documented 1e-6; reached 3e-9 to 7e-8 (k_c along the flat k_c/k_phi valley), so
    # this keeps a 15x margin
    np.testing.assert_allclose(est(r), ref.x, rtol=1e-6)
    # and it is a minimum: the cost is not above scipy's (reached within 4e-15 relative)
    assert np.sum(res(est(r)) ** 2) <= np.sum(ref.fun ** 2) * (1 + 1e-13)


# ---------------------------------------------------------------------------------------
# NLS: physical iterates and an honest convergence report
# ---------------------------------------------------------------------------------------

def plates_on_law(n, radii=(0.05, 0.10), points=20):
    """Noise-free readings of sigma = (5 kN/m^(n+1) / b + 1.5 MN/m^(n+2)) z^n for ANY n
    (a `Soil` refuses n outside (0, 3); the data do not have to)."""
    z = np.tile(np.linspace(0.0025, 0.05, points), len(radii))
    b = np.repeat(radii, points)
    return jaxsus.PlateTest(b, z, (5e3 / b + 1.5e6) * z ** n)


@pytest.mark.parametrize("x0", [(2.9, 1e9, 1e6), (2.99, 1e12, 0.0), (2.999999, 1e9, -1e9)])
def test_nls_from_a_bad_start_converges_to_the_truth_or_says_it_did_not(x0):
    """The reported bug: from n near 3 and a huge k_c the old solver ran n to ~4e9 (z^n
    underflowed, the jacobian vanished) and said converged=True."""
    soil = jaxsus.get_soil("sandy_loam_15")
    r = jaxsus.fit_nls(jaxsus.synthetic_plate_test(soil), x0=x0)
    assert 0 < r.n < 3 and r.k_c >= 0 and r.k_phi >= 0
    if r.info["converged"]:
        np.testing.assert_allclose(est(r), truth(soil), rtol=1e-12)
    # and with n bounded and (k_c, k_phi) solved at every n, it does converge
    assert r.info["status"] == "converged", r.info


_CLEAN = {}


def clean_test(name):
    if name not in _CLEAN:
        _CLEAN[name] = jaxsus.synthetic_plate_test(jaxsus.get_soil(name))
    return _CLEAN[name]


@settings(max_examples=120, deadline=None, derandomize=True, database=None)
@given(name=st.sampled_from(jaxsus.soil_names()),
       n0=st.floats(min_value=1e-9, max_value=3 - 1e-9),
       k0=st.tuples(st.floats(-1e12, 1e12), st.floats(-1e12, 1e12)),
       max_iter=st.integers(min_value=1, max_value=30),
       residual=st.sampled_from(["absolute", "relative"]))
def test_nls_iterates_are_physical_and_converged_means_correct(name, n0, k0, max_iter,
                                                               residual):
    """Stopping after any number of iterations (every iterate, from any start): n strictly
    inside (0, 3), k_c, k_phi >= 0; and 'converged' only ever with the true soil."""
    soil = jaxsus.get_soil(name)
    r = jaxsus.fit_nls(clean_test(name), x0=(n0, *k0), max_iter=max_iter, residual=residual)
    assert 0 < r.n < 3 and r.k_c >= 0 and r.k_phi >= 0 and r.physical
    assert r.info["status"] in NLS_STATUSES
    assert r.info["converged"] == (r.info["status"] == "converged")
    assert r.info["converged"] or r.info["status"] == "max_iter"
    if r.info["converged"]:
        np.testing.assert_allclose(est(r), truth(soil), rtol=1e-10)


@settings(max_examples=60, deadline=None, derandomize=True, database=None)
@given(name=st.sampled_from(jaxsus.soil_names()),
       n0=st.floats(min_value=1e-9, max_value=3 - 1e-9),
       residual=st.sampled_from(["absolute", "relative"]))
def test_nls_converges_from_any_start(name, n0, residual):
    """With the default iteration limit every start in (0, 3) reaches the true soil of every
    library soil (18 soils; ill-conditioned grenville loam's k_c included, to 1e-10)."""
    r = jaxsus.fit_nls(clean_test(name), x0=n0, residual=residual)
    assert r.info["status"] == "converged", r.info
    np.testing.assert_allclose(est(r), truth(jaxsus.get_soil(name)), rtol=1e-10)


@pytest.mark.parametrize("n_data", [3.5, 3.0, -0.5, 0.0])
def test_nls_reports_n_at_bound_when_the_data_leave_0_3(n_data):
    """Data that want n >= 3 or n <= 0: the fit stops at the edge and says so."""
    r = jaxsus.fit_nls(plates_on_law(n_data))
    assert not r.info["converged"] and r.info["status"] == "n_at_bound"
    assert 0 < r.n < 3 and abs(r.n - min(max(n_data, 0.0), 3.0)) < 1e-9
    assert "NOT converged (n_at_bound" in jaxsus.format_table1(r)


def test_nls_reports_max_iter_and_a_vanishing_jacobian():
    r = jaxsus.fit_nls(clean_test("sandy_loam_15"), x0=2.9, max_iter=2)
    assert r.info["status"] == "max_iter" and not r.info["converged"]
    assert r.info["iterations"] == 2
    # every sinkage within 1e-13 of 1 m: the residual does not depend on n at all
    z = np.tile([1.0, 1.0 + 1e-13], 2)
    b = np.repeat([0.05, 0.1], 2)
    r = jaxsus.fit_nls(jaxsus.PlateTest(b, z, (5e3 / b + 1.5e6) * z ** 0.7))
    assert r.info["status"] == "jacobian_vanished" and not r.info["converged"]


def test_nls_on_the_k_c_bound_is_the_bounded_scipy_minimum():
    """Dry sand with noise: WLS gives k_c < 0 (not physical, and kept so). NLS is held to
    k_c >= 0 and ends on k_c = 0 with the minimum scipy's bounded solver finds."""
    t = jaxsus.synthetic_plate_test(jaxsus.get_soil("dry_sand"),
                                    noise=jaxsus.DEFAULT_BEVAMETER_NOISE, seed=(13, 2))
    w = jaxsus.fit_wls(t)
    assert w.k_c < 0 and not w.physical
    r = jaxsus.fit_nls(t)
    assert r.info["converged"] and r.info["at_bound"] == ["k_c"] and r.k_c == 0.0
    assert r.physical
    b, z, s = t.radius, t.sinkage, t.pressure

    def res(x):
        return (x[1] / b + x[2]) * z ** x[0] - s

    ref = least_squares(res, [w.n, 1.0, w.k_phi], bounds=([1e-9, 0, 0], [3, np.inf, np.inf]),
                        method="trf", x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    # reached: n and k_phi 1e-9, scipy's k_c 2e-12 N/m^(n+1) (its interior-point approach)
    np.testing.assert_allclose([r.n, r.k_phi], ref.x[[0, 2]], rtol=1e-7)
    assert ref.x[1] < 1e-6
    assert np.sum(res(est(r)) ** 2) <= np.sum(ref.fun ** 2) * (1 + 1e-13)
    # KKT: the cost still falls towards k_c < 0 and is stationary in k_phi
    zn = z ** r.n
    assert res(est(r)) @ (zn / b) > 0
    assert abs(res(est(r)) @ zn) < 1e-9 * np.linalg.norm(res(est(r))) * np.linalg.norm(zn)


def near_n3_test():
    """Noisy data of n = 2.99: some bootstrap resamples want n >= 3."""
    z = np.tile(np.linspace(0.005, 0.05, 10), 2)
    b = np.repeat([0.05, 0.1], 10)
    p = (5e3 / b + 1.5e6) * z ** 2.99 * (1 + 0.03 * np.random.default_rng(1).standard_normal(20))
    return jaxsus.PlateTest(b, z, p)


@pytest.mark.parametrize("case", ["near_n3", "max_iter"])
def test_bootstrap_counts_non_converged_fits_as_failed(case):
    """n_failed is exactly the resamples whose own fit_nls (same start) does not converge,
    checked one by one; their rows are NaN and stay out of the intervals."""
    if case == "near_n3":
        t, kw = near_n3_test(), {}
    else:
        t, kw = noisy_test(), {"max_iter": 4}
    point = jaxsus.fit_nls(t, **kw) if case == "near_n3" else jaxsus.fit_nls(t)
    assert point.info["converged"]
    ci, samples = jaxsus.bootstrap_ci(t, "nls", n_boot=60, seed=0, _point=point, **kw)
    idx = _bootstrap_indices(t, 60, np.random.default_rng(0))
    statuses = []
    for k in range(60):
        rk = jaxsus.PlateTest(t.radius[idx[k]], t.sinkage[idx[k]], t.pressure[idx[k]])
        statuses.append(jaxsus.fit_nls(rk, x0=point.n, **kw).info["status"])
    failed = np.array([s != "converged" for s in statuses])
    assert 0 < failed.sum() < 60
    assert ci["n_failed"] == failed.sum()
    assert sum(ci["failures"].values()) == ci["n_failed"]
    assert set(ci["failures"]) == {s for s in statuses if s != "converged"}
    np.testing.assert_array_equal(np.isnan(samples).all(axis=1), failed)
    assert np.isfinite(samples[~failed]).all()


def test_identify_many_counts_non_converged_fits_as_failed():
    soil = jaxsus.get_soil("sandy_loam_15")
    tests = [jaxsus.synthetic_plate_test(soil, noise=jaxsus.DEFAULT_BEVAMETER_NOISE,
                                         seed=(5, r)) for r in range(3)]
    tests.insert(1, plates_on_law(3.5))
    e = jaxsus.identify_many(tests, "nls")
    np.testing.assert_array_equal(e["failed"], [False, True, False, False])
    np.testing.assert_array_equal(e["converged"], ~e["failed"])
    assert list(e["status"]) == ["converged", "n_at_bound", "converged", "converged"]
    assert np.all((e["n"] > 0) & (e["n"] < 3)) and np.all(e["k_c"] >= 0)
    for m in ("wls", "ols"):  # closed forms: nothing to fail on finite data
        assert not jaxsus.identify_many(tests, m)["failed"].any()


# ---------------------------------------------------------------------------------------
# Bootstrap
# ---------------------------------------------------------------------------------------

def test_bootstrap_resamples_within_plates():
    test = noisy_test(n_points=9)
    idx = _bootstrap_indices(test, 50, np.random.default_rng(0))
    assert idx.shape == (50, test.n_readings)
    radii = test.radius[idx]
    assert np.all(radii == radii[0])  # every resample keeps the plate of each column
    for j in range(test.n_plates):
        assert np.sum(radii[0] == test.plate_radii[j]) == np.sum(test.plate_index == j)


@pytest.mark.parametrize("method", ["wls", "nls"])
def test_bootstrap_ci_reproducible(method):
    test = noisy_test()
    a = jaxsus.identify(test, method, bootstrap=200, seed=5)
    b = jaxsus.identify(test, method, bootstrap=200, seed=5)
    c = jaxsus.identify(test, method, bootstrap=200, seed=6)
    for k in ("n", "k_c", "k_phi"):
        assert a.ci[k] == b.ci[k]
        assert a.ci[k] != c.ci[k]
        lo, hi = a.ci[k]
        assert lo < getattr(a, k) < hi
    assert a.samples.shape == (200, 3)
    assert a.ci["n_failed"] == 0


def test_bootstrap_coverage():
    """Percentile CIs from within-plate resampling cover the true n and k_phi about as
    often as stated (small-sample percentile intervals undercover a little)."""
    soil = jaxsus.get_soil("sandy_loam_11")
    hits = np.zeros(3)
    R = 80
    for r in range(R):
        t = jaxsus.synthetic_plate_test(soil, noise=jaxsus.BevameterNoise(abs_pa=2000.0),
                                        seed=(11, r))
        ci, _ = jaxsus.bootstrap_ci(t, "wls", n_boot=300, seed=r, level=0.9)
        for i, (k, v) in enumerate(zip(("n", "k_c", "k_phi"), truth(soil))):
            hits[i] += ci[k][0] <= v <= ci[k][1]
    cover = hits / R
    assert np.all(cover >= 0.75), cover
    assert np.all(cover <= 0.99), cover


# ---------------------------------------------------------------------------------------
# Monte Carlo: bias and spread of WLS, OLS, NLS (the paper's claim)
# ---------------------------------------------------------------------------------------

def mc(noise, z_max, reps=300, seed=0, name="sandy_loam_15"):
    soil = jaxsus.get_soil(name)
    tests = [jaxsus.synthetic_plate_test(soil, z_max=z_max, noise=noise, seed=(seed, r))
             for r in range(reps)]
    out = {}
    for m in ("wls", "ols", "nls"):
        e = jaxsus.identify_many(tests, m)
        rel = np.stack([e["n"], e["k_c"], e["k_phi"]], 1) / truth(soil) - 1
        out[m] = {"bias": rel.mean(0), "rmse": np.sqrt((rel ** 2).mean(0))}
        if m == "nls":
            assert e["converged"].all()
    return out


def test_monte_carlo_absolute_noise_low_pressure_wls_beats_ols():
    """Additive pressure noise, readings 8-65 kPa: var(ln sigma) ~ (s/sigma)^2, so the
    paper's W_i = sigma_i^2 is the right weighting; OLS's RMSE is about twice WLS's."""
    r = mc(jaxsus.BevameterNoise(abs_pa=1000.0), z_max=0.01, seed=1)
    assert np.all(r["wls"]["rmse"] < 0.75 * r["ols"]["rmse"])
    # NLS (the ML fit for this noise) is as good as WLS, and neither is biased beyond
    # a fraction of its spread
    np.testing.assert_allclose(r["nls"]["rmse"], r["wls"]["rmse"], rtol=0.15)
    for m in ("wls", "nls"):
        assert abs(r[m]["bias"][0]) < 0.005  # n within 0.5 %


def test_monte_carlo_relative_noise_ols_beats_wls():
    """Multiplicative (relative) noise: ln sigma has constant variance, OLS is the right
    weighting and the paper's W_i = sigma_i^2 only overweights the deep readings."""
    r = mc(jaxsus.BevameterNoise(rel=0.03), z_max=0.05, seed=2)
    assert r["ols"]["rmse"][0] < 0.75 * r["wls"]["rmse"][0]
    assert r["ols"]["rmse"][2] < 0.85 * r["wls"]["rmse"][2]


def test_identify_many_matches_single_fits():
    soil = jaxsus.get_soil("sandy_loam_15")
    tests = [jaxsus.synthetic_plate_test(soil, noise=jaxsus.BevameterNoise(abs_pa=6e3),
                                         z_max=0.01, seed=(4, r)) for r in range(6)]
    assert len({t.n_readings for t in tests}) > 1  # some readings dropped: padding used
    for m in ("wls", "ols", "nls"):
        e = jaxsus.identify_many(tests, m)
        assert not e["failed"].any()
        for k, t in enumerate(tests):
            r = jaxsus.identify(t, m)
            # padded and masked against one test alone: reached 1e-12 (OLS), 100x margin
            np.testing.assert_allclose([e["n"][k], e["k_c"][k], e["k_phi"][k]], est(r),
                                       rtol=1e-10)


# ---------------------------------------------------------------------------------------
# Synthetic Bevameter
# ---------------------------------------------------------------------------------------

def test_synthetic_noise_free_is_the_bekker_law():
    soil = jaxsus.get_soil("clayey_soil_55")
    t = jaxsus.synthetic_plate_test(soil, (0.06, 0.09), z_max=0.04, n_points=8)
    z = np.linspace(0.005, 0.04, 8)
    np.testing.assert_array_equal(t.radius, np.repeat([0.06, 0.09], 8))
    np.testing.assert_allclose(t.sinkage, np.tile(z, 2), rtol=1e-15)
    expect = (16030.0 / t.radius + 1262530.0) * t.sinkage ** 0.7
    # the same arithmetic: equal to the last bit here; 1e-15 allows a few ulps of pow
    np.testing.assert_allclose(t.pressure, expect, rtol=1e-15)


@pytest.mark.parametrize("field,value", [("rel", 0.05), ("abs_pa", 800.0), ("sinkage_m", 3e-4)])
def test_synthetic_noise_levels(field, value):
    soil = jaxsus.get_soil("lete_sand")
    noise = jaxsus.BevameterNoise(**{field: value})
    clean = jaxsus.synthetic_plate_test(soil, n_points=4000, z_min=0.01)
    t = jaxsus.synthetic_plate_test(soil, n_points=4000, z_min=0.01, noise=noise, seed=3)
    assert t.n_readings == clean.n_readings
    if field == "rel":
        dev = t.pressure / clean.pressure - 1
    elif field == "abs_pa":
        dev = t.pressure - clean.pressure
    else:
        dev = t.sinkage - clean.sinkage
        np.testing.assert_array_equal(t.pressure, clean.pressure)  # true pressure, noisy z
    assert np.std(dev) == pytest.approx(value, rel=0.04)  # 8000 draws: SE ~ 0.8 %
    assert abs(np.mean(dev)) < 4 * value / math.sqrt(len(dev))


def test_synthetic_seeds_and_drops():
    soil = jaxsus.get_soil("sandy_loam_15")
    noise = jaxsus.BevameterNoise(abs_pa=30e3)  # larger than the shallow pressures
    a = jaxsus.synthetic_plate_test(soil, noise=noise, seed=(9, 4))
    b = jaxsus.synthetic_plate_test(soil, noise=noise, seed=(9, 4))
    c = jaxsus.synthetic_plate_test(soil, noise=noise, seed=(9, 5))
    np.testing.assert_array_equal(a.pressure, b.pressure)
    assert not np.array_equal(a.pressure[:5], c.pressure[:5])
    assert a.meta["dropped"] > 0 and a.n_readings == 40 - a.meta["dropped"]
    assert np.all(a.pressure > 0) and np.all(a.sinkage > 0)


# ---------------------------------------------------------------------------------------
# Data format and bad input
# ---------------------------------------------------------------------------------------

def write(tmp_path, text, name="t.csv"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


GOOD = ("plate_radius_m,sinkage_m,pressure_pa\n"
        "0.05,0.01,60000\n0.05,0.02,95000\n0.1,0.01,58000\n0.1,0.02,91000\n")


def test_csv_round_trip_exact(tmp_path):
    t = noisy_test()
    p = str(tmp_path / "x.csv")
    jaxsus.write_plate_test(t, p, comment="two\nlines")
    u = jaxsus.read_plate_test(p)
    for f in ("radius", "sinkage", "pressure"):
        np.testing.assert_array_equal(getattr(u, f), getattr(t, f))


def test_csv_column_order_comments_extra_columns(tmp_path):
    p = write(tmp_path, "# comment\n\npressure_pa, plate_radius_m ,sinkage_m,note\n"
                        "60000,0.05,0.01,a\n95000,0.05,0.02,b\n58000,0.1,0.01,c\n91000,0.1,0.02,d\n")
    t = jaxsus.read_plate_test(p)
    np.testing.assert_array_equal(t.plate_radii, [0.05, 0.1])
    np.testing.assert_array_equal(t.pressure, [60000, 95000, 58000, 91000])


@pytest.mark.parametrize("text,needles", [
    ("plate_radius_m,sinkage_m\n0.05,0.01\n", ["pressure_pa", "lacks column"]),
    ("radius,z,p\n0.05,0.01,1\n", ["plate_radius_m", "sinkage_m", "pressure_pa"]),
    ("plate_radius_m,sinkage_m,pressure_pa\n0.05,0.01,60000\n0.05,0.02,95000\n",
     ["plate_radius_m", "at least 2 distinct plate radii"]),
    (GOOD.replace("0.1,0.01,58000", "0.1,-0.01,58000"), ["sinkage_m", "(0, inf)", "line 4"]),
    (GOOD.replace("0.1,0.01,58000", "0.1,0,58000"), ["sinkage_m", "(0, inf)"]),
    (GOOD.replace("0.05,0.02,95000", "0.05,0.02,-5"), ["pressure_pa", "(0, inf)", "line 3"]),
    (GOOD.replace("0.05,0.02,95000", "0.05,0.02,0"), ["pressure_pa", "(0, inf)"]),
    (GOOD.replace("0.05,0.02,95000", "0.05,0.02,nan"), ["pressure_pa", "nan", "finite"]),
    (GOOD.replace("0.05,0.02,95000", "0.05,NaN,95000"), ["sinkage_m", "finite"]),
    (GOOD.replace("0.05,0.02,95000", "0.05,0.02,inf"), ["pressure_pa", "finite"]),
    (GOOD.replace("0.1,0.02,91000", "0,0.02,91000"), ["plate_radius_m", "(0, inf)"]),
    (GOOD.replace("0.1,0.02,91000", "0.1,0.02,abc"), ["pressure_pa", "not a number", "line 5"]),
    (GOOD.replace("0.1,0.02,91000", "0.1,0.02"), ["line 5", "field"]),
    (GOOD.replace("0.1,0.02,91000", "0.1,0.01,91000"), ["radius 0.1 m", "sinkage_m", "2 distinct"]),
    ("", ["empty"]),
    ("# only a comment\n", ["empty"]),
    ("plate_radius_m,sinkage_m,pressure_pa\n", ["no readings"]),
])
def test_bad_csv(tmp_path, text, needles):
    p = write(tmp_path, text)
    with pytest.raises(JaxsusError) as e:
        jaxsus.read_plate_test(p)
    for s in needles:
        assert s in str(e.value), (s, str(e.value))


def test_missing_file():
    with pytest.raises(JaxsusError, match="not found"):
        jaxsus.read_plate_test("/nonexistent/x.csv")


@pytest.mark.parametrize("call,needle", [
    (lambda t: jaxsus.identify(t, "gauss"), "wls, ols, nls"),
    (lambda t: jaxsus.identify(t, bootstrap=1), r"\[2, inf\)"),
    (lambda t: jaxsus.identify(t, bootstrap=10, level=1.5), r"\(0, 1\)"),
    (lambda t: jaxsus.identify(t, "wls", residual="absolute"), "only to method 'nls'"),
    (lambda t: jaxsus.fit_nls(t, residual="squared"), "'absolute' or 'relative'"),
    (lambda t: jaxsus.fit_nls(t, x0=[1.0, 2.0]), "x0"),
    (lambda t: jaxsus.fit_nls(t, x0=[3.0, 0.0, 1e6]), r"x0: n must be in \(0, 3\)"),
    (lambda t: jaxsus.fit_nls(t, max_iter=0), "max_iter"),
    (lambda t: jaxsus.fit_wls("file.csv"), "PlateTest"),
    (lambda t: jaxsus.identify_many([t, jaxsus.synthetic_plate_test(jaxsus.get_soil(),
                                                                    (0.05, 0.2))]),
     "same plates"),
    (lambda t: jaxsus.BevameterNoise(rel=-0.1), r"rel must be in \[0, inf\)"),
    (lambda t: jaxsus.BevameterNoise(abs_pa=float("nan")), "abs_pa"),
    (lambda t: jaxsus.synthetic_plate_test(jaxsus.get_soil(), (0.05,)), "at least 2"),
    (lambda t: jaxsus.synthetic_plate_test(jaxsus.get_soil(), (0.05, -0.1)), r"\(0, inf\) m"),
    (lambda t: jaxsus.synthetic_plate_test(jaxsus.get_soil(), n_points=1), "n_points"),
    (lambda t: jaxsus.synthetic_plate_test(jaxsus.get_soil(), z_max=-1), "z_max"),
    (lambda t: jaxsus.PlateTest([0.05, 0.1], [0.01], [1.0, 2.0]), "same length"),
])
def test_bad_api_input(call, needle):
    t = noisy_test()
    with pytest.raises(JaxsusError, match=needle):
        call(t)


def test_identified_soil_to_simulator_and_unphysical_result():
    soil = jaxsus.get_soil("sandy_loam_11")
    r = jaxsus.fit_wls(jaxsus.synthetic_plate_test(soil))
    s = r.soil("id")
    veh = jaxsus.Vehicle()
    # the soil round trip: requirement 1e-8 (noise-free recovery); reached 1.6e-15
    assert float(jaxsus.static_sinkage(veh, s)) == pytest.approx(
        float(jaxsus.static_sinkage(veh, soil)), rel=1e-13)
    # dry sand (kappa_c ~ 300) with heavy noise: k_c comes out negative in some replicates
    bad = None
    for k in range(50):
        t = jaxsus.synthetic_plate_test(jaxsus.get_soil("dry_sand"),
                                        noise=jaxsus.DEFAULT_BEVAMETER_NOISE, seed=(13, k))
        rr = jaxsus.fit_wls(t)
        if rr.k_c < 0:
            bad = rr
            break
    assert bad is not None and not bad.physical
    with pytest.raises(JaxsusError, match=r"k_c .* \(valid \[0, inf\)\)"):
        bad.soil()


# ---------------------------------------------------------------------------------------
# CLI: through the one entry point, `jaxsus.cli.main(argv)`
# ---------------------------------------------------------------------------------------

def cli(argv, capsys):
    """`jaxsus ARGV...` in-process: (exit code, stdout, stderr)."""
    rc = _cli_main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_cli_identify_example_table1_and_fig2(tmp_path, capsys):
    png = str(tmp_path / "fig2.png")
    rc, out, err = cli(["identify", EXAMPLE, "--plot", png], capsys)
    assert rc == 0, err
    assert "Table 1. Identification results of Bekker model parameters" in out
    for s in ("kN/m^(n+1)", "kN/m^(n+2)", "WLS", "plate 1: radius 50 mm"):
        assert s in out
    row = {ln.split()[0]: float(ln.split()[1]) for ln in out.splitlines()
           if ln.strip().split(" ")[0] in ("n", "k_c", "k_phi")}
    # the example is sandy loam 15 % with noise: close to n 0.7, k_phi 1515 kN/m^(n+2)
    assert row["n"] == pytest.approx(0.7, abs=0.03)
    assert row["k_phi"] == pytest.approx(1515.04, rel=0.1)
    # jaxsus/identification/report.py: 6.4 x 4.6 in at 130 dpi, plates in C0 and C3.
    assert_drawn_png(png, figsize=(6.4, 4.6), dpi=130, colours=("tab:blue", "tab:red"))


@pytest.mark.parametrize("method", ["wls", "ols", "nls"])
def test_cli_json_loads_as_soil(tmp_path, capsys, method):
    csv_path = str(tmp_path / "clean.csv")
    rc, out, _ = cli(["soil-test", "--soil", "lete_sand", "--out", csv_path, "--noise", "none"],
                     capsys)
    assert rc == 0 and "wrote" in out
    rc, out, _ = cli(["identify", csv_path, "--method", method, "--json"], capsys)
    assert rc == 0
    d = json.loads(out)
    assert d["method"] == method and {"n", "k_c", "k_phi", "name"} <= set(d)
    if method == "nls":
        assert d["solver"]["converged"] and d["solver"]["status"] == "converged"
    p = tmp_path / "soil.json"
    p.write_text(out)
    soil = jaxsus.load_soil(str(p))
    # requirement 1e-8 (noise-free recovery, through JSON's exact float repr)
    np.testing.assert_allclose(truth(soil), truth(jaxsus.get_soil("lete_sand")),
                               rtol=NOISE_FREE_RTOL[method])


def test_cli_bootstrap_json_and_out(tmp_path, capsys):
    outp = str(tmp_path / "id.json")
    rc, out, _ = cli(["identify", EXAMPLE, "--bootstrap", "100", "--seed", "3", "--json",
                      "--out", outp, "--name", "field"], capsys)
    assert rc == 0
    d = json.loads(out)
    assert d["name"] == "field" and d["ci"]["n_boot"] == 100 and d["ci"]["seed"] == 3
    for k in ("n", "k_c", "k_phi"):
        lo, hi = d["ci"][k]
        assert lo < d[k] < hi
    assert json.load(open(outp)) == d
    assert jaxsus.load_soil(outp).name == "field"


def test_cli_soil_test_noise_and_seed(tmp_path, capsys):
    a, b = str(tmp_path / "a.csv"), str(tmp_path / "b.csv")
    for p in (a, b):
        rc, _, _ = cli(["soil-test", "--soil", "sandy_loam_11", "--out", p, "--noise",
                        "rel=0.01", "abs=200", "sinkage=1e-4", "--seed", "4", "--radii",
                        "0.04", "0.08", "0.12", "--points", "10", "--z-max", "0.03"], capsys)
        assert rc == 0
    assert open(a).read() == open(b).read()
    t = jaxsus.read_plate_test(a)
    assert t.n_plates == 3 and t.n_readings == 30
    assert t.sinkage.max() < 0.031


# lete_sand from Wong Table 2.3, written out here: n, k_c N/m^(n+1), k_phi N/m^(n+2)
LETE = (0.79, 102e3, 5301e3)


def soil_test_readings(tmp_path, capsys, noise, points=2000):
    """`jaxsus soil-test` of lete sand, plates 50/100 mm, `points` per plate; returns the
    readings and the true (noise-free) sinkage grid and pressure they were taken at."""
    out = tmp_path / f"noise_{'_'.join(noise).replace('=', '')}.csv"
    rc, _, err = cli(["soil-test", "--soil", "lete_sand", "--out", out, "--points", points,
                      "--z-max", "0.05", "--seed", "11", "--noise", *noise], capsys)
    assert rc == 0, err
    t = jaxsus.read_plate_test(str(out))
    assert t.n_readings == 2 * points  # nothing dropped: the shallowest reading is ~1.7 kPa
    n, kc, kp = LETE
    z_true = np.tile(np.linspace(0.05 / points, 0.05, points), 2)
    return t, z_true, (kc / t.radius + kp) * z_true ** n


def test_cli_soil_test_noise_none_is_exactly_the_bekker_law(tmp_path, capsys):
    t, z_true, p_true = soil_test_readings(tmp_path, capsys, ["none"], points=50)
    np.testing.assert_array_equal(t.radius, np.repeat([0.05, 0.1], 50))
    np.testing.assert_allclose(t.sinkage, z_true, rtol=1e-15)
    np.testing.assert_allclose(t.pressure, p_true, rtol=1e-14)  # a few ulps of pow


@pytest.mark.parametrize("spec,sd", [(["rel=0.05"], 0.05), (["abs=100"], 100.0),
                                     (["sinkage=1e-6"], 1e-6)])
def test_cli_soil_test_noise_spec_sets_the_noise(tmp_path, capsys, spec, sd):
    """Each --noise key adds noise of the stated sd to its own quantity and nothing else:
    relative pressure residuals, absolute ones in Pa, sinkage deviations in m."""
    t, z_true, p_true = soil_test_readings(tmp_path, capsys, spec)
    key = spec[0].split("=")[0]
    if key == "sinkage":
        dev = t.sinkage - z_true
        np.testing.assert_allclose(t.pressure, p_true, rtol=1e-14)  # pressure at the true z
    else:
        np.testing.assert_allclose(t.sinkage, z_true, rtol=1e-15)
        dev = t.pressure / p_true - 1 if key == "rel" else t.pressure - p_true
    # 4000 draws: the sd estimate has a relative standard error of 1/sqrt(8000) = 1.1 %
    assert np.std(dev) == pytest.approx(sd, rel=0.05)
    assert abs(np.mean(dev)) < 4 * sd / math.sqrt(len(dev))


@pytest.mark.parametrize("argv,needle", [
    (["identify", "/nonexistent.csv"], "not found"),
    (["identify", "BAD", "--bootstrap", "1"], "[2, inf)"),
    (["soil-test", "--soil", "moon_dust", "--out", "OUT"], "unknown soil"),
    (["soil-test", "--out", "OUT", "--noise", "rel=-1"], "rel must be in [0, inf)"),
    (["soil-test", "--out", "OUT", "--noise", "loud"], "key=value"),
    (["soil-test", "--out", "OUT", "--noise", "abs=x"], "not a number"),
    (["soil-test", "--out", "OUT", "--radii", "0.1"], "at least 2 distinct"),
    (["soil-test", "--out", "FILE/x.csv"], "cannot create the folder"),
    (["identify", "GOOD", "--out", "FILE/soil.json"], "cannot create the folder"),
    (["identify", "GOOD", "--plot", "FILE/fig.png"], "cannot create the folder"),
])
def test_cli_errors_exit_2_without_traceback(tmp_path, capsys, argv, needle):
    bad = write(tmp_path, GOOD.replace("0.05,0.02,95000", "0.05,0.02,-1"))
    good = write(tmp_path, GOOD, "good.csv")
    a_file = write(tmp_path, "not a folder", "a_file")
    subst = {"BAD": bad, "GOOD": good, "OUT": str(tmp_path / "o.csv")}
    argv = [subst.get(a, a.replace("FILE", a_file)) for a in argv]
    rc, out, err = cli(argv, capsys)
    assert rc == 2
    assert err.startswith("jaxsus: error: ") and needle in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_cli_warns_when_nls_does_not_converge(tmp_path, capsys):
    p = str(tmp_path / "steep.csv")
    jaxsus.write_plate_test(plates_on_law(3.5), p)
    rc, out, err = cli(["identify", p, "--method", "nls"], capsys)
    assert rc == 0
    assert "NOT converged (n_at_bound" in out
    assert err.startswith("jaxsus: warning: Levenberg-Marquardt did not converge (n_at_bound")


def test_cli_bad_csv_names_column(tmp_path, capsys):
    rc, _, err = cli(["identify", write(tmp_path, GOOD.replace("0.05,0.02,95000", "0.05,0.02,0"))],
                     capsys)
    assert rc == 2 and "pressure_pa" in err and "(0, inf)" in err


def test_cli_argparse_rejects_unknown_method(capsys):
    with pytest.raises(SystemExit) as e:
        cli(["identify", EXAMPLE, "--method", "gauss"], capsys)
    assert e.value.code == 2


# ---------------------------------------------------------------------------------------
# Output files: a missing parent folder is created, for every writer
# ---------------------------------------------------------------------------------------

def test_outputs_go_into_folders_that_do_not_exist_yet(tmp_path, capsys):
    csv_out = tmp_path / "new" / "plates" / "p.csv"
    rc, out, err = cli(["soil-test", "--soil", "lete_sand", "--out", csv_out, "--noise",
                        "rel=0.02"], capsys)
    assert rc == 0, err
    assert jaxsus.read_plate_test(str(csv_out)).n_readings == 40
    soil_out, png_out = tmp_path / "a" / "b" / "soil.json", tmp_path / "c" / "d" / "fig.png"
    rc, out, err = cli(["identify", csv_out, "--out", soil_out, "--plot", png_out], capsys)
    assert rc == 0, err
    assert jaxsus.load_soil(str(soil_out)).name == "p_wls"
    assert_drawn_png(png_out, figsize=(6.4, 4.6), dpi=130, colours=("tab:blue", "tab:red"))
    # the library writers follow the same rule
    t = jaxsus.read_plate_test(str(csv_out))
    jaxsus.write_plate_test(t, str(tmp_path / "e" / "f" / "p.csv"))
    np.testing.assert_array_equal(jaxsus.read_plate_test(str(tmp_path / "e" / "f" / "p.csv"))
                                  .pressure, t.pressure)
    jaxsus.plot_identification(t, jaxsus.fit_wls(t), str(tmp_path / "g" / "h" / "fig.png"))
    assert_drawn_png(tmp_path / "g" / "h" / "fig.png", figsize=(6.4, 4.6), dpi=130,
                     colours=("tab:blue", "tab:red"))


def test_figures_use_the_object_oriented_matplotlib_api(tmp_path):
    """plot_identification and the estimator study draw on a Figure with the Agg canvas:
    no pyplot (no global figure state, no backend switch)."""
    code = ("import sys, jaxsus\n"
            f"t = jaxsus.read_plate_test({EXAMPLE!r})\n"
            f"jaxsus.plot_identification(t, jaxsus.fit_wls(t), {str(tmp_path / 'f.png')!r})\n"
            "assert 'matplotlib.pyplot' not in sys.modules, 'pyplot was imported'\n")
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)
    for path in ("jaxsus/identification/report.py", "experiments/soil_identification_study.py"):
        with open(os.path.join(ROOT, path)) as fh:
            src = fh.read()
        for needle in ("matplotlib.pyplot", "import pyplot", "matplotlib.use("):
            assert needle not in src, (path, needle)
        assert "FigureCanvasAgg" in src, path


# ---------------------------------------------------------------------------------------
# The shipped example
# ---------------------------------------------------------------------------------------

def test_shipped_example_regenerates_byte_for_byte(tmp_path):
    """Reproducibility, not correctness: jaxsus/data/make_plate_test_example.py still writes
    exactly the shipped jaxsus/data/plate_test_example.csv (same generator, seed and format).
    Its correctness is `test_shipped_example_follows_its_soil_within_the_noise_model`."""
    out = str(tmp_path / "ex.csv")
    subprocess.run([sys.executable, os.path.join(ROOT, "jaxsus", "data",
                                                  "make_plate_test_example.py"),
                    "--out", out], check=True, capture_output=True)
    assert open(out).read() == open(EXAMPLE).read()


def test_shipped_example_follows_its_soil_within_the_noise_model():
    """The shipped readings are the Bekker law of the soil they name (sandy loam 15 %,
    Wong Table 2.3, written out here) at the stated sinkage grid, plus noise consistent
    with the stated model: z_meas - z ~ N(0, (0.2 mm)^2) and sigma_meas - sigma ~
    N(0, (0.02 sigma)^2 + (1 kPa)^2). Each sum of squares of standardised residuals is
    chi-square with 40 degrees of freedom; a plate size taken as the diameter instead of
    the radius gives 126 for the pressures, far outside the 99.9 % band [16.9, 76.1]."""
    with open(EXAMPLE) as fh:
        header = "".join(ln for ln in fh if ln.startswith("#"))
    for s in ("soil sandy_loam_15: n = 0.7, k_c = 5270 N/m^(n+1), k_phi = 1.51504e+06",
              "0.02^2", "(1000 Pa)^2", "(0.0002 m)^2", "0.0025..0.05 m", "0 reading(s) dropped"):
        assert s in header, s
    n, k_c, k_phi = 0.7, 5270.0, 1515040.0
    t = jaxsus.read_plate_test(EXAMPLE)
    np.testing.assert_array_equal(t.radius, np.repeat([0.05, 0.10], 20))
    z_true = np.tile(np.linspace(0.0025, 0.05, 20), 2)
    sigma = (k_c / t.radius + k_phi) * z_true ** n
    band = chi2.ppf([0.0005, 0.9995], 40)
    for u in ((t.sinkage - z_true) / 2e-4,
              (t.pressure - sigma) / np.sqrt((0.02 * sigma) ** 2 + 1000.0 ** 2)):
        assert band[0] < np.sum(u ** 2) < band[1]
        assert abs(np.mean(u)) < 3.5 / math.sqrt(40)
