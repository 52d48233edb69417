"""Time stepping against closed forms: exact linear solution, RK4 order 4, rest, float32.

Tolerances: docs/model.md's bars are kept as documented requirements; the assertions
are set at 10-100x the agreement measured on the CI machine class (stated per test).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sla

import jaxsus

CONTROLLERS = {"passive": lambda v: jaxsus.Passive(), "lqr": lambda v: jaxsus.LQR.design(v),
               "vic": lambda v: jaxsus.VIC(), "skyhook": lambda v: jaxsus.Skyhook()}


def _linear_rigid(v):
    """Absolute-coordinate passive quarter car on a rigid road: y' = A y + b z_r (no lift-off)."""
    m_s, m_u, k_s, c_s, k_t = (float(x) for x in (v.m_s, v.m_u, v.k_s, v.c_s, v.tire.k_t))
    A = np.array([[0, 1, 0, 0], [-k_s / m_s, -c_s / m_s, k_s / m_s, c_s / m_s], [0, 0, 0, 1],
                  [k_s / m_u, c_s / m_u, -(k_s + k_t) / m_u, -c_s / m_u]])
    b = np.array([0, 0, 0, k_t / m_u])
    return A, b


def _propagate(Phi, Gam, road):
    y = np.array([road[0], 0, road[0], 0])
    out = []
    for r in road:
        out.append(y)
        y = Phi @ y + Gam * r
    return np.array(out)


def _rel_errors(ours, exact, road):
    return [np.max(np.abs(ours[:, j] - exact[:, j])) / np.max(np.abs(exact[:, j] - road[0]))
            for j in range(4)]


@pytest.fixture(scope="module")
def passive_rigid_trajectory(vehicle, iso_c_roads):
    road = np.asarray(iso_c_roads[0])
    tr = jaxsus.simulate(jaxsus.Model(vehicle=vehicle, dt=1e-3), road, trajectory=True).trajectory
    assert np.all(np.asarray(tr.W) > 0)  # stays linear: no lift-off on this road
    ours = np.stack([np.asarray(tr.z_s), np.asarray(tr.v_s), np.asarray(tr.z_u),
                     np.asarray(tr.v_u)], axis=1)
    return road, ours


def test_passive_rigid_matches_matrix_exponential(vehicle, passive_rigid_trajectory):
    dt = 1e-3
    road, ours = passive_rigid_trajectory
    A, b = _linear_rigid(vehicle)
    M = np.zeros((5, 5))
    M[:4, :4], M[:4, 4] = A * dt, b * dt
    E = sla.expm(M)  # exact zero-order-hold discretisation
    exact = _propagate(E[:4, :4], E[:4, 4], road)
    # RK4's truncation error against the exact solution: measured 3.8e-7 worst (v_u; the
    # 11 Hz wheel mode has omega dt = 0.07).
    for j, err in enumerate(_rel_errors(ours, exact, road)):
        assert err < 1e-6, (j, err)


def test_passive_rigid_is_exactly_classical_rk4(vehicle, passive_rigid_trajectory):
    """On a linear system one classical RK4 step is a closed form: y+ = P(hA) y + h R(hA) b r
    with P(X) = I + X + X^2/2 + X^3/6 + X^4/24, R(X) = I + X/2 + X^2/6 + X^3/24. The
    scheme itself, not only its order: measured agreement 1.9e-14 relative (round-off)."""
    h = 1e-3
    road, ours = passive_rigid_trajectory
    A, b = _linear_rigid(vehicle)
    X, eye = A * h, np.eye(4)
    X2 = X @ X
    X3 = X2 @ X
    P = eye + X + X2 / 2 + X3 / 6 + X3 @ X / 24
    R = eye + X / 2 + X2 / 6 + X3 / 24
    rk4 = _propagate(P, h * R @ b, road)
    for j, err in enumerate(_rel_errors(ours, rk4, road)):
        assert err < 1e-12, (j, err)


def _free_response(model, y0, n_steps):
    st = jaxsus.init_state(model, jnp.zeros(()))
    st = st._replace(y=tuple(jnp.asarray(v, dtype=float) for v in y0))

    def body(s, _):
        s, _ = jaxsus.step(model, s, jnp.zeros(()))
        return s, None

    return np.asarray(jax.lax.scan(body, st, None, length=n_steps)[0].y)


def test_rk4_order_rigid(vehicle):
    T, y0 = 0.4, np.array([0.02, 0.0, -0.005, 0.1])
    A, _ = _linear_rigid(vehicle)
    exact = sla.expm(A * T) @ y0
    dts = np.array([8e-3, 4e-3, 2e-3, 1e-3])
    errs = [np.linalg.norm(_free_response(jaxsus.Model(vehicle=vehicle, dt=dt), y0,
                                          int(round(T / dt))) - exact) for dt in dts]
    order = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert order == pytest.approx(4.0, abs=0.2), (order, errs)  # measured 3.89 (fit)
    finest = np.log2(errs[-2] / errs[-1])  # measured 3.97: the asymptotic order
    assert finest == pytest.approx(4.0, abs=0.1), (finest, errs)


def test_rk4_order_soft_soil(vehicle, soil):
    # Nonlinear contact: reference by 64 sub-steps; period dt fixed, sub-steps refined.
    dt, n, y0 = 8e-3, 50, np.array([0.02, 0.0, -0.004, 0.1])
    eq = float(-jaxsus.static_sinkage(vehicle, soil))
    y0 = y0 + np.array([eq, 0, eq, 0])

    def run(sub):
        return _free_response(jaxsus.Model(vehicle=vehicle, terrain=soil, dt=dt, substeps=sub),
                              y0, n)

    ref = run(64)
    subs = np.array([1, 2, 4, 8])
    errs = [np.linalg.norm(run(s) - ref) for s in subs]
    order = -np.polyfit(np.log(subs), np.log(errs), 1)[0]
    assert order == pytest.approx(4.0, abs=0.25), (order, errs)  # measured 4.14 (fit)
    finest = np.log2(errs[-2] / errs[-1])  # measured 4.05
    assert finest == pytest.approx(4.0, abs=0.1), (finest, errs)


def test_default_scheme_within_half_percent_of_ten_substeps(vehicle, soil, iso_c_roads):
    # docs/model.md section 5's accuracy bar for the default integrator is 0.5 %; the
    # agreement reached is 8.5e-7 (LQR; 2.6e-7 VIC, 3.8e-8 passive): asserted at 1e-5.
    for name in ("passive", "lqr", "vic"):
        c = CONTROLLERS[name](vehicle)
        a = jaxsus.simulate(jaxsus.Model(vehicle=vehicle, terrain=soil, controller=c),
                            iso_c_roads).metrics.as_dict()
        b = jaxsus.simulate(jaxsus.Model(vehicle=vehicle, terrain=soil, controller=c, substeps=10),
                            iso_c_roads).metrics.as_dict()
        for k in jaxsus.METRIC_NAMES:
            np.testing.assert_allclose(a[k], b[k], rtol=5e-3, atol=0, err_msg=f"{name} {k}")
            np.testing.assert_allclose(a[k], b[k], rtol=1e-5, atol=0, err_msg=f"{name} {k}")


@pytest.mark.parametrize("terrain", ["rigid", "soft"])
@pytest.mark.parametrize("name", list(CONTROLLERS))
@pytest.mark.parametrize("level", [0.0, 0.3])
def test_static_equilibrium_is_kept(vehicle, soil, terrain, name, level):
    model = jaxsus.Model(vehicle=vehicle, terrain=jaxsus.Rigid() if terrain == "rigid" else soil,
                         controller=CONTROLLERS[name](vehicle))
    road = jnp.full((300,), level)
    res = jaxsus.simulate(model, road, trajectory=True)
    z_eq = level - float(jaxsus.static_sinkage(vehicle, model.terrain))
    tr = res.trajectory
    # Measured: positions exact (0), |F| <= 2.3e-11 N (LQR on soil: K ~ 1e5 N/m times
    # 1e-16 m of round-off), metrics <= 5.2e-15.
    assert np.max(np.abs(np.asarray(tr.z_s) - z_eq)) < 1e-15
    assert np.max(np.abs(np.asarray(tr.z_u) - z_eq)) < 1e-15
    assert np.max(np.abs(np.asarray(tr.F))) < 1e-9
    for k, val in res.metrics.as_dict().items():  # rms_force is F's RMS: F's bound
        assert abs(float(val)) < (1e-9 if k == "rms_force" else 5e-13), k


# The ISO 2631-1 comfort metrics in float32: the Wk filter's 0.4 Hz high pass has poles
# 1.8e-3 from z = 1 at dt = 1 ms, so float32 rounding of its coefficients and delays shifts
# the weighted RMS by up to 1.3e-4 (measured, passive; the simulated a_s itself agrees to
# 1.2e-6). Well within docs/model.md's 0.1 % float32 bar.
FLOAT32_COMFORT_RTOL = 3e-4
COMFORT_METRICS = ("wk_rms_body_acc", "vdv_body_acc")


def test_float32_matches_float64(vehicle, soil, iso_c_roads):
    # Measured worst relative difference 1.8e-6 (VIC peak deflection): asserted at 2e-5;
    # the comfort metrics: see FLOAT32_COMFORT_RTOL.
    for name in ("passive", "lqr", "vic"):
        model = jaxsus.Model(vehicle=vehicle, terrain=soil, controller=CONTROLLERS[name](vehicle))
        m64 = jaxsus.simulate(model, iso_c_roads).metrics
        m32 = jaxsus.simulate(model, iso_c_roads.astype(jnp.float32)).metrics
        assert m32.rms_body_acc.dtype == jnp.float32
        for k in jaxsus.METRIC_NAMES:
            a, b = np.asarray(getattr(m64, k)), np.asarray(getattr(m32, k))
            rtol = FLOAT32_COMFORT_RTOL if k in COMFORT_METRICS else 2e-5
            np.testing.assert_allclose(b, a, rtol=rtol, atol=0, err_msg=f"{name} {k}")


def test_batch_equals_single_road(vehicle, soil, iso_c_roads):
    model = jaxsus.Model(vehicle=vehicle, terrain=soil, controller=jaxsus.VIC())
    batch = jaxsus.simulate(model, iso_c_roads).metrics
    one = jaxsus.simulate(model, iso_c_roads[2]).metrics
    for k in jaxsus.METRIC_NAMES:
        # measured 5.6e-16; the comfort metrics 2.0e-13 (VDV; the Wk filter's 0.4 Hz high
        # pass, poles 1.8e-3 from z = 1, amplifies its own round-off, which differs between the
        # batched and the one-road code)
        rel = 1e-12 if k in COMFORT_METRICS else 1e-14
        assert float(getattr(batch, k)[2]) == pytest.approx(float(getattr(one, k)), rel=rel,
                                                            abs=0)


def test_checkpointed_segments_match(vehicle, soil, iso_c_roads):
    model = jaxsus.Model(vehicle=vehicle, terrain=soil, controller=jaxsus.VIC())
    a = jaxsus.simulate(model, iso_c_roads, trajectory=True)
    b = jaxsus.simulate(model, iso_c_roads, trajectory=True, remat_segment=300)  # 2000 % 300 != 0
    for k in jaxsus.METRIC_NAMES:  # measured 2.2e-16; trajectories bitwise equal
        np.testing.assert_allclose(np.asarray(getattr(b.metrics, k)),
                                   np.asarray(getattr(a.metrics, k)), rtol=1e-14)
    np.testing.assert_allclose(np.asarray(b.trajectory.a_s), np.asarray(a.trajectory.a_s),
                               rtol=1e-14, atol=1e-15)


def test_block_length_divides_the_road():
    """The forward scan runs in blocks of the largest divisor of n in 50-200 that is
    below n, or in one scan (None). Expected values worked out by hand."""
    from jaxsus._simulate import _block_length

    expected = {10_000: 200, 2000: 200, 1500: 150, 600: 200, 371: 53,  # 371 = 7 x 53
                150: 75, 100: 50, 997: None, 101: None, 60: None, 2: None, 1: None}
    for n, b in expected.items():
        assert _block_length(n) == b, n


@pytest.mark.parametrize("n", [2000, 1500])  # blocks of 200 and of 150 periods
def test_blocked_scan_equals_one_scan(vehicle, soil, iso_c_roads, monkeypatch, n):
    """Reading the road in blocks changes the loop, not one operation of a step."""
    from jaxsus import _simulate

    model = jaxsus.Model(vehicle=vehicle, terrain=soil, controller=jaxsus.VIC())
    roads = iso_c_roads[:, :n]
    a = jaxsus.simulate(model, roads, trajectory=True)
    monkeypatch.setattr(_simulate, "BLOCK_RANGE", (n + 1, n + 1))  # no divisor: one scan
    b = jaxsus.simulate(model, roads, trajectory=True)
    for k in jaxsus.METRIC_NAMES:
        np.testing.assert_array_equal(np.asarray(getattr(a.metrics, k)),
                                      np.asarray(getattr(b.metrics, k)))
    for x, y in zip(jax.tree.leaves(a.trajectory), jax.tree.leaves(b.trajectory), strict=True):
        assert x.shape == y.shape == (roads.shape[0], n)
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_vmap_over_parameter_sets(soil, iso_c_roads):
    # A batch of VIC damping values through one vmapped simulate equals one run per value.
    import equinox as eqx

    base = jaxsus.Model(terrain=soil, controller=jaxsus.VIC())
    values = jnp.array([1500.0, 2500.0, 4000.0])
    batched = jax.vmap(lambda c: jaxsus.simulate(eqx.tree_at(
        lambda m: m.controller.C_base, base, c), iso_c_roads).metrics.rms_body_acc)(values)
    assert batched.shape == (3, iso_c_roads.shape[0])
    for i, c in enumerate(np.asarray(values)):
        single = jaxsus.simulate(eqx.tree_at(lambda m: m.controller.C_base, base, float(c)),
                                 iso_c_roads).metrics.rms_body_acc
        np.testing.assert_allclose(np.asarray(batched[i]), np.asarray(single), rtol=1e-14)
    assert not np.allclose(np.asarray(batched[0]), np.asarray(batched[2]))
