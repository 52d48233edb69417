"""Time stepping against closed forms: exact linear solution, RK4 order 4, rest, float32."""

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


def test_passive_rigid_matches_matrix_exponential(vehicle, iso_c_roads):
    dt = 1e-3
    road = np.asarray(iso_c_roads[0])
    res = jaxsus.simulate(jaxsus.Model(vehicle=vehicle, dt=dt), road, trajectory=True)
    tr = res.trajectory
    assert np.all(np.asarray(tr.W) > 0)  # stays linear: no lift-off on this road
    A, b = _linear_rigid(vehicle)
    M = np.zeros((5, 5))
    M[:4, :4], M[:4, 4] = A * dt, b * dt
    E = sla.expm(M)  # exact zero-order-hold discretisation
    Phi, Gam = E[:4, :4], E[:4, 4]
    y = np.array([road[0], 0, road[0], 0])
    exact = []
    for r in road:
        exact.append(y)
        y = Phi @ y + Gam * r
    exact = np.array(exact)
    ours = np.stack([np.asarray(tr.z_s), np.asarray(tr.v_s), np.asarray(tr.z_u),
                     np.asarray(tr.v_u)], axis=1)
    for j in range(4):
        err = np.max(np.abs(ours[:, j] - exact[:, j])) / np.max(np.abs(exact[:, j] - road[0]))
        assert err < 1e-6, (j, err)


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
    assert order == pytest.approx(4.0, abs=0.2), (order, errs)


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
    assert order == pytest.approx(4.0, abs=0.25), (order, errs)


def test_default_scheme_within_half_percent_of_ten_substeps(vehicle, soil, iso_c_roads):
    # MODEL.md section 5's accuracy bar for the default integrator.
    for name in ("passive", "lqr", "vic"):
        c = CONTROLLERS[name](vehicle)
        a = jaxsus.simulate(jaxsus.Model(vehicle=vehicle, terrain=soil, controller=c),
                            iso_c_roads).metrics.as_dict()
        b = jaxsus.simulate(jaxsus.Model(vehicle=vehicle, terrain=soil, controller=c, substeps=10),
                            iso_c_roads).metrics.as_dict()
        for k in jaxsus.METRIC_NAMES:
            np.testing.assert_allclose(a[k], b[k], rtol=5e-3, atol=1e-12)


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
    assert np.max(np.abs(np.asarray(tr.z_s) - z_eq)) < 1e-12
    assert np.max(np.abs(np.asarray(tr.z_u) - z_eq)) < 1e-12
    assert np.max(np.abs(np.asarray(tr.F))) < 1e-8
    for k, val in res.metrics.as_dict().items():
        assert abs(float(val)) < 1e-9, k


def test_float32_matches_float64(vehicle, soil, iso_c_roads):
    for name in ("passive", "lqr", "vic"):
        model = jaxsus.Model(vehicle=vehicle, terrain=soil, controller=CONTROLLERS[name](vehicle))
        m64 = jaxsus.simulate(model, iso_c_roads).metrics
        m32 = jaxsus.simulate(model, iso_c_roads.astype(jnp.float32)).metrics
        assert m32.rms_body_acc.dtype == jnp.float32
        for k in jaxsus.METRIC_NAMES:
            a, b = np.asarray(getattr(m64, k)), np.asarray(getattr(m32, k))
            np.testing.assert_allclose(b, a, rtol=1e-3, atol=1e-7, err_msg=f"{name} {k}")


def test_batch_equals_single_road(vehicle, soil, iso_c_roads):
    model = jaxsus.Model(vehicle=vehicle, terrain=soil, controller=jaxsus.VIC())
    batch = jaxsus.simulate(model, iso_c_roads).metrics
    one = jaxsus.simulate(model, iso_c_roads[2]).metrics
    for k in jaxsus.METRIC_NAMES:
        assert float(getattr(batch, k)[2]) == pytest.approx(float(getattr(one, k)), rel=1e-12)


def test_checkpointed_segments_match(vehicle, soil, iso_c_roads):
    model = jaxsus.Model(vehicle=vehicle, terrain=soil, controller=jaxsus.VIC())
    a = jaxsus.simulate(model, iso_c_roads, trajectory=True)
    b = jaxsus.simulate(model, iso_c_roads, trajectory=True, remat_segment=300)  # 2000 % 300 != 0
    for k in jaxsus.METRIC_NAMES:
        np.testing.assert_allclose(np.asarray(getattr(b.metrics, k)),
                                   np.asarray(getattr(a.metrics, k)), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(b.trajectory.a_s), np.asarray(a.trajectory.a_s),
                               rtol=1e-12, atol=1e-14)


def test_vmap_over_parameter_sets(soil, iso_c_roads):
    # A batch of VIC damping values through one vmapped simulate equals one run per value.
    import equinox as eqx

    base = jaxsus.Model(terrain=soil, controller=jaxsus.VIC())
    values = jnp.array([1500.0, 2500.0, 4000.0])
    batched = jax.vmap(lambda c: jaxsus.simulate(
        eqx.tree_at(lambda m: m.controller.C_base, base, c), iso_c_roads).metrics.rms_body_acc)(values)
    assert batched.shape == (3, iso_c_roads.shape[0])
    for i, c in enumerate(np.asarray(values)):
        single = jaxsus.simulate(eqx.tree_at(lambda m: m.controller.C_base, base, float(c)),
                                 iso_c_roads).metrics.rms_body_acc
        np.testing.assert_allclose(np.asarray(batched[i]), np.asarray(single), rtol=1e-12)
    assert not np.allclose(np.asarray(batched[0]), np.asarray(batched[2]))
