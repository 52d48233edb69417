"""The frequency response with soil memory (docs/rut-soil.md, "Frequency response with
memory"): the quarter car on a `RutTerrain`, its soil impedance against closed forms written
out here (the steady first pass solved independently with scipy's brentq), its limits
against the memoryless linearisation, its wheel-hop peaks against the published reference
and against a sine dwell of the simulated rut soil (one batch of three 1 s roads: about
15 s cold, most of it the rut step's compile; the file about 30 s cold).

float64 (conftest). Every model is at 20 m/s except one, so the few compiled programs
(memory on, memory off, the very fast roll) compile once; the unloading stiffness is an
array leaf, so changing it compiles nothing.
"""

import math

import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.special import beta as beta_fn

import jaxsus
from jaxsus import frf

W_S = (420.0 + 55.0) * 9.81  # static wheel load, N
B_W, D_W = 0.30, 0.90  # tire width, diameter, m
N, K_C, K_PHI = 0.7, 5.27e3, 1515.04e3  # sandy loam 15 % (Wong), SI
V = 20.0  # m/s
F_HZ = np.geomspace(0.5, 30.0, 300)


def _rut_model(k_0=4e8, speed=V, memory=True):
    rut = jaxsus.RutSoil(k_0=k_0)
    return jaxsus.Model(terrain=jaxsus.RutTerrain(rut=rut, speed=speed, dt=1e-3, memory=memory))


def _closed_forms(k_0=4e8):
    """k_w, the steady first pass z1 (g(z) (1 + R(z)) = W_s), p0, k_u, delta_e, x_r."""
    Bn = beta_fn(N + 1, 0.5)
    k_w = 2 * (3 - N) / (3 * Bn) * (K_C / B_W + K_PHI)
    C = B_W * (3 - N) * (K_C / B_W + K_PHI) * math.sqrt(D_W) / 3  # g(z) = C z^(n+1/2)

    def excess(z):
        R = 4 / (3 * Bn) * math.sqrt(k_w * z**N / k_0 / z)
        return C * z ** (N + 0.5) * (1 + R) - W_S

    z1 = brentq(excess, 1e-4, 0.1, xtol=1e-15)
    p0 = k_w * z1**N
    delta_e = p0 / k_0
    return {"k_w": k_w, "z1": z1, "p0": p0, "k_u": k_0, "delta_e": delta_e,
            "x_r": math.sqrt(D_W * delta_e), "g_slope": (N + 0.5) * C * z1 ** (N - 0.5)}


def test_impedance_is_built_on_the_steady_first_pass():
    cf = _closed_forms()
    s = frf.soil_impedance(_rut_model())
    for key, got in (("z1", s.z1), ("k_w", s.k_w), ("x_r", s.x_r), ("g_slope", s.g_slope)):
        assert float(got) == pytest.approx(cf[key], rel=1e-10), key
    assert float(s.z1) == pytest.approx(26.240e-3, abs=1e-6)  # the published first pass


def test_small_frequency_limit_is_a_spring_and_a_damper():
    """dW_rear/dz(j w) -> b n k_w z1^(n-1) x_r + j w c for w x_r / v -> 0, with
    c = b (k_u - n k_w z1^(n-1)) x_r^2 / (2 v), i.e. b D p0 / (2 v) (1 - n k_w z1^(n-1)/k_u):
    the published c_eq = b D p0 / (2 v) drops that 0.8 % correction."""
    cf = _closed_forms()
    s = frf.soil_impedance(_rut_model())
    elastic = N * cf["k_w"] * cf["z1"] ** (N - 1)
    spring = B_W * elastic * cf["x_r"]
    c_exact = B_W * (cf["k_u"] - elastic) * cf["x_r"] ** 2 / (2 * V)
    c_eq = B_W * D_W * cf["p0"] / (2 * V)
    for f in (1e-4, 1e-3):  # Hz: the next terms are O((w x_r / v)^2)
        w = 2 * math.pi * f
        rear = complex(s.rear(1j * w))
        assert rear.real == pytest.approx(spring, rel=1e-8)
        assert rear.imag / w == pytest.approx(c_exact, rel=1e-6)
    assert float(s.spring) == pytest.approx(spring, rel=1e-10)
    assert float(s.damper) == pytest.approx(c_exact, rel=1e-10)
    assert c_exact == pytest.approx(c_eq * (1 - elastic / cf["k_u"]), rel=1e-10)
    assert c_exact == pytest.approx(c_eq, rel=1e-2)
    assert c_eq == pytest.approx(849.0, abs=1.0)  # the published 849 N s/m at 20 m/s
    # and the full kernel (1 - exp(-a)) / a at a = j w x_r / v, written out here
    w = 2 * math.pi * 8.0
    a = 1j * w * cf["x_r"] / V
    full = B_W * ((elastic - cf["k_u"]) * cf["x_r"] * (1 - np.exp(-a)) / a
                  + cf["k_u"] * cf["x_r"])
    assert complex(s.rear(1j * w)) == pytest.approx(full, rel=1e-10)


def test_memory_off_is_the_memoryless_frf():
    """RutTerrain(memory=False): K_soil = g'(z0) = (2n+1)/2 W_s / z0, the memoryless
    linearisation to rounding (the same vector field, the contact stiffness closed per
    frequency rather than folded into A)."""
    soft = frf.linearise(jaxsus.Model(terrain=jaxsus.get_soil()))
    lin = frf.linearise(_rut_model(memory=False))
    assert isinstance(lin, frf.RutLinearisation)
    H0, H = np.asarray(soft.response(F_HZ)), np.asarray(lin.response(F_HZ))
    np.testing.assert_allclose(H, H0, rtol=1e-11)
    assert float(lin.k_eq) == pytest.approx(float(soft.k_eq), rel=1e-12)
    np.testing.assert_allclose(np.asarray(lin.matrices(0j)[0]).real, np.asarray(soft.A),
                               rtol=1e-12, atol=1e-9)
    # a controller with a road feed-through (the LQR's tire-deflection state) too
    lqr = jaxsus.LQR.design()
    soft = frf.linearise(jaxsus.Model(terrain=jaxsus.get_soil(), controller=lqr))
    rut = jaxsus.RutTerrain(rut=jaxsus.RutSoil(), speed=V, dt=1e-3, memory=False)
    lin = frf.linearise(jaxsus.Model(terrain=rut, controller=lqr))
    np.testing.assert_allclose(np.asarray(lin.response(F_HZ)), np.asarray(soft.response(F_HZ)),
                               rtol=1e-11)


def test_rigid_unloading_and_fast_rolling_is_the_memoryless_frf():
    """k_0 -> infinity and v -> infinity: the rear arc's spring (~ k_0^-1/2) and damper
    (~ 1/v) vanish and the memoryless FRF is left (also its peaks)."""
    soft = frf.linearise(jaxsus.Model(terrain=jaxsus.get_soil()))
    lin = frf.linearise(_rut_model(k_0=1e20, speed=1e7))
    np.testing.assert_allclose(np.asarray(lin.response(F_HZ)),
                               np.asarray(soft.response(F_HZ)), rtol=1e-5)


def test_rigid_unloading_alone_keeps_a_rolling_damper():
    """k_0 -> infinity at 20 m/s: the spring vanishes, but the damper b D p0 / (2 v) does not
    (it is independent of k_u): the memoryless FRF is not the limit of the rut soil's at a
    finite speed. K_soil(j w) -> g'(z0) + j w b D p0 / (2 v)."""
    s = frf.soil_impedance(_rut_model(k_0=1e20))
    z0 = float(jaxsus.sinkage(jaxsus.get_soil(), W_S, B_W, D_W))
    g0 = (N + 0.5) * W_S / z0
    w = 2 * math.pi * 8.0
    p0 = float(s.k_w) * z0**N
    K = complex(s(1j * w))
    assert K.real == pytest.approx(g0, rel=1e-6)
    assert K.imag / w == pytest.approx(B_W * D_W * p0 / (2 * V), rel=1e-6)


@pytest.mark.parametrize("k_0, f_ref, db_ref", [(4e8, 7.91, 47.94), (4e7, 8.11, 48.67)])
def test_wheel_hop_peak_at_20_m_s_is_the_published_one(k_0, f_ref, db_ref):
    """The wheel-hop peak of |a_s / z_r| on rut soil at 20 m/s against the published
    reference (two decimals: within 0.01 Hz and 0.01 dB), and the memoryless soft one
    (7.71 Hz, 48.21 dB): memory moves the peak up and, at 4e8, lowers it by 0.27 dB."""
    f = frf.frequency_grid()
    res = frf.run_frf({"rut": _rut_model(k_0=k_0), "soft": jaxsus.Model(terrain=jaxsus.get_soil())},
                      simulate_estimate=False, f_hz=f)
    pk = {k: frf.body_and_wheel_peaks(e)["wheel"] for k, e in res.items()}
    assert pk["rut"][0] == pytest.approx(f_ref, abs=0.01)
    assert pk["rut"][1] == pytest.approx(db_ref, abs=0.01)
    assert pk["soft"][0] == pytest.approx(7.71, abs=0.01)
    assert pk["soft"][1] == pytest.approx(48.21, abs=0.01)
    assert pk["rut"][0] > pk["soft"][0]
    modes = res["rut"]["lin"].modes()
    assert len(modes) == 2 and 7.0 < modes[1]["f_hz"] < 10.0
    js = frf.frf_json(res)["rut"]
    assert set(js) >= {"f_hz", "gain_db", "peaks_hz", "peaks_db"}


def test_refuses_the_half_car():
    """The half car with memory has no linearisation (its dwell is tests/test_rut_frf_half.py):
    `linearise` and `soil_impedance` say so in one line, pointing to the sine dwell."""
    model = jaxsus.Model(vehicle=jaxsus.HalfCar(), terrain=jaxsus.RutTerrain(speed=20.0))
    for fn in (frf.linearise, frf.soil_impedance):
        with pytest.raises(jaxsus.JaxsusError, match="quarter car only.*sine_dwell") as e:
            fn(model)
        assert "\n" not in str(e.value)


def test_sine_dwell_of_the_rut_simulation_agrees_with_the_linearisation():
    """Check 7: the simulated rut soil at 0.5 mm, 20 m/s, one road per frequency (1 s dwells,
    one batch) against the linearisation with memory, within 0.1 dB in 5-12 Hz (published:
    0.040 dB; ours 0.023, 0.039, 0.018 dB at 5, 8, 12 Hz)."""
    f = np.array([5.0, 8.0, 12.0])
    model = _rut_model()
    H = frf.sine_dwell(model, f, amplitude=5e-4, duration=1.0, settle=0.2)
    Hl = np.asarray(frf.linearise(model).response(f))
    err = np.abs(20 * np.log10(np.abs(H / Hl)))
    assert np.all(err < 0.1), err
    # the memoryless soil is far off at these frequencies (memory matters, the check bites)
    soft = np.asarray(frf.linearise(jaxsus.Model(terrain=jaxsus.get_soil())).response(f))
    assert np.max(np.abs(20 * np.log10(np.abs(H / soft)))) > 0.2


def test_cli_terrain_rut_json(capsys, tmp_path):
    """`jaxsus frf --terrain rut --json`: one object "rut" in the memoryless layout, its
    curve and peaks the library's, no simulated estimate."""
    import json

    from jaxsus.cli import main

    out = tmp_path / "f"
    code = main(["frf", "--terrain", "rut", "--unloading-stiffness", "4e7", "--json",
                 "--out", str(out)])
    o, err = capsys.readouterr()
    assert code == 0, err
    d = json.loads(o)
    assert list(d) == ["rut"]
    e = d["rut"]
    assert {"f_hz", "gain_db", "peaks_hz", "peaks_db", "k_eq_n_per_m", "modes"} <= set(e)
    assert e["simulated"] is None and e["soil"] == "sandy_loam_15"
    lin = frf.linearise(_rut_model(k_0=4e7))
    np.testing.assert_allclose(e["gain_db"], np.asarray(lin.gain_db(e["f_hz"])), rtol=1e-12)
    assert e["peaks_hz"][-1] == pytest.approx(8.11, abs=0.01)
    from png_check import assert_drawn_png

    assert_drawn_png(out / "frf.png", figsize=(9, 7.5), dpi=110,
                     colours=(frf.FRF_COLORS["rut"],))  # the rut soil's gain curve
