"""Road preview: the window the step serves, the Preview law, and its analytic LQ design.

The design is checked against scipy's discrete Riccati solver on the augmented system
written out here (scipy's expm for the zero-order hold, the shift register by hand); the
window against the road itself; the Monte Carlo stream against the road in memory; the
gradient against central differences.
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sl

import jaxsus
from jaxsus import _simulate
from jaxsus.cli import main

DT = 1e-3
W_LQ = (1.0, 3e4, 3e4)  # q1 (s^4/m^2), q2, q3 (1/m^2)


def _lq_cost(metrics, q=W_LQ):
    """Mean over roads of q1 ms(a_s) + q2 ms(z_s - z_u) + q3 ms(tire): the design's cost."""
    return float(np.mean(q[0] * np.asarray(metrics.rms_body_acc) ** 2
                         + q[1] * np.asarray(metrics.rms_susp_defl) ** 2
                         + q[2] * np.asarray(metrics.rms_tire_defl) ** 2))


def _scipy_design(veh, q, n, dt, f_min=0.01):
    """The augmented LQ problem built from the equations of motion, solved by scipy."""
    m_s, m_u, k_s, c_s, k_t = (float(veh.m_s), float(veh.m_u), float(veh.k_s),
                               float(veh.c_s), float(veh.tire.k_t))
    # y = (z_s, v_s, z_u, v_u); inputs (F, z_r)
    Ac = np.array([[0, 1, 0, 0],
                   [-k_s / m_s, -c_s / m_s, k_s / m_s, c_s / m_s],
                   [0, 0, 0, 1],
                   [k_s / m_u, c_s / m_u, -(k_s + k_t) / m_u, -c_s / m_u]])
    Bc = np.array([[0, 0], [1 / m_s, 0], [0, 0], [-1 / m_u, k_t / m_u]])
    E = sl.expm(np.block([[Ac, Bc], [np.zeros((2, 6))]]) * dt)
    Ad, Bd = E[:4, :4], E[:4, 4:]
    nx = 5 + n
    A = np.zeros((nx, nx))
    A[:4, :4], A[:4, 4] = Ad, Bd[:, 1]
    A[4:4 + n, 5:5 + n] = np.eye(n)
    A[-1, -1] = np.exp(-2 * np.pi * f_min * dt)
    B = np.zeros((nx, 1))
    B[:4, 0] = Bd[:, 0]
    ca = np.r_[-k_s / m_s, -c_s / m_s, k_s / m_s, c_s / m_s, np.zeros(n + 1)]
    cd = np.r_[1, 0, -1, 0, np.zeros(n + 1)]
    ct = np.r_[0, 0, 1, 0, -1, np.zeros(n)]
    Q = q[0] * np.outer(ca, ca) + q[1] * np.outer(cd, cd) + q[2] * np.outer(ct, ct)
    S = q[0] / m_s * ca[:, None]
    R = np.array([[q[0] / m_s**2]])
    P = sl.solve_discrete_are(A, B, Q, R, s=S)
    G = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A + S.T)[0]
    return G, P


def test_design_matches_scipys_discrete_riccati_solution():
    veh, n = jaxsus.Vehicle(), 30
    G, P = _scipy_design(veh, W_LQ, n, DT)
    d = jaxsus.preview_lqr(veh, *W_LQ, horizon=n * DT, dt=DT)
    np.testing.assert_allclose(d.P, P, rtol=1e-8, atol=1e-10 * np.abs(P).max())
    # u = -G . (y, z_r[k..k+n]): in the LQR state and road increments
    np.testing.assert_allclose(d.K, [G[0], G[1], G[0] + G[2], G[3]], rtol=1e-8)
    np.testing.assert_allclose(d.K_preview, G[5:], rtol=1e-7, atol=1e-9 * np.abs(G).max())
    np.testing.assert_allclose(d.level_gain, G[0] + G[2] + G[4:].sum(), rtol=1e-6, atol=1e-6)
    assert d.horizon_s == pytest.approx(n * DT)


def test_state_gains_do_not_depend_on_the_horizon():
    """The road is exogenous: the state block of the Riccati solution, and so K, is the
    discrete-time LQR's (N = 0) for every horizon."""
    K0 = jaxsus.preview_lqr(None, *W_LQ, horizon=0.0, dt=DT).K
    for n in (1, 7, 60):
        np.testing.assert_allclose(jaxsus.preview_lqr(None, *W_LQ, horizon=n * DT, dt=DT).K,
                                   K0, rtol=1e-9)


def test_discrete_lqr_costs_what_the_continuous_design_costs(iso_c_roads):
    """N = 0 is the discrete-time LQR of the continuous design's cost: at dt = 1 ms the two
    laws' LQ costs agree closely, though single gains differ by a few percent."""
    veh = jaxsus.Vehicle()
    disc = jaxsus.preview_lqr(veh, *W_LQ, horizon=0.0, dt=DT).controller()
    cont = jaxsus.LQR.design(veh, *W_LQ)
    Jd = _lq_cost(jaxsus.simulate(jaxsus.Model(controller=disc), iso_c_roads).metrics)
    Jc = _lq_cost(jaxsus.simulate(jaxsus.Model(controller=cont), iso_c_roads).metrics)
    # measured on these 4 roads x 2 s: the discrete law 0.14 % cheaper (0.31 % with the
    # paper's weights); the gains differ by up to 6.8 %
    assert abs(Jd / Jc - 1) < 2e-3
    assert np.max(np.abs(np.asarray(disc.K) / np.asarray(cont.K) - 1)) > 0.01


def test_preview_halves_the_lq_cost_on_iso_c(iso_c_roads):
    """0.2 s of preview with q = (1, 3e4, 3e4) on ISO C at 20 m/s: about half the cost of
    the law without preview (0.48 measured on these roads, 0.49 on 8 roads x 4 s)."""
    J = [_lq_cost(jaxsus.simulate(jaxsus.Model(controller=jaxsus.preview_lqr(
        None, *W_LQ, horizon=h, dt=DT).controller()), iso_c_roads).metrics) for h in (0.0, 0.2)]
    assert 0.35 < J[1] / J[0] < 0.65


def _probe(j, n):
    """u = -(z_r[k+j] - z_r[k]): the law that shows the window's sample j."""
    return jaxsus.Preview(K=np.zeros(4), K_preview=np.eye(n)[j - 1], dt=DT)


@pytest.mark.parametrize("segment", [None, 300])
def test_the_window_is_the_coming_road_samples(iso_c_roads, segment):
    """Past the end of the road the last sample repeats; in a batch, in segments that do
    not divide the road (with remat) and on one road alike."""
    roads = np.asarray(iso_c_roads)
    n_steps = roads.shape[1]
    for j in (1, 17):
        model = jaxsus.Model(terrain=jaxsus.Rigid(), controller=_probe(j, 20))
        res = jaxsus.simulate(model, roads[:2], trajectory=True, remat_segment=segment)
        k = np.arange(n_steps)
        want = -(roads[:2, np.minimum(k + j, n_steps - 1)] - roads[:2, k])
        np.testing.assert_allclose(np.asarray(res.trajectory.u), want, rtol=1e-15, atol=1e-18)
    one = jaxsus.simulate(model, roads[1], trajectory=True)
    np.testing.assert_allclose(np.asarray(one.trajectory.u), want[1], rtol=1e-15, atol=1e-18)


def test_monte_carlo_streams_the_window_ahead_of_the_car(soil):
    """The stream drawn ahead (`lookahead_source`) serves what the road in memory serves."""
    from jaxsus import montecarlo as mc

    road, n = jaxsus.iso_road("D", 15.0), 1000
    key = jax.random.PRNGKey(9)
    ctrl = jaxsus.preview_lqr(None, *W_LQ, horizon=0.05, dt=DT).controller()
    model = _simulate.cast_model(jaxsus.Model(terrain=soil, controller=ctrl), jnp.float64)
    z = jaxsus.generate_roads(key, road, 2, n, DT)[1]
    a, _ = _simulate.metrics_of(model, _simulate.array_source(z), n, z[0], segment=300)
    src = _simulate.lookahead_source(mc.stream_source(road, key, 1, jnp.asarray(DT),
                                                      jnp.float64), n, ctrl.preview_steps)
    b, _ = _simulate.metrics_of(model, src, n, jnp.zeros(()), segment=300)
    for k in a.names:
        np.testing.assert_allclose(getattr(b, k), getattr(a, k), rtol=1e-12, err_msg=k)


def test_gradient_in_the_preview_gains_matches_central_differences(iso_c_roads):
    base = jaxsus.preview_lqr(None, *W_LQ, horizon=0.02, dt=DT).controller()
    roads = iso_c_roads[:2, :800]

    def loss(kp):
        c = jaxsus.Preview(K=base.K, K_preview=kp, dt=DT)
        return jnp.mean(jaxsus.simulate(jaxsus.Model(controller=c), roads).metrics
                        .rms_body_acc)

    kp = jnp.asarray(base.K_preview)
    g = jax.grad(loss)(kp)
    for i in (0, 9, 19):
        h = 50.0  # N/m, against gains of a few thousand
        e = jnp.zeros_like(kp).at[i].set(h)
        fd = (loss(kp + e) - loss(kp - e)) / (2 * h)
        np.testing.assert_allclose(g[i], fd, rtol=1e-5, atol=1e-12)


def test_sensor_noise_is_white_with_its_own_seed(iso_c_roads):
    """u = -(z_r[k+1] + noise - z_r[k]): the noise recovered has sd sigma_p, no lag-1
    correlation, the same draw for the same seed and another for another seed."""
    road = np.asarray(iso_c_roads[0])
    sigma = 2e-3

    def noise(seed):
        c = jaxsus.Preview(K=np.zeros(4), K_preview=[1.0], dt=DT, sigma_p=sigma,
                           noise_seed=seed)
        u = np.asarray(jaxsus.simulate(jaxsus.Model(controller=c), road,
                                       trajectory=True).trajectory.u)
        k = np.arange(road.size)
        return -u - (road[np.minimum(k + 1, road.size - 1)] - road)

    a, b = noise(1), noise(2)
    np.testing.assert_array_equal(a, noise(1))
    assert abs(a.std() / sigma - 1) < 0.1  # 2000 draws: sd of the estimate 1.6 %
    assert abs(np.corrcoef(a[:-1], a[1:])[0, 1]) < 0.1
    assert abs(np.corrcoef(a, b)[0, 1]) < 0.1


def test_the_noise_is_one_draw_per_seed_for_every_road_and_a_new_seed_compiles_nothing(
        iso_c_roads, count_compiles):
    """The noise depends on the seed and the period only (the documented common random
    numbers): the two roads of one call get the same draw. The seed is an array leaf: a
    new seed gives a new draw from the program already compiled. Seeds that are not
    integers in [0, 2^32) are refused."""
    roads = np.asarray(iso_c_roads[:2, :300])

    def noise(seed):
        c = jaxsus.Preview(K=np.zeros(4), K_preview=[1.0], dt=DT, sigma_p=2e-3,
                           noise_seed=seed)
        u = np.asarray(jaxsus.simulate(jaxsus.Model(controller=c), roads,
                                       trajectory=True).trajectory.u)
        k = np.arange(roads.shape[1])
        return -u - (roads[:, np.minimum(k + 1, roads.shape[1] - 1)] - roads)

    a = noise(3)
    assert np.all(a != 0)
    np.testing.assert_allclose(a[1], a[0], rtol=0, atol=1e-15)  # the same draw on both
    n = count_compiles(lambda: noise(4))
    b = noise(2 ** 32 - 1)
    assert n == 0
    assert abs(np.corrcoef(a[0], b[0])[0, 1]) < 0.2  # 300 draws: sd of the estimate 0.06
    for bad in (-1, 2 ** 32, 1.5, True, [1, 2]):
        with pytest.raises(jaxsus.JaxsusError, match=r"noise_seed must be an integer in "
                                                     r"\[0, 2\*\*32\)"):
            jaxsus.Preview(K=np.zeros(4), K_preview=[1.0], dt=DT, noise_seed=bad)


def test_parameter_file_round_trip_and_bad_files(tmp_path):
    d = jaxsus.preview_lqr(None, *W_LQ, horizon=0.01, dt=DT)
    p = tmp_path / "p.json"
    p.write_text(d.to_json())
    c = jaxsus.Preview.from_json(str(p))
    np.testing.assert_array_equal(np.asarray(c.K_preview), d.K_preview)
    assert c.preview_steps == 10 and c.dt == DT
    bad = {**d.to_dict(), "horizon_s": 0.02}
    p.write_text(json.dumps(bad))
    with pytest.raises(jaxsus.JaxsusError, match="K_preview holds 10 gains"):
        jaxsus.Preview.from_json(str(p))
    with pytest.raises(jaxsus.JaxsusError, match="whole number of periods"):
        jaxsus.preview_lqr(None, *W_LQ, horizon=0.0105, dt=DT)
    with pytest.raises(jaxsus.JaxsusError, match="horizon must be a finite number >= 0"):
        jaxsus.preview_lqr(None, *W_LQ, horizon=-0.1, dt=DT)
    with pytest.raises(jaxsus.JaxsusError, match="made for dt = 0.001 s"):
        jaxsus.Model(controller=c, dt=2e-3)


def test_cli_designs_writes_and_simulates(tmp_path, capsys):
    out = tmp_path / "preview.json"
    assert main(["lqr", "--preview", "0.05", "--weights", *map(str, W_LQ), "--json",
                 "--out", str(out)]) == 0
    got = json.loads(capsys.readouterr().out)
    assert set(got) >= {"K", "K_preview", "dt", "horizon_s", "level_gain"}
    assert len(got["K_preview"]) == 50 and got["horizon_s"] == pytest.approx(0.05)
    road = tmp_path / "r.npy"
    np.save(road, np.zeros((1, 500)))
    assert main(["simulate", "--road", str(road), "--controller", "preview",
                 "--preview-params", str(out), "--terrain", "rigid", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res  # a flat road: the car stays at rest
    assert main(["lqr", "--preview", "0.0105"]) == 2
    assert "whole number of periods" in capsys.readouterr().err


# --- tuning a preview law ----------------------------------------------------------------

def _preview_setup(n=20):
    from jaxsus.tuning import LQObjective, PreviewSpace

    ana = jaxsus.preview_lqr(None, *W_LQ, horizon=n * DT, dt=DT).controller()
    start = jaxsus.Preview(K=jaxsus.LQR.design(None, *W_LQ).K, K_preview=np.zeros(n), dt=DT)
    model = jaxsus.Model(terrain=jaxsus.Rigid(), controller=start)
    return ana, start, model, LQObjective(*W_LQ), PreviewSpace.for_preview(start)


def test_lq_objective_is_the_mean_of_mean_squares(iso_c_roads):
    """The loss of `LQObjective` against the signals of the trajectory, squared and averaged
    by hand."""
    from jaxsus.tuning import batched_terms

    ana, start, model, obj, space = _preview_setup()
    roads = iso_c_roads[:2]
    got = float(batched_terms(space, obj, model)(
        jnp.asarray(space.from_controller(ana))[None], (roads,))["loss"][0])
    tr = jaxsus.simulate(jaxsus.Model(terrain=jaxsus.Rigid(), controller=ana), roads,
                         trajectory=True).trajectory
    veh = jaxsus.Vehicle()
    z_s, z_u = np.asarray(tr.z_s), np.asarray(tr.z_u)
    rest = jaxsus.init_state(jaxsus.Model(terrain=jaxsus.Rigid()), jnp.zeros(()))
    defl = (z_s - z_u) - float(rest.y[0] - rest.y[2])
    tire = np.asarray(tr.W - veh.static_load) / float(veh.tire.k_t)
    J = np.mean(W_LQ[0] * np.mean(np.asarray(tr.a_s) ** 2, axis=1)
                + W_LQ[1] * np.mean(defl**2, axis=1) + W_LQ[2] * np.mean(tire**2, axis=1))
    assert got == pytest.approx(J, rel=1e-10)


def test_space_round_trip_and_scaling():
    ana, start, model, obj, space = _preview_setup()
    u = space.from_controller(ana)
    back = space.to_controller(jnp.asarray(u), start)
    np.testing.assert_allclose(np.asarray(back.K), np.asarray(ana.K), rtol=1e-15)
    np.testing.assert_allclose(np.asarray(back.K_preview), np.asarray(ana.K_preview),
                               rtol=1e-15)
    np.testing.assert_allclose(np.abs(space.from_controller(start)[:4]), 1.0, rtol=1e-15)


def test_gradient_tuning_closes_most_of_the_gap_to_the_analytic_law(iso_c_roads):
    """40 Adam steps from the no-preview LQR, on fresh roads, cut the held-out gap to the
    exact optimum (the analytic law, 0.1 s of preview: 104 gains) by most of its size
    (measured: from 80.6 % to 14.6 %; experiments/preview_vs_analytic.py runs the full
    204-gain problem for minutes)."""
    from jaxsus.tuning import batched_terms, tune

    ana, start, model, obj, space = _preview_setup(100)
    road = jaxsus.iso_road("C", 20.0)
    held = (iso_c_roads,)
    score = batched_terms(space, obj, model)
    J = lambda c: float(score(jnp.asarray(space.from_controller(c))[None], held)["loss"][0])  # noqa: E731
    res = tune(model, road, objective=obj, n_roads=8, n_steps=1000, steps=40, lr=0.1,
               progress=False)
    gap0, gap = J(start) / J(ana) - 1, J(res.vic) / J(ana) - 1
    assert gap0 > 0.5
    assert 0 <= gap < 0.35 * gap0  # the analytic law is the optimum: no tuned law beats it


def test_a_time_budget_stops_cleanly():
    from jaxsus.tuning import tune

    _, start, model, obj, _ = _preview_setup()
    # 2 roads x 300 steps, as the CLI test below: the same tuning program
    res = tune(model, jaxsus.iso_road("C", 20.0), objective=obj, n_roads=2, n_steps=300,
               steps=10_000, lr=0.1, progress=False, time_budget=1e-3)
    assert len(res.history) == 1  # the first step ends past the budget
    with pytest.raises(jaxsus.JaxsusError, match="time budget must be > 0 s"):
        tune(model, jaxsus.iso_road("C", 20.0), objective=obj, time_budget=0.0)


def test_cli_tunes_a_preview_law_on_the_lq_objective(tmp_path, capsys):
    out = tmp_path / "t"
    code = main(["tune", "--controller", "preview", "--preview-horizon", "0.02",
                 "--objective", "lq", "--lq-weights", *map(str, W_LQ), "--terrain", "rigid",
                 "--n-roads", "2", "--duration", "0.3", "--steps", "3", "--n-heldout", "2",
                 "--heldout-duration", "0.3", "--heldout-every", "0", "--out", str(out),
                 "--no-progress"])
    assert code == 0
    txt = capsys.readouterr().out
    assert "preview law" in txt and "LQ cost" in txt
    c = jaxsus.Preview.from_json(str(out / "preview_tuned.json"))
    assert c.preview_steps == 20
    rep = json.loads((out / "heldout.json").read_text())
    costs = {k: v["lq_cost"] for k, v in rep["scenarios"][0]["controllers"].items()}
    assert costs["preview_lqr"] < costs["lqr"]  # preview pays on held-out roads
    assert main(["tune", "--objective", "lq", "--out", str(tmp_path / "u")]) == 2
    assert "--objective lq needs --lq-weights" in capsys.readouterr().err


# --- the VIC's tracked position reference (docs/model.md section 4.3) ---------------------

def test_tracked_reference_is_the_exact_low_pass_of_the_wheel(iso_c_roads):
    """z_ref[k+1] = z_ref[k] + (1 - exp(-2 pi f_ref dt)) ((z_u - z_u0)[k] - z_ref[k]),
    rebuilt from the trajectory's wheel positions; the force then uses x_e = z_s - z_ref."""
    f_ref = 0.8
    vic = jaxsus.VIC(reference="tracked", f_ref=f_ref)
    model = jaxsus.Model(terrain=jaxsus.Rigid(), controller=vic)
    tr = jaxsus.simulate(model, iso_c_roads[0], trajectory=True).trajectory
    rest = jaxsus.init_state(model, jnp.zeros(()))
    z_s0, z_u0 = float(rest.y[0]), float(rest.y[2])
    z_u = np.asarray(tr.z_u) - z_u0
    g = 1 - np.exp(-2 * np.pi * f_ref * DT)
    z_ref = np.zeros_like(z_u)
    for k in range(1, z_u.size):
        z_ref[k] = z_ref[k - 1] + g * (z_u[k - 1] - z_ref[k - 1])
    # the force of each period from the VIC law with that reference, by hand
    veh = jaxsus.Vehicle()
    z_s, v_s, v_u = np.asarray(tr.z_s) - z_s0, np.asarray(tr.v_s), np.asarray(tr.v_u)
    a_prev = np.r_[0.0, np.abs(np.asarray(tr.a_s))[:-1]]
    x = jaxsus.Deviation(z_s=jnp.asarray(z_s), v_s=jnp.asarray(v_s), z_u=jnp.asarray(z_u),
                         v_u=jnp.asarray(v_u), z_r=jnp.zeros_like(jnp.asarray(z_s)))
    absolute = jaxsus.VIC()
    F_hand = absolute.force(veh, x._replace(z_s=x.z_s - z_ref, z_u=x.z_u - z_ref),
                            jnp.asarray(a_prev))
    # x_e = z_s - z_ref while the deflection z_s - z_u is unchanged by the shift
    np.testing.assert_allclose(np.asarray(tr.F), np.asarray(F_hand), rtol=1e-9, atol=1e-9)


def test_tracked_reference_keeps_the_deflection_from_growing_with_the_road():
    """On a road that rises slowly (a ramp of 0.5 m over 8 s) the absolute reference holds
    the body down and the suspension deflects by the rise; the tracked one follows."""
    t = DT * np.arange(8000)
    road = 0.5 * t / t[-1]
    defl = {}
    for ref in ("absolute", "tracked"):
        m = jaxsus.Model(terrain=jaxsus.Rigid(), controller=jaxsus.VIC(reference=ref))
        defl[ref] = float(jaxsus.simulate(m, road).metrics.peak_susp_defl)
    assert defl["tracked"] < 0.2 * defl["absolute"]


def test_tracked_reference_round_trips_and_is_tuned():
    from jaxsus.tuning import VICSpace

    vic = jaxsus.VIC(reference="tracked", f_ref=0.3)
    back = jaxsus.VIC.from_dict(json.loads(json.dumps(vic.to_dict())))
    assert back.reference == "tracked" and float(back.f_ref) == 0.3
    assert "f_ref" in VICSpace.for_vic(vic, 420.0).keys
    assert "f_ref" not in VICSpace.for_vic(jaxsus.VIC(), 420.0).keys
    with pytest.raises(jaxsus.JaxsusError, match="reference must be one of"):
        jaxsus.VIC(reference="relative")
    with pytest.raises(jaxsus.JaxsusError, match="f_ref"):
        jaxsus.VIC(reference="tracked", f_ref=0.0)


def test_cli_tunes_linear_state_feedback(tmp_path, capsys):
    out = tmp_path / "lin"
    assert main(["tune", "--controller", "linear", "--objective", "lq", "--lq-weights",
                 *map(str, W_LQ), "--terrain", "rigid", "--n-roads", "2", "--duration", "0.3",
                 "--steps", "2", "--n-heldout", "2", "--heldout-duration", "0.3",
                 "--heldout-every", "0", "--out", str(out), "--no-progress"]) == 0
    assert "linear state feedback (the 4 state gains K)" in capsys.readouterr().out
    c = jaxsus.Preview.from_json(str(out / "linear_tuned.json"))
    assert c.preview_steps == 0 and np.all(np.isfinite(np.asarray(c.K)))
