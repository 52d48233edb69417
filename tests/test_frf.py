"""Frequency response (docs/model.md section 11): the linearisation against closed-form
transfer functions written out here, the simulated H1 estimate against the linearisation,
and `jaxsus frf`'s files, JSON and errors."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_model as ref  # the vehicle and soil constants of docs/model.md section 7
from scipy.optimize import minimize_scalar

import jaxsus
from jaxsus import frf
from jaxsus.cli import main
from png_check import assert_drawn_png

V = ref.DEFAULT_VEHICLE
F_HZ = np.geomspace(0.2, 40.0, 400)


def _two_mass(f_hz, k_eq, m_s=V["m_s"], m_u=V["m_u"], k_s=V["k_s"], c_s=V["c_s"]):
    """a_s / z_r of the passive two-mass car on a tire (or tire + soil) spring k_eq:
    H = s^2 k_eq P / ((m_s s^2 + P)(m_u s^2 + P + k_eq) - P^2), P = c_s s + k_s."""
    s = 2j * np.pi * np.asarray(f_hz)
    P = c_s * s + k_s
    return s**2 * k_eq * P / ((m_s * s**2 + P) * (m_u * s**2 + P + k_eq) - P**2)


def _closed_loop(f_hz, k_eq, force_row, feed_zr=0.0):
    """a_s / z_r of the car with F = force_row . (z_s, v_s, z_u, v_u) + feed_zr z_r,
    from the equations of motion of docs/model.md section 2 written as x' = A x + B z_r."""
    m_s, m_u, k_s, c_s = V["m_s"], V["m_u"], V["k_s"], V["c_s"]
    susp = np.array([k_s, c_s, -k_s, -c_s])  # k_s (z_s - z_u) + c_s (v_s - v_u)
    Fr = np.asarray(force_row, dtype=float)
    A = np.zeros((4, 4))
    A[0, 1] = A[2, 3] = 1.0
    A[1] = (Fr - susp) / m_s
    A[3] = (susp - Fr) / m_u
    A[3, 2] -= k_eq / m_u  # W - W_s = k_eq (z_r - z_u)
    B = np.array([0.0, feed_zr / m_s, 0.0, (k_eq - feed_zr) / m_u])
    s = 2j * np.pi * np.asarray(f_hz)
    rhs = np.broadcast_to(B, (len(s), 4))[..., None]
    x = np.linalg.solve(s[:, None, None] * np.eye(4) - A, rhs)[..., 0]
    return x @ A[1] + B[1]


def _bekker_sinkage(W, n, k_c, k_phi, b=V["width"], D=V["diameter"]):
    """Paper eq. 18 (docs/model.md section 2.2), SI units."""
    return (3 * W / (b * (3 - n) * (k_c / b + k_phi) * math.sqrt(D))) ** (2 / (2 * n + 1))


def _k_soil(soil=ref.DEFAULT_SOIL):
    """dW/dz_0 at W_s, by a central finite difference of the sinkage formula."""
    W_s = (V["m_s"] + V["m_u"]) * ref.G
    h = 1e-4 * W_s
    dz = (_bekker_sinkage(W_s + h, **soil) - _bekker_sinkage(W_s - h, **soil)) / (2 * h)
    return 1.0 / dz


def _lin_H(model, f=F_HZ):
    return np.asarray(frf.linearise(model).response(f))


def test_rigid_road_is_the_two_mass_transfer_function():
    lin = frf.linearise(jaxsus.Model(terrain=jaxsus.Rigid()))
    assert float(lin.k_eq) == V["k_t"]
    # The Jacobian of the library's RHS is exact for this linear system: agreement to
    # rounding (measured 3e-15).
    np.testing.assert_allclose(np.asarray(lin.response(F_HZ)), _two_mass(F_HZ, V["k_t"]),
                               rtol=1e-12)


def test_soft_soil_is_the_series_spring():
    soil = jaxsus.get_soil("sandy_loam_15")
    lin = frf.linearise(jaxsus.Model(terrain=soil))
    k_soil = _k_soil()
    W_s = (V["m_s"] + V["m_u"]) * ref.G
    n = ref.DEFAULT_SOIL["n"]  # the same slope by hand: dW/dz = (2n+1)/2 W/z
    assert k_soil == pytest.approx((2 * n + 1) / 2 * W_s / _bekker_sinkage(W_s, **ref.DEFAULT_SOIL),
                                   rel=1e-7)
    k_eq = V["k_t"] * k_soil / (V["k_t"] + k_soil)
    # The finite difference has O(h^2) ~ 1e-9 relative error; measured 4e-10.
    assert float(lin.k_eq) == pytest.approx(k_eq, rel=1e-8)
    np.testing.assert_allclose(np.asarray(lin.response(F_HZ)), _two_mass(F_HZ, k_eq), rtol=1e-8)
    assert 100e3 < k_eq < 110e3  # docs/model.md section 2.4: about 106 kN/m


@pytest.mark.parametrize("terrain", ["rigid", "soft"])
def test_peaks_are_the_closed_forms_local_maxima(terrain):
    """Peaks refined from the grid against a bounded maximisation of the closed form, and
    the check values of docs/model.md section 11 at their printed precision."""
    ground = jaxsus.Rigid() if terrain == "rigid" else jaxsus.get_soil()
    model = jaxsus.Model(terrain=ground)
    f = frf.frequency_grid()
    pk_f, pk_db = frf.find_peaks(f, np.asarray(frf.linearise(model).gain_db(f)))
    k_eq = V["k_t"] if terrain == "rigid" else V["k_t"] * _k_soil() / (V["k_t"] + _k_soil())
    gain = lambda x: 20 * np.log10(abs(_two_mass(x, k_eq)))
    assert len(pk_f) == 2
    for fk, gk, (lo, hi) in zip(pk_f, pk_db, ((0.5, 4.0), (4.0, 30.0))):
        best = minimize_scalar(lambda x: -gain(x), bounds=(lo, hi), method="bounded",
                               options={"xatol": 1e-9})
        # Parabolic refinement on a 0.3 % grid: measured 2e-6 in f, 1e-9 dB.
        assert fk == pytest.approx(best.x, rel=1e-4)
        assert gk == pytest.approx(-best.fun, abs=1e-5)
    expected = {"rigid": ((1.59, 46.7), (10.8, 54.9)), "soft": ((1.42, 47.3), (7.7, 48.2))}
    for (fk, gk), (fe, ge) in zip(zip(pk_f, pk_db), expected[terrain]):
        assert round(fk, 2 if fe < 2 else 1) == fe and round(gk, 1) == ge


@pytest.mark.parametrize("terrain", ["rigid", "soft"])
def test_lqr_linearisation_is_the_closed_loop(terrain):
    """F = -K [z_s - z_u, v_s, z_u - z_r, v_u]: a state row and a road feed-through."""
    ground = jaxsus.Rigid() if terrain == "rigid" else jaxsus.get_soil()
    lqr = jaxsus.LQR.design()
    K = np.asarray(lqr.K)
    row = -np.array([K[0], K[1], K[2] - K[0], K[3]])
    k_eq = V["k_t"] if terrain == "rigid" else V["k_t"] * _k_soil() / (V["k_t"] + _k_soil())
    np.testing.assert_allclose(_lin_H(jaxsus.Model(terrain=ground, controller=lqr)),
                               _closed_loop(F_HZ, k_eq, row, feed_zr=K[2]), rtol=1e-8)


def test_vic_linearisation_is_the_impedance_at_rest():
    """With d = 0 and a = 0 the laws give M_d = M_base + gamma delta_ref, C_d = C_base +
    lambda delta_ref - epsilon a_ref, K_d = K_base; their variations multiply F_e, v_s and
    x_e, all zero at rest, so the linear force is the fixed impedance's."""
    p = ref.DEFAULT_VIC
    M_d = p["M_base"] + p["gamma"] * p["delta_ref"]  # 1000 kg
    C_d = p["C_base"] + p["lambda_"] * p["delta_ref"] - p["epsilon"] * p["a_ref"]  # 2250 N s/m
    K_d = p["K_base"]
    r = V["m_s"] / M_d
    susp = np.array([V["k_s"], V["c_s"], -V["k_s"], -V["c_s"]])
    row = (1 - r) * susp - r * np.array([K_d, C_d, 0.0, 0.0])
    for ground, k_eq in ((jaxsus.Rigid(), V["k_t"]),
                         (jaxsus.get_soil(), V["k_t"] * _k_soil() / (V["k_t"] + _k_soil()))):
        np.testing.assert_allclose(_lin_H(jaxsus.Model(terrain=ground, controller=jaxsus.VIC())),
                                   _closed_loop(F_HZ, k_eq, row), rtol=1e-8)


def test_linearisation_is_differentiable():
    """d gain / d k_s at 10 Hz by jax.grad through the Jacobian, against a central difference."""
    f0 = 10.0

    def gain(k_s):
        veh = jaxsus.Vehicle(k_s=k_s)
        return frf.linearise(jaxsus.Model(vehicle=veh, terrain=jaxsus.get_soil())).gain_db(f0)

    g = float(jax.grad(gain)(40e3))
    h = 10.0
    fd = (float(gain(40e3 + h)) - float(gain(40e3 - h))) / (2 * h)
    assert g == pytest.approx(fd, rel=1e-6)


# Welch segments of 32.768 s (0.03 Hz bins), 2 roads x 98 s (6 independent segments). The
# estimate's resolution bias is then a few hundredths of a dB even at the body peak
# (half-power bandwidth about 0.5 Hz; with 8 s segments it is 0.3 dB). What remains is the
# random error of H1, sqrt(1 - coh) / sqrt(2 n coh) relative: with coherence 0.995 at the
# body peak and n = 6, about 0.12 dB per bin. Bounds: any bin within -20/+25 % of a peak
# within 0.6 dB (5 sigma), their mean within 0.15 dB (it averages about 20 bins, and leaves
# room for the held VIC force: 0.1 dB at dt = 1 ms, proportional to dt), phase within
# 0.08 rad. Measured over seeds 0-3: at most 0.43 dB, mean 0.11 dB (VIC), 0.04 rad.
H1_MAX_DB, H1_MEAN_DB, H1_PHASE = 0.6, 0.15, 0.08


@pytest.mark.parametrize("terrain,controller", [("rigid", "passive"), ("soft", "passive"),
                                                ("soft", "vic")])
def test_simulated_h1_agrees_near_both_peaks(terrain, controller):
    ground = jaxsus.Rigid() if terrain == "rigid" else jaxsus.get_soil()
    ctrl = jaxsus.Passive() if controller == "passive" else jaxsus.VIC()
    model = jaxsus.Model(terrain=ground, controller=ctrl)
    lin = frf.linearise(model)
    f = frf.frequency_grid()
    peaks, _ = frf.find_peaks(f, np.asarray(lin.gain_db(f)))
    assert len(peaks) == 2
    sim = frf.simulated_frf(model, n_roads=2, duration=3 * 32.768, seed=3)
    # The simulated road holds each sample over its period: the input the car feels lags
    # the samples by dt/2 (its magnitude factor sinc(f dt) is within 1e-3 of 1 here).
    H_lin = np.asarray(lin.response(sim.f_hz)) * np.exp(-1j * np.pi * sim.f_hz * 1e-3)
    for fk in peaks:
        near = (sim.f_hz > 0.8 * fk) & (sim.f_hz < 1.25 * fk)
        assert near.sum() >= 10
        err_db = sim.gain_db[near] - 20 * np.log10(np.abs(H_lin[near]))
        err_ph = np.abs(np.angle(sim.H[near] / H_lin[near]))
        assert np.abs(err_db).max() < H1_MAX_DB, (fk, err_db)
        assert abs(err_db.mean()) < H1_MEAN_DB, (fk, err_db.mean())
        assert err_ph.max() < H1_PHASE, (fk, err_ph.max())
        assert sim.coherence[near].min() > 0.99


def test_simulated_h1_is_welchs_estimate_of_the_trajectory():
    """The estimator is scipy's csd / welch on the simulated z_r and a_s, averaged over roads."""
    from scipy.signal import csd, welch

    model = jaxsus.Model(terrain=jaxsus.get_soil())
    road = frf.small_amplitude_road()
    sim = frf.simulated_frf(model, n_roads=3, duration=10.0, seed=5, nperseg=2048,
                            batch_size=2)  # 2 + a padded batch of 1
    roads = np.asarray(jaxsus.generate_roads(5, road, 3, 10000, 1e-3))
    # In batches of the estimate's shape (2 roads), so nothing compiles again.
    obs = [jaxsus.simulate(model, r, trajectory=True).trajectory
           for r in (roads[:2], roads[[2, 2]])]
    x = np.concatenate([np.asarray(obs[0].z_r), np.asarray(obs[1].z_r)[:1]])
    y = np.concatenate([np.asarray(obs[0].a_s), np.asarray(obs[1].a_s)[:1]])
    f, Sxy = csd(x, y, fs=1000.0, nperseg=2048)
    _, Sxx = welch(x, fs=1000.0, nperseg=2048)
    keep = (f > 0) & (f <= frf.DEFAULT_F_MAX_SIM)
    np.testing.assert_allclose(sim.f_hz, f[keep])
    np.testing.assert_allclose(sim.H, Sxy.mean(0)[keep] / Sxx.mean(0)[keep], rtol=1e-9)


class _Pushing(jaxsus.AbstractMemorylessController):
    def force(self, vehicle, x, memory):
        return 100.0 + 0.0 * x.z_s


class _Remembering(jaxsus.AbstractController):
    def force(self, vehicle, x, memory):
        return 50.0 * memory + 0.0 * x.z_s  # memory 0 at rest, but the force moves with it

    def init_memory(self, dtype):
        return jnp.zeros((), dtype)

    def update_memory(self, memory, body_acc, x, dt):
        return body_acc


@pytest.mark.parametrize("ctrl,match", [(_Pushing(), "not at rest"),
                                        (_Remembering(), "depends on its memory")])
def test_linearise_refuses_what_it_cannot_linearise(ctrl, match):
    with pytest.raises(jaxsus.JaxsusError, match=match):
        frf.linearise(jaxsus.Model(controller=ctrl))


def test_cli_json_and_files(capsys, tmp_path):
    out = tmp_path / "f"
    # 2 roads x 10 s: soft ground's estimate then runs the program the Welch test above
    # compiled (passive, 2 roads x 10000 periods with trajectories).
    code = main(["frf", "--n-roads", "2", "--duration", "10", "--json", "--out", str(out)])
    o, err = capsys.readouterr()
    assert code == 0, err
    d = json.loads(o)
    assert list(d) == ["rigid", "soft"]
    for terrain, ground in (("rigid", jaxsus.Rigid()), ("soft", jaxsus.get_soil())):
        e = d[terrain]
        assert {"f_hz", "gain_db", "peaks_hz", "peaks_db", "simulated"} <= set(e)
        assert len(e["f_hz"]) == len(e["gain_db"]) == frf.DEFAULT_N_F
        lin = frf.linearise(jaxsus.Model(terrain=ground))
        np.testing.assert_allclose(e["gain_db"], np.asarray(lin.gain_db(e["f_hz"])), rtol=1e-12)
        pk_f, pk_db = frf.find_peaks(e["f_hz"], e["gain_db"])
        np.testing.assert_allclose(e["peaks_hz"], pk_f)
        np.testing.assert_allclose(e["peaks_db"], pk_db)
        assert len(e["peaks_hz"]) == 2
        s = e["simulated"]
        assert {"f_hz", "gain_db", "coherence"} <= set(s) and len(s["f_hz"]) == len(s["gain_db"])
        assert s["n_roads"] == 2 and s["duration_s"] == 10.0
    assert json.loads((out / "frf.json").read_text()) == d
    # jaxsus/frf.py draws 9 x 7.5 in at 110 dpi, one colour per terrain.
    assert_drawn_png(out / "frf.png", figsize=(9, 7.5), dpi=110,
                     colours=(frf.FRF_COLORS["rigid"], frf.FRF_COLORS["soft"]))


def test_cli_table(capsys, tmp_path):
    code = main(["frf", "--terrain", "rigid", "--no-sim", "--controller", "lqr",
                 "--out", str(tmp_path)])
    o, err = capsys.readouterr()
    assert code == 0, err
    rows = [line.split() for line in o.splitlines()]
    wheel = next(r for r in rows if r[:4] == ["rigid", "lqr", "wheel", "hop"])
    pk = frf.find_peaks(frf.frequency_grid(), np.asarray(frf.linearise(jaxsus.Model(
        terrain=jaxsus.Rigid(), controller=jaxsus.LQR.design())).gain_db(frf.frequency_grid())))
    assert float(wheel[4]) == pytest.approx(pk[0][-1], abs=0.005)
    assert wheel[-2:] == ["~11", "~54"]  # the paper's, beside
    assert f"wrote {tmp_path / 'frf.png'}" in o


@pytest.mark.parametrize("argv,match", [
    (["frf", "--terrain", "mud"], "invalid choice: 'mud'"),
    (["frf", "--soil", "mud"], "unknown soil 'mud'"),
    (["frf", "--controller", "pid"], "invalid choice: 'pid'"),
    (["frf", "--n-roads", "0"], "--n-roads must be >= 1"),
    (["frf", "--duration", "-1"], "--duration must be > 0"),
    (["frf", "--duration", "0.1"], "too short for a spectrum"),
    (["frf", "--controller", "lqr", "--vic-params", "v.json"], "only applies to"),
])
def test_cli_errors_are_one_line(capsys, tmp_path, argv, match):
    argv = [*argv, "--out", str(tmp_path)]
    try:
        code = main(argv)
    except SystemExit as e:  # argparse usage errors
        code = e.code
    out, err = capsys.readouterr()
    assert code == 2
    assert match in err, err
    assert len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err + out


def test_linearise_refuses_an_actuator_lag():
    model = jaxsus.Model(actuator=jaxsus.Actuator(bandwidth_hz=10.0))
    with pytest.raises(jaxsus.JaxsusError, match="bandwidth"):
        frf.linearise(model)
