"""Property tests (hypothesis): invariants that must hold for any valid input.

Each property states its independent check: the contact equations of docs/model.md
section 2 themselves, the VIC ranges of section 4, exact file round trips, linearity of
the rigid-road quarter car, the power law of the sinkage formula, and scipy's Riccati
solution on the reference model's matrices. Every compiled function is compiled once
(fixed shapes) so each property runs in a few seconds.
"""

import math
import os
import tempfile

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sla
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import jaxsus
import reference_model as ref

EPS = float(np.finfo(np.float64).eps)
FAST = settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def log_uniform(lo, hi):
    return st.floats(math.log(lo), math.log(hi)).map(math.exp)


# --------------------------------------------------------------------------------------
# The contact solve: z_0 = f(k_t (q - z_0)) for any soil, compression and guess
# --------------------------------------------------------------------------------------
N_Q = 8


@jax.jit
def _contact(q, k_t, width, diameter, n, k_c, k_phi, guess):
    tire = jaxsus.Tire(k_t=k_t, width=width, diameter=diameter)
    soil = jaxsus.Soil(n=n, k_c=k_c, k_phi=k_phi)
    W, z = jaxsus.soft_contact(q, tire, soil, z_guess=guess)
    W_q, z_q = jaxsus.soft_contact(q, tire, soil)  # no guess (the solver's own start)
    return W, z, W_q, z_q, jaxsus.sinkage(soil, W, width, diameter)


soils = st.tuples(st.floats(0.1, 1.6),  # n
                  st.one_of(st.just(0.0), log_uniform(10.0, 2e5)),  # k_c, N/m^(n+1)
                  log_uniform(1e4, 1e7))  # k_phi, N/m^(n+2)
tires = st.tuples(log_uniform(1e5, 1e6), st.floats(0.1, 0.6), st.floats(0.4, 1.6))
compressions = st.lists(log_uniform(1e-6, 0.2), min_size=N_Q, max_size=N_Q)
absurd = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.just(0.0),
                   st.floats(-1.0, 1.0), log_uniform(1e-300, 1e-6))
guesses = st.lists(absurd, min_size=N_Q, max_size=N_Q)


@FAST
@given(soil=soils, tire=tires, q=compressions, guess=guesses)
def test_contact_solves_the_loop_for_any_soil_and_guess(soil, tire, q, guess):
    n, k_c, k_phi = soil
    k_t, b, D = tire
    q = np.sort(np.asarray(q))
    q[1] = q[0]  # a tie, and a pair one ulp apart: monotone to the last bit
    q[3] = np.nextafter(q[2], 1.0)
    out = _contact(jnp.asarray(q), k_t, b, D, n, k_c, k_phi, jnp.asarray(guess, jnp.float64))
    W, z, W_q, z_q, f_W = (np.asarray(x) for x in out)
    assert np.all(np.isfinite(W)) and np.all(np.isfinite(z))
    assert np.all(W >= 0) and np.all(z >= 0) and np.all(z <= q)
    # W = k_t (q - z_0), to round-off of the scale k_t q.
    assert np.all(np.abs(W - k_t * (q - z)) <= 4 * EPS * k_t * q), (q, W, z)
    # z_0 = f(W) (f = jaxsus.sinkage, itself checked against eq. 18 in test_contact.py):
    # the residual h(z_0) = z_0 - f(k_t (q - z_0)) is (1 + kappa) times the solver's
    # error in z_0 (it stops at 8 eps q), kappa = k_t f'(W) = z_0 / (m (q - z_0)) the
    # condition number of f through W = k_t (q - z_0). kappa is ~1 in use and unbounded
    # only as W -> 0 on soft soil (f' -> inf for n > 0.5): snow, q = 1e-6 m:
    # q - z_0 = 3e-8 q, kappa = 1.5e7. And where z_0 << q (stiff soil, tiny q) the
    # absolute 8 eps q is more than 1e-12 of z_0 (n 0.1, k_phi 1.2e6, q 1.25e-6 m:
    # z_0 = 2.4e-10 m, 1.5e-12 relative).
    m = n + 0.5
    with np.errstate(divide="ignore"):
        kappa = np.where(q > z, z / (m * (q - z)), np.inf)
    ok = np.isfinite(kappa)
    # Asserted with 8x the solver's tolerance (measured worst: 0.8 of it, 6.4 eps q).
    bound = 1e-12 * z + 64 * EPS * q * (1 + kappa)
    assert np.all(np.abs(z - f_W)[ok] <= bound[ok]), (q, z, f_W, kappa)
    # Where that amplification is small (the usual case), plainly relative 1e-12
    # (measured worst 2.1e-14).
    well = ok & ((1 + kappa) * q < 100 * z)
    np.testing.assert_allclose(z[well], f_W[well], rtol=1e-12, atol=0)
    # z_0 = q exactly (W = 0 while q > 0) only where the true W = C z^m is below one
    # rounding of q - z_0: C q^m < 16 eps k_t q.
    C = b * (3 - n) * (k_c / b + k_phi) * math.sqrt(D) / 3
    assert np.all(C * q[~ok] ** m < 16 * EPS * k_t * q[~ok])
    # The guess changes the iterations, not the answer (two answers within 8 eps q each).
    assert np.all(np.abs(z - z_q) <= 32 * EPS * q)
    # Nondecreasing in q, with slope <= 1 (dz_0/dq = k_t / r' in (0, 1]), W too.
    for zz, WW in ((z, W), (z_q, W_q)):
        dz, dq = np.diff(zz), np.diff(q)
        tol = 32 * EPS * q[1:]  # two solves, each within 8 eps q
        assert np.all(dz >= -tol), (q, zz)
        assert np.all(dz <= dq + tol), (q, zz)
        assert np.all(np.diff(WW) >= -k_t * tol), (q, WW)


@settings(max_examples=50, deadline=None)
@given(soil=soils, W=log_uniform(1e-3, 1e5), lam=log_uniform(1e-3, 1e3))
def test_sinkage_power_law(soil, W, lam):
    """f(lam W) = lam^(2/(2n+1)) f(W) (eq. 18 is a power law in W), and f(0) = 0."""
    n, k_c, k_phi = soil
    s = jaxsus.Soil(n=n, k_c=k_c, k_phi=k_phi)
    z1, z2, z0 = (float(jaxsus.sinkage(s, w, 0.3, 0.9)) for w in (W, lam * W, 0.0))
    assert z0 == 0.0 and z1 > 0
    assert z2 == pytest.approx(lam ** (2 / (2 * n + 1)) * z1, rel=1e-13)


# --------------------------------------------------------------------------------------
# VIC: the impedance always lies in its admissible ranges
# --------------------------------------------------------------------------------------
def _range(lo_min=0.0):
    # No subnormal bounds: XLA on CPU flushes them to zero (not the library's doing).
    f = lambda lo: st.floats(lo, 1e5, allow_subnormal=False)  # noqa: E731
    return st.tuples(f(lo_min), f(0.0)).map(
        lambda t: (t[0], t[0] + t[1]))


vic_params = st.fixed_dictionaries({
    "M_base": log_uniform(1.0, 1e4), "C_base": st.floats(0.0, 1e4),
    "K_base": st.floats(0.0, 1e5), "alpha": st.floats(-1e6, 1e6),
    "beta": st.floats(-1e3, 1e3), "gamma": st.floats(-1e6, 1e6),
    "lambda_": st.floats(-1e6, 1e6), "epsilon": st.floats(-1e4, 1e4),
    "delta_ref": st.floats(0.0, 0.1), "a_ref": st.floats(0.0, 20.0),
    "M_range": st.one_of(st.none(), _range(lo_min=1.0)),
    "C_range": _range(), "K_range": _range()})
magnitudes = st.one_of(st.just(0.0), st.floats(0.0, 1e3), log_uniform(1e-12, 1e150))


@settings(max_examples=50, deadline=None)
@given(params=vic_params, d=magnitudes, a=magnitudes, m_s=st.floats(50.0, 2000.0))
def test_vic_impedance_stays_in_range(params, d, a, m_s):
    vic = jaxsus.VIC(**params)
    M_d, C_d, K_d = (float(x) for x in vic.impedance(d, a, m_s))
    # docs/model.md section 4: the default M_range is [m_s, 3000] (m_s < 3000 kg here).
    M_lo, M_hi = (m_s, 3000.0) if params["M_range"] is None else params["M_range"]
    assert M_lo <= M_d <= M_hi
    assert params["C_range"][0] <= C_d <= params["C_range"][1]
    assert params["K_range"][0] <= K_d <= params["K_range"][1]


def test_vic_impedance_stays_in_range_at_float_extremes():
    # beta*a and gamma*d would both overflow to inf here (inf - inf = NaN) without the
    # controller's bound on its inputs.
    M_d, C_d, K_d = (float(x) for x in jaxsus.VIC().impedance(1e305, 1e307, 420.0))
    assert 420.0 <= M_d <= 3000.0 and 0.0 <= C_d <= 8000.0 and 0.0 <= K_d <= 30000.0


# --------------------------------------------------------------------------------------
# Road files round-trip
# --------------------------------------------------------------------------------------
finite = st.floats(allow_nan=False, allow_infinity=False)  # subnormals, -0.0, 1e308 ...
road_arrays = st.one_of(
    hnp.arrays(np.float64, st.tuples(st.integers(1, 4), st.integers(2, 12)), elements=finite),
    hnp.arrays(np.float64, st.integers(2, 12), elements=finite),  # one road, 1-D
    hnp.arrays(np.float32, st.tuples(st.integers(1, 3), st.integers(2, 6)),
               elements=st.floats(allow_nan=False, allow_infinity=False, width=32)))


@pytest.fixture(scope="module")
def road_dir():
    with tempfile.TemporaryDirectory() as d:
        yield d


@settings(max_examples=50, deadline=None)
@given(arr=road_arrays)
def test_road_files_round_trip(road_dir, arr):
    want = np.atleast_2d(arr.astype(np.float64))
    for ext in ("npy", "csv"):  # .csv is written with 17 significant digits: exact too
        p = os.path.join(road_dir, f"roads.{ext}")
        jaxsus.save_roads(p, arr)
        got = jaxsus.load_roads(p)
        assert got.dtype == np.float64 and got.shape == want.shape
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(np.signbit(got), np.signbit(want))  # -0.0 too


# --------------------------------------------------------------------------------------
# The rigid-road quarter car is linear: metrics scale with the road amplitude
# --------------------------------------------------------------------------------------
LIN_ROAD = np.asarray(jaxsus.generate_roads(3, jaxsus.iso_road("B", 20.0), 1, 600, 1e-3))
LIN_MODELS = {"passive": jaxsus.Model(terrain=jaxsus.Rigid()),
              "lqr": jaxsus.Model(terrain=jaxsus.Rigid(), controller=jaxsus.LQR.design())}


@pytest.fixture(scope="module")
def lift_off_margin():
    """Largest |a| with no lift-off: W - W_s scales with a, so W > 0 while
    |a| max|W - W_s| < W_s."""
    out = {}
    for name, model in LIN_MODELS.items():
        tr = jaxsus.simulate(model, LIN_ROAD, trajectory=True).trajectory
        W, W_s = np.asarray(tr.W), float(model.vehicle.static_load)
        out[name] = 0.9 * W_s / np.max(np.abs(W - W_s))
        assert out[name] > 1.5  # beyond the road as drawn (measured 2.6 passive, 1.75 LQR)
    return out


@pytest.mark.parametrize("name", list(LIN_MODELS))
@settings(max_examples=20, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(scale=st.one_of(st.just(0.0), st.floats(1e-6, 1.0), st.floats(-1.0, -1e-6)),
       offset=st.one_of(st.just(0.0), st.floats(-1.0, 1.0)))
def test_rigid_road_metrics_scale_with_amplitude(lift_off_margin, name, scale, offset):
    """z_r -> a z_r + c (any level c: the start is the equilibrium on z_r(0)) scales every
    deviation by a: RMS and peak metrics by |a|, power (F times a velocity) by a^2.

    Round-off: the absolute positions (level c) and the static tire deflection q_s
    (W = k_t (q_s + z_r - z_u)) carry errors of eps (|c| + q_s), against deviations of
    |a| rms(z_r): relative error ~ eps (1 + (|c| + q_s) / (|a| rms)); measured 7.7 eps
    per unit of that factor, asserted at 1e-13 (~450 eps)."""
    a = scale * lift_off_margin[name]
    model = LIN_MODELS[name]
    q_s = float(model.vehicle.static_tire_deflection)
    rms = float(np.sqrt(np.mean((LIN_ROAD - LIN_ROAD[0, 0]) ** 2)))
    base = jaxsus.simulate(model, LIN_ROAD).metrics.as_dict()
    got = jaxsus.simulate(model, a * LIN_ROAD + offset).metrics.as_dict()
    for k in jaxsus.METRIC_NAMES:
        if a == 0:  # a flat road at level c: at rest, up to round-off of the level
            # (LQR at c = 1 m: K eps c ~ 2e-11 N, a_s 1.6e-14 m/s^2 measured)
            tol = 1e-12 * (1 + abs(offset))
            if k == "rms_force":  # N: F = -K x, x off by a few eps (|c| + q_s) per entry
                K = getattr(model.controller, "K", np.zeros(4))
                tol = 100 * np.finfo(float).eps * float(np.abs(K).sum()) * (abs(offset) + q_s)
            assert abs(float(got[k][0])) <= tol, k  # measured 2.3e-12 N at c = 0.02 m
            continue
        want = (a * a if k.endswith("power") else abs(a)) * float(base[k][0])
        rel = 1e-13 * (1 + (abs(offset) + q_s) / (abs(a) * rms))
        assert float(got[k][0]) == pytest.approx(want, rel=rel, abs=0), (k, a, offset)


# --------------------------------------------------------------------------------------
# LQR for any vehicle and weights: scipy's Riccati solution on the reference matrices
# --------------------------------------------------------------------------------------
@jax.jit
def _lqr_gain(m_s, m_u, k_s, c_s, k_t, q1, q2, q3):
    veh = jaxsus.Vehicle(m_s=m_s, m_u=m_u, k_s=k_s, c_s=c_s, tire=jaxsus.Tire(k_t=k_t))
    return jaxsus.lqr_design(veh, q1, q2, q3).K


@settings(max_examples=50, deadline=None)
@given(m_s=st.floats(100.0, 2000.0), m_u=st.floats(20.0, 200.0), k_s=log_uniform(5e3, 2e5),
       c_s=log_uniform(200.0, 2e4), k_t=log_uniform(5e4, 1e6),
       q1=log_uniform(0.01, 10.0), q2=log_uniform(1.0, 1e5), q3=log_uniform(1.0, 1e5))
# found by hypothesis in a fresh clone: light, stiff car where scipy's solver loses digits
@example(m_s=100.0, m_u=20.0, k_s=float(np.exp(12.125)), c_s=float(np.exp(6.0)),
         k_t=float(np.exp(13.796875)), q1=1.0, q2=1.0, q3=1.0)
def test_lqr_matches_scipy_for_any_vehicle(m_s, m_u, k_s, c_s, k_t, q1, q2, q3):
    veh = {"m_s": m_s, "m_u": m_u, "k_s": k_s, "c_s": c_s, "k_t": k_t}
    A, B, _, _, Q, R, N = ref.lqr_matrices_ref(veh, q1, q2, q3)
    Q = 0.5 * (Q + Q.T)
    S = sla.solve_continuous_are(A, B, Q, R, s=N)
    K_ref = np.linalg.solve(R, B.T @ S + N.T)[0]
    # One Newton-Kleinman step (scipy's Lyapunov solver) polishes scipy's Riccati solution:
    # on the pinned example above scipy's K is 3.7e-7 off the 50-digit solution (mpmath),
    # the polished one 1e-10, ours 1.4e-10.
    Kr = K_ref[None, :]
    S = sla.solve_continuous_lyapunov((A - B @ Kr).T,
                                      -(Q + Kr.T @ R @ Kr - N @ Kr - Kr.T @ N.T))
    K_ref = np.linalg.solve(R, B.T @ S + N.T)[0]
    K = np.asarray(_lqr_gain(m_s, m_u, k_s, c_s, k_t, q1, q2, q3))
    # measured worst 2.0e-10 relative against the polished reference (300 random cases)
    np.testing.assert_allclose(K, K_ref, rtol=1e-8, atol=1e-10 * np.abs(K_ref).max())
    assert np.all(np.linalg.eigvals(A - B @ K[None, :]).real < 0)
