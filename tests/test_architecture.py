"""Behaviour fixed by the architecture pass: compile-once roads, refused empty device lists,
warnings that point at the caller, the in-graph Riccati check, contact strategies, one CLI
entry point, compare's memory and peak statistic, and output folders."""

import json
import logging
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import jaxsus
from jaxsus.cli import main


def _count_compiles(caplog, fn):
    caplog.clear()
    with jax.log_compiles(True), caplog.at_level(logging.WARNING):
        jax.block_until_ready(fn())
    return sum("Compiling" in r.getMessage() for r in caplog.records)


def test_generate_roads_compiles_once_per_shape(caplog):
    # A shape no other test uses, so the first call must compile here.
    first = _count_compiles(caplog, lambda: jaxsus.generate_roads(
        0, jaxsus.iso_road("C", 20.0), 3, 211, 1e-3))
    assert first > 0
    # New seeds, a new class, speed, f_min and dt with the same shapes: nothing compiles.
    for seed, cls, v, dt in ((1, "C", 20.0, 1e-3), (2, "E", 7.5, 2e-3),
                             (jax.random.PRNGKey(9), "A", 30.0, 5e-4)):
        road = jaxsus.iso_road(cls, v, f_min=0.02)
        assert _count_compiles(caplog, lambda s=seed, r=road, h=dt: jaxsus.generate_roads(
            s, r, 3, 211, h)) == 0


def test_generate_roads_keeps_the_exact_discretisation():
    # The jitted generator is still the exact OU step: lag-1 autocorrelation phi = exp(-a dt)
    # and the stationary variance sigma^2 / (2a) (docs/model.md section 3), here from a
    # stationary start (a long burn-in at a large f_min so the process forgets z = 0).
    road = jaxsus.iso_road("C", 20.0, f_min=2.0)
    dt = 1e-3
    z = np.asarray(jaxsus.generate_roads(3, road, 256, 4000, dt))[:, 2000:]
    a = 2 * np.pi * 2.0
    var = float(road.sigma) ** 2 / (2 * a)
    np.testing.assert_allclose(z.var(), var, rtol=0.05)
    rho = np.mean(z[:, 1:] * z[:, :-1]) / np.mean(z * z)
    np.testing.assert_allclose(rho, np.exp(-a * dt), rtol=2e-3)


def test_empty_device_list_is_refused(soil):
    roads = jaxsus.generate_roads(0, jaxsus.iso_road(), 2, 50, 1e-3)
    with pytest.raises(jaxsus.JaxsusError, match="at least one device"):
        jaxsus.simulate(jaxsus.Model(terrain=soil), roads, devices=[])
    with pytest.raises(jaxsus.JaxsusError, match="devices must be"):
        jaxsus.simulate(jaxsus.Model(terrain=soil), roads, devices="gpu0")


def test_warnings_point_at_the_callers_line(soil):
    snow = jaxsus.get_soil("snow_us")
    for make in (lambda: jaxsus.Model(terrain=soil, contact="unit_delay"),
                 lambda: jaxsus.Model(dt=0.035),
                 lambda: jaxsus.Model(terrain=snow)):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            make()
        assert caught, "expected a warning"
        assert all(w.filename == __file__ for w in caught), [w.filename for w in caught]


def test_cli_warning_is_one_line(capsys, tmp_path):
    roads = tmp_path / "r.npy"
    assert main(["road", "--duration", "0.1", "--n-roads", "1", "--out", str(roads)]) == 0
    capsys.readouterr()
    assert main(["simulate", "--road", str(roads), "--contact", "unit_delay"]) == 0
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("jaxsus: warning: contact='unit_delay'"), err


def _independent_lqr(q1, q2, q3):
    """The paper's LQR from scipy, matrices written out from the equations of motion."""
    v = jaxsus.Vehicle()
    m_s, m_u, k_s, c_s, k_t = (float(x) for x in (v.m_s, v.m_u, v.k_s, v.c_s, v.tire.k_t))
    A = np.array([[0, 1, 0, -1], [-k_s / m_s, -c_s / m_s, 0, c_s / m_s], [0, 0, 0, 1],
                  [k_s / m_u, c_s / m_u, -k_t / m_u, -c_s / m_u]])
    B = np.array([[0], [1 / m_s], [0], [-1 / m_u]])
    C = A[1:2]
    D = np.array([[1 / m_s]])
    Q = q1 * C.T @ C + np.diag([q2, 0, q3, 0])
    R = q1 * D.T @ D
    N = q1 * C.T @ D
    S = scipy.linalg.solve_continuous_are(A, B, Q, R, s=N)
    return np.linalg.solve(R, B.T @ S + N.T)[0]


def test_riccati_inside_jit_matches_scipy_and_is_nan_without_a_solution():
    design = jax.jit(lambda q2, q3: jaxsus.lqr_design(jaxsus.Vehicle(), 0.8, q2, q3).K)
    for q2, q3 in ((1000.0, 1000.0), (10.0, 1e5), (1e4, 1.0)):
        np.testing.assert_allclose(np.asarray(design(q2, q3)), _independent_lqr(0.8, q2, q3),
                                   rtol=1e-8)
    # No stabilising solution (the body mode is free): NaN inside a trace, not garbage.
    assert np.all(np.isnan(np.asarray(design(0.0, 0.0))))
    # ... which simulate then reports instead of returning numbers.
    roads = jaxsus.generate_roads(0, jaxsus.iso_road(), 2, 100, 1e-3)

    @jax.jit
    def rms(q2):
        model = jaxsus.Model(controller=jaxsus.LQR(K=jaxsus.lqr_design(jaxsus.Vehicle(), 0.8,
                                                                        q2, 0.0).K))
        return jaxsus.simulate(model, roads, throw=False, devices=None).metrics.rms_body_acc

    assert np.all(np.isfinite(np.asarray(rms(1000.0))))
    assert np.all(np.isnan(np.asarray(rms(0.0))))


def test_contact_strategies_are_selected_and_named(soil):
    assert jaxsus.Model(terrain=soil).contact_strategy == jaxsus.ExactContact()
    assert jaxsus.Model(terrain=jaxsus.Rigid(), contact="unit_delay").contact_strategy \
        == jaxsus.RigidContact()
    m = jaxsus.Model(terrain=jaxsus.get_soil("lete_sand"), contact=jaxsus.UnitDelayContact())
    assert m.contact.name == "unit_delay" and tuple(jaxsus.CONTACT_MODES) == ("exact", "unit_delay")
    with pytest.raises(jaxsus.JaxsusError, match="contact must be one of"):
        jaxsus.Model(contact="magic")


def test_unit_delay_strategy_is_the_delayed_fixed_point(soil):
    """One period of the unit-delay strategy by hand: W from the previous sinkage, then f(W)."""
    lete = jaxsus.get_soil("lete_sand")  # k_soil > k_t: the delayed loop converges
    model = jaxsus.Model(terrain=lete, contact="unit_delay")
    v = model.vehicle
    st = jaxsus.init_state(model, jnp.zeros(()))
    z_r = 0.004
    _, obs = jaxsus.step(model, st, jnp.asarray(z_r))
    z_static = float(jaxsus.static_sinkage(v, lete))
    # At rest the wheel sits z_static below the surface: q = q_s + z_r - z_u, z_u = -z_static.
    q = float(v.static_tire_deflection) + z_r + z_static
    W = float(v.tire.k_t) * (q - z_static)
    assert float(obs.W) == pytest.approx(W, rel=1e-14)
    z_new = (W / float(jaxsus.wheel_coefficient(lete, v.tire.width, v.tire.diameter)[0])) ** (
        1 / ((2 * float(lete.n) + 1) / 2))
    assert float(obs.sinkage) == pytest.approx(z_new, rel=1e-12)


def test_compare_keeps_one_trajectory_and_reports_the_true_largest_peak(tmp_path, capsys):
    from jaxsus.paper import compare_json, compare_table, run_compare

    res = run_compare(n_roads=3, duration=0.5, progress=False)
    for terr in ("rigid", "soft"):
        for c, obs in res["traj"][terr].items():
            assert obs.a_s.shape == (500,), (terr, c)  # road 0 only
    # Road 0's trajectory is road 0 of the batch: its metrics follow from it.
    obs = res["traj"]["soft"]["vic"]
    np.testing.assert_allclose(np.sqrt(np.mean(obs.a_s ** 2)),
                               res["metrics"]["soft"]["vic"]["rms_body_acc"][0], rtol=1e-12)
    peaks = res["metrics"]["soft"]["vic"]["peak_susp_defl"]
    summary = compare_json(res)["peak_susp_defl"]["soft"]["vic"]
    assert summary["max_m"] == pytest.approx(float(np.max(peaks)))
    assert summary["mean_of_road_peaks_m"] == pytest.approx(float(np.mean(peaks)))
    assert summary["n_roads_over_bound"] == int(np.sum(peaks > 0.030))
    assert f"{1e3 * np.max(peaks):.1f} mm" in compare_table(res)


def test_outputs_create_missing_folders(tmp_path, capsys):
    deep = tmp_path / "a" / "b"
    assert main(["road", "--duration", "0.1", "--n-roads", "1", "--out",
                 str(deep / "r.npy")]) == 0
    assert main(["simulate", "--road", str(deep / "r.npy"), "--out",
                 str(tmp_path / "c" / "m.json")]) == 0
    assert set(json.loads((tmp_path / "c" / "m.json").read_text())) >= set(jaxsus.METRIC_NAMES)
    assert main(["compare", "--n-roads", "1", "--duration", "0.2", "--no-plot", "--out-dir",
                 str(tmp_path / "d" / "e")]) == 0
    assert (tmp_path / "d" / "e" / "compare.json").exists()


def test_public_names_and_version():
    import importlib.metadata

    assert jaxsus.__version__ == importlib.metadata.version("jaxsus")
    assert jaxsus.identification.fit_nls is jaxsus.fit_nls
    assert jaxsus.DEFAULT_C_SKY == float(jaxsus.Skyhook().c_sky)
    assert jaxsus.DEFAULT_BATCH_SIZE >= 1
