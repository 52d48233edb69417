"""ISO 2631-1 Wk weighting (docs/model.md section 9): the analog response against the
standard's table, the discrete filter against scipy's bilinear transform and sosfilt, the
weighted RMS of sinusoids against |Wk| times their RMS, the in-scan metrics against exact FFT
weighting of simulated trajectories, and gradients against central finite differences.

Agreement measured (float64, dt = 1 ms) and asserted with some margin:
- |Wk| vs the table: worst 0.28 % (80 Hz); asserted 0.3 %.
- discrete vs analog gain for a sinusoid: worst 0.23 % up to 31.5 Hz, -1.40 % at 80 Hz;
  asserted 0.3 % and 1.5 %.
- in-scan vs FFT weighting (tests/reference_model.py's, independent of jaxsus) of a
  simulated a_s (ISO C, 20 m/s, 20 s, rigid and soft ground):
  worst 4.5e-6 in RMS and 8.9e-6 in VDV against the padded reference, 0.27 % against the
  periodic one; asserted 5e-5 and the spec's 2 %.
- float32 vs float64 weighted RMS: 5.8e-6 (coefficients computed in float64); asserted 1e-4.
- gradients vs central differences (relative step 1e-5): worst 8.3e-9; asserted 2e-7.

Through `simulate` (the filter carried by the step, docs/model.md section 9):
- `simulate(...).metrics` vs exact FFT weighting of the same run's a_s: 9e-6 (20 s passive,
  rigid and soft), 1.1e-4 (2 s VIC and LQR, rigid); asserted 5e-5 and 3e-4, and the 2 %.
- vs tests/reference_model.py (scipy bilinear + sosfilt of its own a_s): 1.2e-12.
- d(wk RMS)/d(C_base), d(VDV)/d(beta) through `simulate`: 5.6e-9, 1.7e-8; asserted 4e-7.
"""

import dataclasses
import functools
import json
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.signal as ss

import jaxsus
import reference_model as ref
from jaxsus._comfort import (
    COMFORT_BANDS,
    ComfortSums,
    comfort_band,
    comfort_metrics,
    weighted_metrics,
    wk_filter,
    wk_gain,
    wk_init,
    wk_response,
    wk_sos,
    wk_update,
)

DT = 1e-3
COMFORT = ("wk_rms_body_acc", "vdv_body_acc")
# ISO 2631-1's tabulated |Wk| at third-octave frequencies.
TABLE_F = np.array([0.5, 1.0, 2.0, 4.0, 6.3, 10.0, 16.0, 31.5, 80.0])
TABLE_WK = np.array([0.418, 0.482, 0.531, 0.967, 1.054, 0.988, 0.768, 0.405, 0.132])


def _exact_ref(a_s):
    """The independent reference (tests/reference_model.py): exact analog Wk weighting of
    each row of a_s from rest (FFT with 30 s of zero padding). Returns ({metric: (rows,)},
    a_w of the same shape as a_s)."""
    a = np.atleast_2d(np.asarray(a_s, np.float64))
    a_w = np.stack([ref.wk_exact_ref(x, DT) for x in a])
    return ({"wk_rms_body_acc": np.sqrt(np.mean(a_w**2, axis=-1)),
             "vdv_body_acc": np.sum(a_w**4 * DT, axis=-1) ** 0.25}, a_w.reshape(np.shape(a_s)))


def _periodic_ref(a_s):
    """The textbook weighting: each row of a_s as one period of a periodic signal, times the
    reference model's analog Wk (no padding). Returns {metric: (rows,)}."""
    a = np.atleast_2d(np.asarray(a_s, np.float64))
    n = a.shape[-1]
    a_w = np.fft.irfft(np.fft.rfft(a, axis=-1) * ref.wk_analog_ref(np.fft.rfftfreq(n, DT)), n,
                       axis=-1)
    return {"wk_rms_body_acc": np.sqrt(np.mean(a_w**2, axis=-1)),
            "vdv_body_acc": np.sum(a_w**4 * DT, axis=-1) ** 0.25}


def _spec_wk(f):
    """Wk transcribed separately from docs/model.md section 9, via scipy.signal.freqs."""
    w1, w2, w3, w4, w5, w6 = 2 * np.pi * np.array([0.4, 100.0, 12.5, 12.5, 2.37, 3.35])
    q4, q5, q6 = 0.63, 0.91, 0.91
    num = np.polymul(np.polymul([1, 0, 0], [w2**2]), np.polymul([1 / w3, 1], [1, w5 / q5, w5**2]))
    den = np.polymul(np.polymul([1, np.sqrt(2) * w1, w1**2], [1, np.sqrt(2) * w2, w2**2]),
                     np.polymul([1 / w4**2, 1 / (q4 * w4), 1], [1, w6 / q6, w6**2]))
    return ss.freqs(num, den, worN=2 * np.pi * np.asarray(f))[1]


def test_wk_matches_the_standards_table():
    gain = np.asarray(wk_gain(TABLE_F))
    dev = gain / TABLE_WK - 1
    assert np.max(np.abs(dev)) < 3e-3, dev  # measured: 0.28 % at 80 Hz, < 0.1 % elsewhere
    f = np.geomspace(0.1, 400, 200)
    np.testing.assert_allclose(np.asarray(wk_response(f)), _spec_wk(f), rtol=1e-12)
    assert float(wk_gain(0.0)) == 0.0  # the band limit removes the static offset


def test_sections_are_the_prewarped_bilinear_transform():
    # scipy.signal.bilinear maps s = 2 fs (z - 1)/(z + 1); prewarping at f_p is fs' with
    # 2 fs' = w_p / tan(w_p dt / 2). Sections in the module's order, prewarp as documented.
    w1, w2, w3, w4, w5, w6 = 2 * np.pi * np.array([0.4, 100.0, 12.5, 12.5, 2.37, 3.35])
    sections = [([1, 0, 0], [1, np.sqrt(2) * w1, w1**2], 0.4),
                ([w2**2], [1, np.sqrt(2) * w2, w2**2], 100.0),
                ([1 / w3, 1], [1 / w4**2, 1 / (0.63 * w4), 1], 12.5),
                ([1, w5 / 0.91, w5**2], [1, w6 / 0.91, w6**2], np.sqrt(2.37 * 3.35))]
    for dt in (2.5e-4, 1e-3, 4e-3, 2e-2):
        rows = []
        for b, a, fp in sections:
            wp = 2 * np.pi * min(fp, 0.25 / dt)
            bz, az = ss.bilinear(b, a, fs=wp / (2 * np.tan(wp * dt / 2)))
            bz = np.concatenate([bz, np.zeros(3 - len(bz))]) if len(bz) < 3 else bz
            rows.append(np.concatenate([bz, az]) / az[0])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # dt = 20 ms warns (tested below)
            sos = np.asarray(wk_sos(dt))
        np.testing.assert_allclose(sos, np.array(rows), rtol=1e-10, atol=1e-13)
        assert np.all(np.abs(ss.sos2zpk(sos)[1]) < 1)  # stable at every dt


def test_scan_filters_like_sosfilt():
    x = np.random.default_rng(0).standard_normal((2, 3000))
    a_w = np.asarray(jax.jit(wk_filter)(x, DT))
    np.testing.assert_allclose(a_w, ss.sosfilt(np.array(wk_sos(DT)), x, axis=-1),
                               rtol=0, atol=1e-12)


def test_weighted_rms_of_a_sinusoid_is_wk_times_its_rms():
    # 40 s at 1 kHz; the first 20 s let the 0.4 Hz band limit settle (decay e^-1.78 t), the
    # last 20 s hold a whole number of periods of every frequency.
    f = TABLE_F[:, None]
    t = np.arange(40000) * DT
    amp = 1.7
    a_w = np.asarray(wk_filter(amp * np.sin(2 * np.pi * f * t), DT))[:, 20000:]
    rms = np.sqrt(np.mean(a_w**2, axis=-1))
    expected = np.asarray(wk_gain(TABLE_F)) * amp / np.sqrt(2)
    err = rms / expected - 1
    # The bilinear transform's warping: measured 0.23 % at 31.5 Hz, -1.40 % at 80 Hz.
    assert np.all(np.abs(err[:-1]) < 3e-3), err
    assert abs(err[-1]) < 1.5e-2, err
    # ...and exactly the discrete filter's own gain there (checks the steady state).
    freqz_sos = getattr(ss, "freqz_sos", None) or ss.sosfreqz  # renamed in scipy 1.15
    _, h = freqz_sos(np.array(wk_sos(DT)), worN=TABLE_F, fs=1 / DT)
    np.testing.assert_allclose(rms, np.abs(h) * amp / np.sqrt(2), rtol=1e-6)


def test_float32_filter_agrees_with_float64():
    t = np.arange(20000) * DT
    x = np.sin(2 * np.pi * 4.0 * t) + 0.3 * np.sin(2 * np.pi * 0.8 * t)
    a64 = np.asarray(wk_filter(x, DT))
    a32 = np.asarray(wk_filter(x.astype(np.float32), jnp.float32(DT)))
    assert a32.dtype == np.float32
    assert abs(np.sqrt(np.mean(a32**2)) / np.sqrt(np.mean(a64**2)) - 1) < 1e-4


def _in_scan(a_s, dt):
    """The metrics as the simulator's scan would accumulate them: one update per period."""
    a_s = jnp.asarray(a_s)

    def body(carry, a):
        wk, sums = carry
        wk, a_w = wk_update(wk, a)
        return (wk, sums.add(a_w)), None

    carry = (wk_init(dt, a_s.dtype), ComfortSums.zeros(a_s.dtype))
    (_, sums), _ = jax.lax.scan(body, carry, a_s)
    return comfort_metrics(sums, a_s.shape[0], dt)


@pytest.fixture(scope="module")
def simulated(soil):
    """Passive on two ISO C roads at 20 m/s, 20 s at 1 ms, rigid and soft ground: `simulate`
    results with trajectories."""
    roads = jaxsus.generate_roads(11, jaxsus.iso_road("C", 20.0), 2, 20000, DT)
    return [jaxsus.simulate(jaxsus.Model(terrain=terrain), roads, trajectory=True)
            for terrain in (jaxsus.Rigid(), soil)]


@pytest.fixture(scope="module")
def simulated_a_s(simulated):
    """Body accelerations of `simulated`: rigid, soft, each (2, 20000), m/s^2."""
    return [np.asarray(res.trajectory.a_s) for res in simulated]


def test_in_scan_metrics_match_exact_fft_weighting(simulated_a_s):
    # Against the independent reference model's exact weighting (not jaxsus's own
    # weighted_metrics), from rest and periodic.
    for a_s in simulated_a_s:
        exact, _ = _exact_ref(a_s)
        periodic = _periodic_ref(a_s)
        for i, a in enumerate(a_s):
            m = jax.jit(_in_scan)(a, DT)
            # Measured <= 8.9e-6: a_s carries little weighted power where the warping is.
            assert abs(float(m.wk_rms_body_acc) / exact["wk_rms_body_acc"][i] - 1) < 5e-5
            assert abs(float(m.vdv_body_acc) / exact["vdv_body_acc"][i] - 1) < 5e-5
            # The spec's bar against the periodic (unpadded) weighting; measured <= 0.27 %.
            assert abs(float(m.wk_rms_body_acc) / periodic["wk_rms_body_acc"][i] - 1) < 2e-2


def test_reference_metrics_follow_their_definitions(simulated_a_s):
    a_s = simulated_a_s[1][0]
    m, a_w = weighted_metrics(a_s, DT, return_signal=True)
    assert a_w.shape == a_s.shape
    # jaxsus's FFT reference is the independent one's (both the linear convolution with the
    # analog Wk from rest, padded 20 s to a power of two and 30 s): measured 5.5e-10 of the
    # largest sample (1.0e-9 rigid), 2.7e-14 in the metrics; asserted 1e-8 and 1e-12.
    exact, a_w_ref = _exact_ref(a_s)
    assert np.max(np.abs(a_w - a_w_ref)) < 1e-8 * np.max(np.abs(a_w_ref))
    for k in COMFORT:
        np.testing.assert_allclose(getattr(m, k), exact[k], rtol=1e-12)
    periodic, periodic_ref = weighted_metrics(a_s, DT, pad=False), _periodic_ref(a_s)
    for k in COMFORT:
        np.testing.assert_allclose(getattr(periodic, k), periodic_ref[k], rtol=1e-12)
    np.testing.assert_allclose(m.wk_rms_body_acc, np.sqrt(np.mean(a_w**2)), rtol=1e-14)
    np.testing.assert_allclose(m.vdv_body_acc, np.sum(a_w**4 * DT) ** 0.25, rtol=1e-14)
    # Weighting lowers the RMS (Wk < 1 near the 1-2 Hz body mode and above 10 Hz): on soft
    # ground at 20 m/s on ISO C this road gives 0.88 m/s^2 weighted, 1.17 m/s^2 raw.
    raw = np.sqrt(np.mean(a_s**2))
    assert 0.5 * raw < m.wk_rms_body_acc < raw
    assert comfort_band(m.wk_rms_body_acc) == "fairly uncomfortable to uncomfortable"


@functools.cache
def _jit_grad(f):
    """jax.jit(jax.grad(f)), one per f: a second check of the same f compiles nothing."""
    return jax.jit(jax.grad(f))


def _fd_check(f, x, rel_step, rtol):
    g = float(_jit_grad(f)(x))
    f_jit = jax.jit(f)
    h = rel_step * abs(x)
    fd = (float(f_jit(x + h)) - float(f_jit(x - h))) / (2 * h)
    assert np.isfinite(g)
    assert abs(g - fd) <= rtol * abs(fd), (g, fd)


def test_gradient_through_simulation_and_filter_matches_finite_differences(iso_c_roads, soil):
    # d(wk RMS)/d(c_s) through the simulated trajectory and the scanned filter.
    base = jaxsus.Model(terrain=soil)

    def f(c_s):
        m = eqx.tree_at(lambda m: m.vehicle.c_s, base, c_s)
        a_s = jaxsus.simulate(m, iso_c_roads[0], trajectory=True).trajectory.a_s
        out = _in_scan(a_s, DT)
        return out.wk_rms_body_acc + out.vdv_body_acc

    _fd_check(f, jnp.float64(2.5e3), 1e-5, 2e-7)


def test_gradient_in_dt_matches_finite_differences():
    # The coefficients are smooth in dt (the prewarp keeps the tan finite).
    t = np.arange(5000) * 1e-3
    x = jnp.asarray(np.sin(2 * np.pi * 12.0 * t) + np.sin(2 * np.pi * 90.0 * t))

    def wk_rms(dt):  # one function for both checks: dt is traced, one program each
        return _in_scan(x, dt).wk_rms_body_acc

    _fd_check(wk_rms, jnp.float64(1e-3), 1e-5, 2e-7)
    # Past the half-Nyquist cap (dt > 2.5 ms the low pass is prewarped at 1/(4 dt)).
    _fd_check(wk_rms, jnp.float64(3e-3), 1e-5, 2e-7)


def test_metric_helpers():
    a_w = jnp.array([0.5, -1.0, 2.0, 0.0])
    sums = ComfortSums.zeros(jnp.float64)
    for k, a in enumerate(a_w):
        sums = sums.add(a, weight=1.0 if k < 3 else 0.0)  # the last period is padding
    m = comfort_metrics(sums, 3, 0.01)
    np.testing.assert_allclose(m.wk_rms_body_acc, np.sqrt((0.25 + 1 + 4) / 3), rtol=1e-15)
    np.testing.assert_allclose(m.vdv_body_acc, ((0.0625 + 1 + 16) * 0.01) ** 0.25, rtol=1e-15)
    # A flat road: zero metrics with finite gradients (no sqrt'(0)).
    g = jax.grad(lambda s: sum(comfort_metrics(ComfortSums.zeros(jnp.float64).add(s), 1,
                                               DT)))(0.0)
    assert np.isfinite(g)


def test_comfort_bands():
    assert comfort_band(0.0) == "not uncomfortable"
    assert comfort_band(0.315) == "a little uncomfortable"
    assert comfort_band(0.55) == "a little uncomfortable to fairly uncomfortable"
    assert comfort_band(0.7) == "fairly uncomfortable"
    assert comfort_band(1.1) == "uncomfortable"
    assert comfort_band(1.3) == "uncomfortable to very uncomfortable"
    assert comfort_band(2.2) == "very uncomfortable to extremely uncomfortable"
    assert comfort_band(3.0) == "extremely uncomfortable"
    # Every value names at least one band: the ranges leave no gaps.
    assert all(lo2 <= hi1 for (_, hi1, _), (lo2, _, _) in zip(COMFORT_BANDS, COMFORT_BANDS[1:]))
    for bad in (-0.1, float("nan")):
        with pytest.raises(jaxsus.JaxsusError, match="wk_rms"):
            comfort_band(bad)


def test_coarse_dt_warns_and_stays_finite():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        wk_init(1e-3)
        jax.jit(lambda dt: wk_init(dt).coef)(0.01)  # traced: no check, no warning
    assert not caught
    with pytest.warns(RuntimeWarning, match="band limit"):
        st = wk_init(5e-3)
    assert all(np.isfinite(float(c)) for sec in st.coef for c in sec)
    with pytest.raises(jaxsus.JaxsusError, match="dt"):
        wk_init(0.0)


# --------------------------------------------------------------------------------------
# Wired into the simulator: `simulate(...).metrics`, the trajectory, outputs and the loss
# --------------------------------------------------------------------------------------


def test_metric_names_units_and_fields_line_up():
    from jaxsus._metrics import Metrics
    from jaxsus._observers import Comfort, Moments, observers_for

    # relative_to / mean build Metrics positionally in METRIC_NAMES order (the half car's
    # own metrics after them, None for the quarter car).
    from jaxsus._metrics import HALF_CAR_METRICS

    assert tuple(f.name for f in dataclasses.fields(Metrics)) == (jaxsus.METRIC_NAMES
                                                                  + HALF_CAR_METRICS)
    assert jaxsus.METRIC_NAMES[-2:] == COMFORT
    assert list(jaxsus.METRIC_UNITS) == list(jaxsus.METRIC_NAMES)
    assert jaxsus.METRIC_UNITS["wk_rms_body_acc"] == "m/s^2"
    assert jaxsus.METRIC_UNITS["vdv_body_acc"] == "m/s^1.75"
    # Every metric has exactly one observer, and the comfort pair is the Wk filter's.
    obs = observers_for(jaxsus.METRIC_NAMES, jaxsus.Model(), jnp.float64)
    provided = [k for ob in obs for k in (ob.names if isinstance(ob, Moments) else ob.provides)]
    assert sorted(provided) == sorted(jaxsus.METRIC_NAMES)
    assert Comfort.provides == COMFORT
    # The compiled peers in benchmarks/ compute section 6's six only.
    assert ref.METRIC_NAMES == jaxsus.METRIC_NAMES[:6]
    m = Metrics(*(jnp.array([1.0, 2.0]) * (i + 1) for i in range(len(jaxsus.METRIC_NAMES))))
    r = m.relative_to(m.mean())
    for i, k in enumerate(jaxsus.METRIC_NAMES):
        np.testing.assert_allclose(np.asarray(getattr(r, k)), [2 / 3, 4 / 3], err_msg=k)
        assert float(getattr(m.mean(), k)) == 1.5 * (i + 1)


def test_simulate_metrics_match_exact_fft_weighting_of_its_trajectory(simulated):
    # The spec's check (docs/model.md section 9): the in-scan metrics of `simulate` against
    # exact frequency-domain weighting of the same run's a_s, rigid and soft ground.
    # Measured: <= 9e-6 against the padded (from rest) reference, <= 0.27 % against the
    # periodic one; the 2 % bar is asserted, and 5e-5 for what is reached.
    worst = 0.0
    for res in simulated:
        a_s = np.asarray(res.trajectory.a_s)
        exact, a_w = _exact_ref(a_s)  # tests/reference_model.py, not jaxsus's own reference
        periodic = _periodic_ref(a_s)
        for k in COMFORT:
            ours = np.asarray(getattr(res.metrics, k))
            err = np.max(np.abs(ours / exact[k] - 1))
            worst = max(worst, err)
            assert err < 2e-2, (k, err)  # the spec's bar
            assert err < 5e-5, (k, err)  # what the realisation reaches
            assert np.max(np.abs(ours / periodic[k] - 1)) < 2e-2, k
        # The trajectory's a_w is the weighted signal the metrics sum (the same scan)...
        tr_w = np.asarray(res.trajectory.a_w)
        np.testing.assert_allclose(np.asarray(res.metrics.wk_rms_body_acc),
                                   np.sqrt(np.mean(tr_w**2, axis=-1)), rtol=1e-13)
        np.testing.assert_allclose(np.asarray(res.metrics.vdv_body_acc),
                                   np.sum(tr_w**4 * DT, axis=-1) ** 0.25, rtol=1e-13)
        # ...and sample by sample close to the exact weighting: the RMS of the difference is
        # 0.40 % of the weighted RMS (measured; the bilinear transform's phase above 30 Hz,
        # which the RMS does not see), its largest sample 1.4 %.
        diff = np.sqrt(np.mean((tr_w - a_w) ** 2, axis=-1))
        assert np.all(diff < 1e-2 * exact["wk_rms_body_acc"]), diff / exact["wk_rms_body_acc"]
    assert worst > 0  # a real comparison, not two copies of one computation


@pytest.mark.parametrize("terrain", ["rigid", "soft"])
def test_controlled_and_checkpointed_runs_match_exact_weighting(soil, iso_c_roads, terrain):
    # VIC (its memory) and LQR, with a padded last checkpoint segment (2000 % 300 != 0,
    # weight 0 keeps the padding out of the comfort sums too). 2 s roads, against the padded
    # FFT reference: measured worst 1.1e-4 (rigid VIC, whose a_s has the most weighted power
    # above 30 Hz, where the bilinear transform warps), 2.7e-5 on soft ground; asserted 3e-4.
    for ctrl in (jaxsus.VIC(), jaxsus.LQR.design()):
        model = jaxsus.Model(terrain=jaxsus.Rigid() if terrain == "rigid" else soil,
                             controller=ctrl)
        res = jaxsus.simulate(model, iso_c_roads, trajectory=True)
        seg = jaxsus.simulate(model, iso_c_roads, remat_segment=300).metrics
        exact, _ = _exact_ref(np.asarray(res.trajectory.a_s))  # tests/reference_model.py
        for k in COMFORT:
            ours = np.asarray(getattr(res.metrics, k))
            assert np.max(np.abs(ours / exact[k] - 1)) < 3e-4, k
            np.testing.assert_allclose(np.asarray(getattr(seg, k)), ours, rtol=1e-14, err_msg=k)


def test_comfort_metrics_match_the_reference_model(soil, iso_c_roads):
    # tests/reference_model.py weights its own a_s with scipy's bilinear + sosfilt: the same
    # scheme, so round-off of the two simulations only (measured 1.2e-12, as the section 6
    # metrics' 2e-12 in test_reference.py), and its exact FFT weighting (measured 2.4e-5).
    # One road of the suite's 4 x 2 s (unbatched: the suite's usual single 2000 periods).
    road = np.asarray(iso_c_roads[0])
    ours = jaxsus.simulate(jaxsus.Model(terrain=soil, controller=jaxsus.VIC()), road).metrics
    want = ref.simulate_ref(road, DT, "vic", "soft", return_trajectory=True)
    exact = ref.comfort_ref(want["trajectory"]["a_s"], DT, exact=True)
    for k in COMFORT:
        assert float(getattr(ours, k)) == pytest.approx(want[k], rel=2e-12, abs=0), k
        assert float(getattr(ours, k)) == pytest.approx(exact[k], rel=1e-4), k


def test_gradient_of_wk_rms_wrt_a_vic_gain_through_simulate(soil, iso_c_roads):
    # d(wk_rms_body_acc)/d(C_base) and d(vdv)/d(beta) through `simulate` against central
    # differences (float64, relative step 1e-5). Measured 5.6e-9 and 1.7e-8; asserted 4e-7.
    base = jaxsus.Model(terrain=soil, controller=jaxsus.VIC())
    p0 = np.array([2500.0, 60.0])  # (C_base, beta)

    def f(p):  # (mean wk RMS, mean VDV) of the VIC with (C_base, beta) = p
        m = eqx.tree_at(lambda m: (m.controller.C_base, m.controller.beta), base,
                        (p[0], p[1]))
        met = jaxsus.simulate(m, iso_c_roads).metrics
        return jnp.stack([jnp.mean(met.wk_rms_body_acc), jnp.mean(met.vdv_body_acc)])

    # Both derivatives by reverse mode in one program (one compile, not one per gain); the
    # differences by plain `simulate` calls, the VIC's program on these roads, as
    # test_tuning_loss_weighs_the_wk_term_only_when_asked runs it.
    jac = np.asarray(jax.jit(jax.jacrev(f))(jnp.asarray(p0)))
    for i in (0, 1):  # d(wk RMS)/d(C_base), d(VDV)/d(beta)
        h = 1e-5 * p0[i]
        e = np.zeros(2)
        e[i] = h
        fd = (float(f(jnp.asarray(p0 + e))[i]) - float(f(jnp.asarray(p0 - e))[i])) / (2 * h)
        g = float(jac[i, i])
        assert np.isfinite(g)
        assert abs(g - fd) <= 4e-7 * abs(fd), (i, g, fd)


def test_init_state_does_not_warn_again():
    with pytest.warns(RuntimeWarning, match="Wk band limit"):
        model = jaxsus.Model(dt=6e-3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the Model warned once; the step's filter is quiet
        jaxsus.init_state(model, 0.0)
        res = jaxsus.simulate(model, jnp.zeros(300))  # the suite's usual 300 periods
    assert float(res.metrics.wk_rms_body_acc) == 0.0  # at rest: no weighted acceleration


def _fake_compare_result():
    """A `run_compare` result with chosen Wk RMS values (no simulation): passive 1.0 and
    1.2 m/s^2 on two roads, LQR 0.5 and 0.9, VIC 0.2 and 0.3 (all terrains)."""
    from jaxsus.paper.compare import CONTROLLER_ORDER

    wk = {"passive": [1.0, 1.2], "lqr": [0.5, 0.9], "vic": [0.2, 0.3]}
    metrics = {terr: {c: {k: np.full(2, 0.01) for k in jaxsus.METRIC_NAMES}
                      for c in CONTROLLER_ORDER} for terr in ("rigid", "soft")}
    for by_c in metrics.values():
        for c, v in wk.items():
            by_c[c]["wk_rms_body_acc"] = np.array(v)
            by_c[c]["vdv_body_acc"] = 2 * np.array(v)
    return {"metrics": metrics, "config": {"n_roads": 2, "actuator": {}}}


def test_compare_reports_comfort_with_the_bands():
    from jaxsus.paper import compare_json, compare_table

    res = _fake_compare_result()
    table = compare_table(res)
    lines = table.splitlines()
    assert any(line.startswith("RIDE COMFORT per ISO 2631-1") for line in lines)
    for k in jaxsus.METRIC_NAMES:  # every metric in the absolute tables, both terrains
        assert sum(line.split()[:1] == [k] for line in lines) >= 2, k
    rows = {tuple(line.split()[:2]): line for line in lines
            if line.split()[:1] in (["rigid"], ["soft"]) and len(line.split()) > 3}
    # mean Wk RMS, mean VDV, mean of per-road ratios to passive, band of the mean
    assert rows[("soft", "passive")].split()[2:4] == ["1.100", "2.200"]
    assert rows[("soft", "passive")].endswith("  uncomfortable")
    lqr = rows[("rigid", "lqr")]
    assert lqr.split()[2:5] == ["0.700", "1.400", f"{100 * (0.5 + 0.75) / 2:.1f}%"]
    assert lqr.endswith("fairly uncomfortable")
    assert rows[("soft", "vic")].endswith("not uncomfortable")
    js = compare_json(res)
    json.dumps(js, allow_nan=False)  # strict JSON (no Infinity for the open top band)
    c = js["comfort"]["soft"]
    assert c["lqr"] == {"wk_rms_body_acc": 0.7, "vdv_body_acc": 1.4,
                        "relative_to_passive": pytest.approx(0.625),
                        "comfort_band": "fairly uncomfortable"}
    assert c["passive"]["comfort_band"] == comfort_band(1.1)
    assert js["comfort"]["bands_m_s2"][-1] == [2.0, None, "extremely uncomfortable"]
    assert js["relative_to_passive"]["soft"]["vic"]["wk_rms_body_acc"] == pytest.approx(0.225)
    assert set(js["metrics"]["rigid"]["vic"]) == set(jaxsus.METRIC_NAMES)


def test_tuning_loss_weighs_the_wk_term_only_when_asked(soil, iso_c_roads):
    from jaxsus.tuning import Objective

    passive = jaxsus.simulate(jaxsus.Model(terrain=soil), iso_c_roads).metrics
    vic = jaxsus.simulate(jaxsus.Model(terrain=soil, controller=jaxsus.VIC()),
                          iso_c_roads).metrics
    rel = float(jnp.mean(vic.wk_rms_body_acc / passive.wk_rms_body_acc))
    t0 = Objective().terms(vic, passive)
    assert float(t0["rel_wk_rms_body_acc"]) == pytest.approx(rel, rel=1e-15)
    assert float(t0["objective"]) == float(t0["rel_rms_body_acc"])  # w_wk = 0: term absent
    t = Objective(w_acc=0.0, w_wk=2.0).terms(vic, passive)
    assert float(t["objective"]) == pytest.approx(2.0 * rel, rel=1e-15)
    assert float(Objective(w_wk=0.5)(vic, passive)) == pytest.approx(
        float(Objective()(vic, passive)) + 0.5 * rel, rel=1e-15)
    with pytest.raises(jaxsus.JaxsusError, match="w_wk must be a finite number >= 0"):
        Objective(w_wk=-1.0)
