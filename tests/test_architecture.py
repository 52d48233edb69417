"""Behaviour fixed by the architecture pass: compile-once roads, refused empty device lists,
warnings that point at the caller, the in-graph Riccati check, contact strategies, one CLI
entry point, compare's memory and peak statistic, and output folders."""

import json
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_model as ref  # the independent numpy/scipy model (tests/)

import jaxsus
from jaxsus.cli import main


def test_generate_roads_compiles_once_per_shape(count_compiles):
    # A shape no other test uses, so the first call must compile here.
    first = count_compiles(lambda: jaxsus.generate_roads(
        0, jaxsus.iso_road("C", 20.0), 3, 211, 1e-3))
    assert first > 0
    # New seeds, a new class, speed, f_min and dt with the same shapes: nothing compiles.
    for seed, cls, v, dt in ((1, "C", 20.0, 1e-3), (2, "E", 7.5, 2e-3),
                             (jax.random.PRNGKey(9), "A", 30.0, 5e-4)):
        road = jaxsus.iso_road(cls, v, f_min=0.02)
        assert count_compiles(lambda s=seed, r=road, h=dt: jaxsus.generate_roads(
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
    roads = jaxsus.generate_roads(0, jaxsus.iso_road(), 2, 300, 1e-3)  # the standard shape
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
    # 2 roads x 0.3 s: the suite's standard shape (its generator is compiled once)
    assert main(["road", "--duration", "0.3", "--n-roads", "2", "--out", str(roads)]) == 0
    capsys.readouterr()
    assert main(["simulate", "--road", str(roads), "--contact", "unit_delay"]) == 0
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    # each warning one line: the unit delay's, and the range warning its period-2
    # oscillation earns (the wheel lifts off)
    assert lines[0].startswith("jaxsus: warning: contact='unit_delay'"), err
    assert len(lines) <= 2 and all(ln.startswith("jaxsus: warning: ") for ln in lines), err
    assert len(lines) == 1 or "liftoff_fraction" in lines[1], err


def test_riccati_inside_jit_matches_scipy_and_is_nan_without_a_solution():
    design = jax.jit(lambda q2, q3: jaxsus.lqr_design(jaxsus.Vehicle(), 0.8, q2, q3).K)
    for q2, q3 in ((1000.0, 1000.0), (10.0, 1e5), (1e4, 1.0)):
        # the same solver outside a trace reaches 3e-13 against scipy (test_lqr.py)
        np.testing.assert_allclose(np.asarray(design(q2, q3)), ref.lqr_ref(q1=0.8, q2=q2, q3=q3)[0],
                                   rtol=1e-11)
    # No stabilising solution (the body mode is free): NaN inside a trace, not garbage.
    assert np.all(np.isnan(np.asarray(design(0.0, 0.0))))
    # ... which simulate then reports instead of returning numbers.
    roads = jaxsus.generate_roads(0, jaxsus.iso_road(), 2, 300, 1e-3)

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


def _bekker_sinkage(W, soil, b=0.30, D=0.90):
    """Paper eq. 18 written out (docs/model.md section 2), for the default tire."""
    n, kc, kphi = float(soil.n), float(soil.k_c), float(soil.k_phi)
    return (3 * W / (b * (3 - n) * (kc / b + kphi) * np.sqrt(D))) ** (2 / (2 * n + 1))


def test_unit_delay_strategy_is_the_delayed_fixed_point():
    """Two periods of the unit delay against RK4 written out by hand: within a period every
    stage uses the sinkage of the previous period start, W = k_t max(q - z_prev, 0)."""
    lete = jaxsus.get_soil("lete_sand")  # k_soil > k_t: the delayed loop converges
    model = jaxsus.Model(terrain=lete, contact="unit_delay")
    m_s, m_u, k_s, c_s, k_t, dt = 420.0, 55.0, 40e3, 2.5e3, 230e3, 1e-3
    W_s = (m_s + m_u) * 9.81
    z_prev = _bekker_sinkage(W_s, lete)  # at rest
    y = np.array([-z_prev, 0.0, -z_prev, 0.0])  # wheel z_static below the surface
    z_r = 0.004

    def f(y, z_sink):
        W = k_t * max(W_s / k_t + z_r - y[2] - z_sink, 0.0)
        fs = k_s * (y[0] - y[2]) + c_s * (y[1] - y[3])
        return np.array([y[1], -fs / m_s, y[3], (fs + W - W_s) / m_u])

    st = jaxsus.init_state(model, jnp.zeros(()))
    for _ in range(2):
        W0 = k_t * max(W_s / k_t + z_r - y[2] - z_prev, 0.0)
        k1 = f(y, z_prev)
        k2 = f(y + 0.5 * dt * k1, z_prev)
        k3 = f(y + 0.5 * dt * k2, z_prev)
        k4 = f(y + dt * k3, z_prev)
        y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        z_prev = _bekker_sinkage(W0, lete)  # what the next period's stages use
        st, obs = jaxsus.step(model, st, jnp.asarray(z_r))
        assert float(obs.W) == pytest.approx(W0, rel=1e-13)
        assert float(obs.sinkage) == pytest.approx(z_prev, rel=1e-12)
    np.testing.assert_allclose(np.asarray(st.y), y, rtol=1e-12, atol=1e-15)


def test_rigid_contact_on_soil_starts_at_rest():
    # The strategy owns the equilibrium: RigidContact ignores the soil, so it starts unsunk.
    m = jaxsus.Model(terrain=jaxsus.get_soil(), contact=jaxsus.RigidContact())
    res = jaxsus.simulate(m, jnp.zeros(100))
    # (W - W_s) / k_t with W = k_t (W_s / k_t): one rounding, 1e-18 m
    assert float(res.metrics.rms_body_acc) == 0.0 and float(res.metrics.rms_tire_defl) < 1e-15


def test_compare_keeps_one_trajectory_and_reports_the_true_largest_peak(tmp_path, capsys):
    from jaxsus.paper import compare_json, compare_table, run_compare

    # 2 roads x 0.3 s, as test_outputs_create_missing_folders's compare: one set of programs
    res = run_compare(n_roads=2, duration=0.3, progress=False)
    for terr in ("rigid", "soft"):
        for c, obs in res["traj"][terr].items():
            assert obs.a_s.shape == (300,), (terr, c)  # road 0 only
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
    assert main(["road", "--duration", "0.3", "--n-roads", "2", "--out",
                 str(deep / "r.npy")]) == 0
    assert main(["simulate", "--road", str(deep / "r.npy"), "--out",
                 str(tmp_path / "c" / "m.json")]) == 0
    assert set(json.loads((tmp_path / "c" / "m.json").read_text())) >= set(jaxsus.METRIC_NAMES)
    # the shapes of test_compare_keeps_one_trajectory_...: its compiled programs serve
    assert main(["compare", "--n-roads", "2", "--duration", "0.3", "--no-plot", "--out-dir",
                 str(tmp_path / "d" / "e")]) == 0
    assert (tmp_path / "d" / "e" / "compare.json").exists()


def test_public_names_and_version():
    import importlib.metadata

    assert jaxsus.__version__ == importlib.metadata.version("jaxsus")
    assert jaxsus.identification.fit_nls is jaxsus.fit_nls
    assert jaxsus.DEFAULT_C_SKY == float(jaxsus.Skyhook().c_sky)
    assert jaxsus.DEFAULT_BATCH_SIZE >= 1
