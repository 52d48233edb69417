"""Soil identification from plate-sinkage tests (issue 3): estimators, data format,
synthetic Bevameter, bootstrap and the `identify` / `soil-test` CLI.

Every check is against something independent of the code under test: the
generating soil, closed forms re-derived here, numpy.polyfit, numpy.linalg and
scipy.optimize.least_squares. Seeds are fixed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from scipy.optimize import least_squares

import jaxsus
from jaxsus import JaxsusError
from jaxsus._cli_identify import register

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXAMPLE = os.path.join(ROOT, "data", "plate_test_example.csv")

# Soils whose two-plate system (radii 50/100 mm) is well enough conditioned for the
# noise-free 1e-8 check (kappa_c up to ~300: dry sand). grenville_loam_24 (kappa_c ~ 2e4)
# is tested separately as the ill-conditioned case.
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

@pytest.mark.parametrize("name", SOILS)
@pytest.mark.parametrize("method", ["wls", "ols", "nls"])
def test_noise_free_recovery(name, method):
    soil = jaxsus.get_soil(name)
    test = jaxsus.synthetic_plate_test(soil)  # noise-free by default
    kw = {"x0": generic_start(test)} if method == "nls" else {}
    r = jaxsus.identify(test, method, **kw)
    np.testing.assert_allclose(est(r), truth(soil), rtol=1e-8, atol=0)
    if method == "nls":
        assert r.info["converged"]


@pytest.mark.parametrize("method", ["wls", "ols", "nls"])
@pytest.mark.parametrize("radii", [(0.05, 0.08, 0.12), (0.03, 0.05, 0.1, 0.15)])
def test_noise_free_recovery_more_plates(method, radii):
    soil = jaxsus.get_soil("lete_sand")
    test = jaxsus.synthetic_plate_test(soil, radii, n_points=12)
    kw = {"x0": generic_start(test)} if method == "nls" else {}
    r = jaxsus.identify(test, method, **kw)
    assert r.plate_radii == tuple(sorted(radii))
    np.testing.assert_allclose(est(r), truth(soil), rtol=1e-8, atol=0)


def test_ill_conditioned_soil_is_flagged():
    """grenville_loam_24: k_c/b is ~2e-4 of the modulus, so k_c is amplified ~2e4 times."""
    soil = jaxsus.get_soil("grenville_loam_24")
    b1, b2 = 0.05, 0.10
    e1, e2 = 60 / b1 + 5.88e6, 60 / b2 + 5.88e6
    kappa = jaxsus.plate_identifiability(soil, (b1, b2))["kappa_c"]
    assert kappa == pytest.approx(b1 * b2 * (e1 + e2) / ((b2 - b1) * 60.0), rel=1e-12)
    assert kappa > 1e4
    # noise-free, float64 still gets k_phi and n; k_c only to ~kappa * 1e-15
    r = jaxsus.fit_wls(jaxsus.synthetic_plate_test(soil))
    assert r.n == pytest.approx(1.01, rel=1e-12)
    assert r.k_phi == pytest.approx(5.88e6, rel=1e-12)
    assert r.k_c == pytest.approx(60.0, rel=1e-8)


def test_identifiability_two_plate_closed_form():
    soil = jaxsus.get_soil("sandy_loam_15")
    b1, b2, kc, kp = 0.05, 0.1, 5270.0, 1515040.0
    e1, e2 = kc / b1 + kp, kc / b2 + kp
    d = jaxsus.plate_identifiability(soil, (b1, b2))
    assert d["kappa_c"] == pytest.approx(b1 * b2 * (e1 + e2) / ((b2 - b1) * kc), rel=1e-12)
    # k_phi = (b2 e2 - b1 e1)/(b2 - b1): d k_phi / d ln e_j = +-b_j e_j / (b2 - b1)
    assert d["kappa_phi"] == pytest.approx((b1 * e1 + b2 * e2) / ((b2 - b1) * kp), rel=1e-12)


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
    np.testing.assert_allclose(r.plate_n, n_j, rtol=1e-10)
    nbar = np.mean(n_j)
    assert r.n == pytest.approx(nbar, rel=1e-10)
    K = [(Sy[j] - nbar * Sx[j]) / S0[j] for j in range(2)]  # paper: re-evaluated K_j
    np.testing.assert_allclose(r.plate_K, K, rtol=1e-12)
    b1, b2 = test.plate_radii
    e1, e2 = math.exp(K[0]), math.exp(K[1])
    assert r.k_c == pytest.approx(b1 * b2 * (e1 - e2) / (b2 - b1), rel=1e-9)
    assert r.k_phi == pytest.approx((b2 * e2 - b1 * e1) / (b2 - b1), rel=1e-9)
    # the closed form is the 2x2 solve of k_c/b_j + k_phi = e^{K_j}
    sol = np.linalg.solve([[1 / b1, 1.0], [1 / b2, 1.0]], [e1, e2])
    np.testing.assert_allclose([r.k_c, r.k_phi], sol, rtol=1e-8)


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
    assert r.n == pytest.approx(nbar, rel=1e-10)
    np.testing.assert_allclose([r.k_c, r.k_phi], [kc, kp], rtol=1e-8)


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
    np.testing.assert_allclose(est(r), ref.x, rtol=1e-6)
    # and it is a minimum: the cost is not above scipy's
    assert np.sum(res(est(r)) ** 2) <= np.sum(ref.fun ** 2) * (1 + 1e-10)


# ---------------------------------------------------------------------------------------
# Bootstrap
# ---------------------------------------------------------------------------------------

def test_bootstrap_resamples_within_plates():
    from jaxsus._identify import _bootstrap_indices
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
        for k, t in enumerate(tests):
            r = jaxsus.identify(t, m)
            np.testing.assert_allclose([e["n"][k], e["k_c"][k], e["k_phi"][k]], est(r),
                                       rtol=1e-9)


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
    np.testing.assert_allclose(t.pressure, expect, rtol=1e-13)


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
    assert float(jaxsus.static_sinkage(veh, s)) == pytest.approx(
        float(jaxsus.static_sinkage(veh, soil)), rel=1e-8)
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
# CLI (in-process, with the main CLI's error handling)
# ---------------------------------------------------------------------------------------

def cli(argv, capsys):
    parser = argparse.ArgumentParser(prog="jaxsus")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    try:
        rc = args.func(args)
    except JaxsusError as e:
        print(f"jaxsus: error: {e}", file=sys.stderr)
        rc = 2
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
    with open(png, "rb") as fh:
        assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    assert os.path.getsize(png) > 20000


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
    p = tmp_path / "soil.json"
    p.write_text(out)
    soil = jaxsus.load_soil(str(p))
    np.testing.assert_allclose(truth(soil), truth(jaxsus.get_soil("lete_sand")), rtol=1e-8)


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


@pytest.mark.parametrize("argv,needle", [
    (["identify", "/nonexistent.csv"], "not found"),
    (["identify", "BAD", "--bootstrap", "1"], "[2, inf)"),
    (["soil-test", "--soil", "moon_dust", "--out", "OUT"], "unknown soil"),
    (["soil-test", "--out", "OUT", "--noise", "rel=-1"], "rel must be in [0, inf)"),
    (["soil-test", "--out", "OUT", "--noise", "loud"], "key=value"),
    (["soil-test", "--out", "OUT", "--noise", "abs=x"], "not a number"),
    (["soil-test", "--out", "OUT", "--radii", "0.1"], "at least 2 distinct"),
    (["soil-test", "--out", "/nonexistent/dir/x.csv"], "does not exist"),
])
def test_cli_errors_exit_2_without_traceback(tmp_path, capsys, argv, needle):
    bad = write(tmp_path, GOOD.replace("0.05,0.02,95000", "0.05,0.02,-1"))
    argv = [bad if a == "BAD" else str(tmp_path / "o.csv") if a == "OUT" else a for a in argv]
    rc, out, err = cli(argv, capsys)
    assert rc == 2
    assert err.startswith("jaxsus: error: ") and needle in err
    assert "Traceback" not in err


def test_cli_bad_csv_names_column(tmp_path, capsys):
    rc, _, err = cli(["identify", write(tmp_path, GOOD.replace("0.05,0.02,95000", "0.05,0.02,0"))],
                     capsys)
    assert rc == 2 and "pressure_pa" in err and "(0, inf)" in err


def test_cli_argparse_rejects_unknown_method(capsys):
    with pytest.raises(SystemExit) as e:
        cli(["identify", EXAMPLE, "--method", "gauss"], capsys)
    assert e.value.code == 2


# ---------------------------------------------------------------------------------------
# The shipped example
# ---------------------------------------------------------------------------------------

def test_shipped_example_is_reproducible(tmp_path):
    out = str(tmp_path / "ex.csv")
    subprocess.run([sys.executable, os.path.join(ROOT, "data", "make_plate_test_example.py"),
                    "--out", out], check=True, capture_output=True)
    assert open(out).read() == open(EXAMPLE).read()
    t = jaxsus.read_plate_test(EXAMPLE)
    assert t.n_plates == 2 and t.n_readings == 40
