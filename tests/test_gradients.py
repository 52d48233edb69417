"""Reverse-mode gradients of every metric against central finite differences (float64).

One jacrev over every metric per parameter group; finite differences of the
same forward function (one compile, then cached). Relative step 1e-5: at 1e-6 the
differences' round-off dominates (1.3e-5 worst). The tolerances were set at about 20x
the worst disagreement measured on earlier roads (9.4e-7 vehicle and soil, 8.0e-8 VIC,
8.3e-10 through the LQR design). On the 2 x 600 `short_roads` below, with the suite's
compiler settings, the worst measured is 2.2e-6, 4.8e-7 and 3.2e-9: 9x, 4.1x and 6.2x
under the tolerances (2e-5, 2e-6, 2e-8); at 300 steps the VIC's margin fell to 2.9x.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxpr_check import scan_depth

import jaxsus
from jaxsus._metrics import RANGE_METRICS


COMFORT_METRICS = ("wk_rms_body_acc", "vdv_body_acc")


def _metric_vector(m):
    return jnp.stack([jnp.mean(getattr(m, k)) for k in jaxsus.METRIC_NAMES])


def _check(f, theta, rtol, rel_step=1e-5, args=(), jac=None):
    """jacrev of f(theta, *args) (`jac`: that jacobian already jitted) against central
    differences of f in theta."""
    theta = jnp.asarray(theta, dtype=jnp.float64)
    jac = jax.jit(jax.jacrev(f)) if jac is None else jac
    J = np.asarray(jac(theta, *args))
    f_jit = jax.jit(f)
    assert np.all(np.isfinite(J))
    f0 = np.abs(np.asarray(f_jit(theta, *args)))
    for i in range(theta.shape[0]):
        h = rel_step * max(abs(float(theta[i])), 1e-3)
        e = jnp.zeros_like(theta).at[i].set(h)
        fd = (np.asarray(f_jit(theta + e, *args)) - np.asarray(f_jit(theta - e, *args))) / (2 * h)
        for j, k in enumerate(jaxsus.METRIC_NAMES):
            scale = abs(fd[j]) + 1e-6 * np.max(np.abs(fd)) + 1e-12
            if k in COMFORT_METRICS:
                # The Wk filter's 0.4 Hz high pass amplifies round-off to ~1e-14 of the value
                # (tests/test_batches.py): the differences' own error, where the slope is ~0.
                scale += 5e-14 * f0[j] / h / rtol
            assert abs(J[j, i] - fd[j]) <= rtol * scale, (i, k, J[j, i], fd[j])


@pytest.fixture(scope="module")
def short_roads():
    return jaxsus.generate_roads(21, jaxsus.iso_road("C", 20.0), 2, 600, 1e-3)


def test_gradients_vehicle_and_soil(short_roads):
    # Skyhook so the power metrics are non-zero; soft soil so the contact gradient is used.
    base = jaxsus.Model(vehicle=jaxsus.Vehicle(), terrain=jaxsus.get_soil("sandy_loam_15"),
                        controller=jaxsus.Skyhook())

    def f(th):
        m = eqx.tree_at(lambda m: (m.vehicle.m_s, m.vehicle.k_s, m.vehicle.c_s,
                                   m.vehicle.tire.k_t, m.terrain.n, m.terrain.k_c,
                                   m.terrain.k_phi), base, tuple(th))
        return _metric_vector(jaxsus.simulate(m, short_roads).metrics)

    _check(f, [420.0, 40e3, 2.5e3, 230e3, 0.7, 5.27e3, 1515.04e3], rtol=2e-5)


VIC_NAMES = ("M_base", "C_base", "K_base", "alpha", "beta", "gamma", "lambda_", "epsilon")


def _vic_metric_vector(th, roads):
    """Every metric's mean over the roads against the VIC's parameters, on soft soil."""
    base = jaxsus.Model(terrain=jaxsus.get_soil("sandy_loam_15"), controller=jaxsus.VIC())
    m = eqx.tree_at(lambda m: tuple(getattr(m.controller, n) for n in VIC_NAMES), base,
                    tuple(th))
    return _metric_vector(jaxsus.simulate(m, roads).metrics)


# One jitted jacobian for the two tests below (the roads an argument, not a constant): the
# float64 program is compiled once for both.
_vic_jacobian = jax.jit(jax.jacrev(_vic_metric_vector))


def test_gradients_vic_parameters(short_roads):
    v = jaxsus.VIC()
    _check(_vic_metric_vector, [float(getattr(v, n)) for n in VIC_NAMES], rtol=2e-6,
           args=(short_roads,), jac=_vic_jacobian)


def test_float32_gradients_agree_with_float64(short_roads):
    """jacrev of every metric over the VIC's parameters with float32 roads and parameters
    (the whole run in float32) against the same in float64. Measured: the six core and
    power metrics agree to 1.6e-5 relative entry by entry (rms_tire_defl's worst; 4.5e-6
    for rms_body_acc), the comfort pair to 3.0e-5 of its row's largest entry (entry by
    entry 6e-3 on entries 1e-3 of the largest: the Wk filter's 0.4 Hz high pass, poles
    1.8e-3 from z = 1, amplifies float32 rounding, tests/test_dynamics.py). Asserted 1e-4
    and 3e-4: far inside float32's 1e-3 level, far outside float64's agreement with itself."""
    jac = _vic_jacobian
    th = np.array([float(getattr(jaxsus.VIC(), n)) for n in VIC_NAMES])
    J64 = np.asarray(jac(jnp.asarray(th), jnp.asarray(short_roads, jnp.float64)))
    J32 = np.asarray(jac(jnp.asarray(th, jnp.float32), jnp.asarray(short_roads, jnp.float32)))
    assert J32.dtype == np.float32 and J64.dtype == np.float64
    assert np.all(np.isfinite(J32))
    for j, k in enumerate(jaxsus.METRIC_NAMES):
        # the ideal actuator never saturates, and these roads stay inside the model's range
        # (the fractions are piecewise constant; no end stop): 0 in both
        if k == "saturation_fraction" or k in RANGE_METRICS:
            assert np.all(J64[j] == 0) and np.all(J32[j] == 0)
            continue
        assert np.max(np.abs(J64[j])) > 0, k
        if k in COMFORT_METRICS:
            err = np.max(np.abs(J32[j] - J64[j])) / np.max(np.abs(J64[j]))
            assert err < 3e-4, (k, err)
        else:
            np.testing.assert_allclose(J32[j], J64[j], rtol=1e-4, atol=0, err_msg=k)
    assert not np.array_equal(J32.astype(np.float64), J64)  # two precisions, two answers


def test_gradients_through_lqr_design(short_roads):
    vehicle = jaxsus.Vehicle()

    def f(th):
        q1, q2, q3, m_s = th
        veh = eqx.tree_at(lambda v: v.m_s, vehicle, m_s)
        m = jaxsus.Model(vehicle=veh, terrain=jaxsus.Rigid(),
                         controller=jaxsus.LQR.design(veh, q1, q2, q3))
        return _metric_vector(jaxsus.simulate(m, short_roads).metrics)

    _check(f, [0.8, 1000.0, 1000.0, 420.0], rtol=2e-8)


def test_gradient_on_a_flat_road_is_exactly_zero():
    # At rest every metric is 0 whatever the parameters (sqrt at 0, max at a tie): the
    # function is constant, so its derivative is exactly 0 (and so is the central
    # difference); the guarded gradient must give that, not NaN.
    model = jaxsus.Model(terrain=jaxsus.get_soil(), controller=jaxsus.VIC())

    def f(th):
        m = eqx.tree_at(lambda m: (m.controller.C_base, m.vehicle.k_s, m.terrain.n), model,
                        tuple(th))
        return _metric_vector(jaxsus.simulate(m, jnp.zeros(50)).metrics)

    theta = jnp.array([2500.0, 40e3, 0.7])
    J = np.asarray(jax.jacrev(f)(theta))
    # 0 up to the round-off of the soft-soil equilibrium (the contact's exp(m log z) and
    # the static sinkage's pow round differently: measured 8.6e-16 m/s^2). rms_force is in
    # N: the same round-off times m_s (measured 5.4e-13 N; d/dn 2.5e-12 N).
    tol = np.where(np.array(jaxsus.METRIC_NAMES) == "rms_force", 1e-11, 1e-14)[:, None]
    assert np.all(np.abs(np.asarray(f(theta))) < tol[:, 0]), np.asarray(f(theta))  # per metric
    for i in range(3):  # the function is flat: 0, or round-off of the equilibrium (soil n)
        e = jnp.zeros(3).at[i].set(1e-3 * float(theta[i]))
        for th in (theta + e, theta - e):
            assert np.all(np.abs(np.asarray(f(th))) < tol[:, 0]), (i, np.asarray(f(th)))
    # 0 up to the round-off of the soft-soil equilibrium (measured 1.4e-15 in
    # d rms_body_acc / d n, where rms_body_acc itself is the 8.6e-16 round-off above).
    assert np.all(np.abs(J) <= tol), J


def test_gradient_on_a_nearly_flat_road():
    # Just off rest (a 1 um road): the guarded branches are not taken, the gradient is
    # the true one. The metrics barely depend on the parameters here, so the differences
    # need a larger step (3e-3 relative: measured 4e-7 worst; 1e-5 at a 1e-4 step).
    model = jaxsus.Model(terrain=jaxsus.get_soil(), controller=jaxsus.VIC())
    road = 1e-6 * jnp.sin(jnp.linspace(0.0, 6.0, 50))

    def f(th):
        m = eqx.tree_at(lambda m: (m.controller.C_base, m.vehicle.k_s), model, tuple(th))
        return _metric_vector(jaxsus.simulate(m, road).metrics)

    _check(f, [2500.0, 40e3], rtol=1e-5, rel_step=3e-3)


# --- the step's clipping (jaxsus/_select.py) --------------------------------------------

_EDGES = [np.nan, -np.inf, -2.0, -0.0, 0.0, 0.3, 0.5, 1.0, 1.5, np.inf]


def test_select_clipping_has_jnps_values():
    """clip / at_most / at_least give jnp.clip / minimum / maximum's values, NaN and inf
    included, in both float widths."""
    from jaxsus._select import at_least, at_most, clip

    for dtype in (jnp.float64, jnp.float32):
        big = float(jnp.finfo(dtype).max)
        x = jnp.asarray(_EDGES + [-big, big], dtype)
        for ours, ref in ((clip(x, 0.0, 1.0), jnp.clip(x, 0.0, 1.0)),
                          (at_most(x, 0.5), jnp.minimum(x, 0.5)),
                          (at_least(x, 0.5), jnp.maximum(x, 0.5))):
            assert ours.dtype == dtype
            np.testing.assert_array_equal(np.asarray(ours), np.asarray(ref))


def test_select_clipping_gradients_match_finite_differences():
    """Away from the limits the derivative is 1 inside and 0 outside (central differences);
    bounds that are arrays get theirs where they are the answer."""
    from jaxsus._select import at_least, at_most, clip

    x = jnp.array([-2.0, 0.3, 0.7, 1.5])
    lo, hi = jnp.float64(0.0), jnp.float64(1.0)
    for f in (lambda x, lo, hi: clip(x, lo, hi), lambda x, lo, hi: at_most(x, hi),
              lambda x, lo, hi: at_least(x, lo)):
        g = jax.vmap(jax.grad(f, argnums=(0, 1, 2)), in_axes=(0, None, None))(x, lo, hi)
        h = 1e-6
        for k in range(3):
            def shifted(s, k=k, f=f):
                a = [x, lo, hi]
                a[k] = a[k] + s
                return np.asarray(f(*a))
            fd = (shifted(h) - shifted(-h)) / (2 * h)
            np.testing.assert_allclose(np.asarray(g[k]), fd, atol=1e-9)


def test_clip_gradient_stores_one_mask():
    """Reverse mode through a clip of a per-lane scalar (as in the step) stores one boolean
    mask (lo < x < hi), where jnp.clip stores its tie weights as float arrays."""
    from jax._src.ad_checkpoint import saved_residuals

    from jaxsus._select import clip

    def computed(f):  # residuals computed by the function (not its inputs or constants)
        return [r for r, why in saved_residuals(f, 0.7, 2.0)
                if not why.startswith(("from the argument", "from a literal", "from a constant"))
                and r.shape == ()]

    ours = computed(lambda x, s: clip(s * x, 0.0, 1.0) * s)
    ref = computed(lambda x, s: jnp.clip(s * x, 0.0, 1.0) * s)
    assert [r.dtype for r in ours if r.dtype == jnp.bool_] == [jnp.bool_]
    assert sum(r.dtype != jnp.bool_ for r in ours) < sum(r.dtype != jnp.bool_ for r in ref)


def test_gradient_recomputes_the_command_rather_than_storing_it():
    """The step checkpoints the controller's command: reverse mode keeps its inputs and
    recomputes it, so no intermediate of the command (VIC: its impedances, limits and
    ratios) is among the values stored per period; the gradient itself is checked
    against finite differences above."""
    from jax._src.ad_checkpoint import saved_residuals

    from jaxsus._simulate import cast_model as _cast
    from jaxsus._step import init_state, step

    model = _cast(jaxsus.Model(controller=jaxsus.VIC()), jnp.float64)
    names = ("C_base", "M_base", "K_base", "alpha", "beta", "gamma", "lambda_", "epsilon")
    p0 = tuple(getattr(model.controller, n) for n in names)
    state = init_state(model, jnp.zeros(()))

    def one_period(p, st):
        m = eqx.tree_at(lambda m: tuple(getattr(m.controller, n) for n in names), model,
                        tuple(p))
        new, _ = step(m, st, jnp.asarray(0.01))
        return new.y, new.memory, new.observers[0]["rms_body_acc"]  # the sum of a_s^2

    stored = [why for _, why in saved_residuals(one_period, p0, state)]
    assert stored  # the period does store something (its contact gains, say)
    command = ("(VIC.force)", "(VIC.impedance)", "_select.py")
    assert not [why for why in stored if any(c in why for c in command)], stored


def test_derivatives_of_the_blocked_forward_go_through_one_plain_scan(iso_c_roads):
    """Without remat the forward reads the road in blocks (a scan of scans), but its
    derivatives (jvp, and so grad) run one plain scan: blocks would copy every stored
    value twice in reverse mode. Values, trajectories and tangents are those of the
    blocked run and of the checkpointed (remat) path, which has no custom rule."""
    model = jaxsus.Model(terrain=jaxsus.get_soil("sandy_loam_15"), controller=jaxsus.VIC())
    roads = iso_c_roads[:3, :1000]  # blocks of 200 periods

    def run(c, **kw):
        m = eqx.tree_at(lambda m: m.controller.C_base, model, c)
        return jaxsus.simulate(m, roads, trajectory=True, **kw)

    c0, t0 = jnp.float64(2500.0), jnp.float64(1.0)
    assert scan_depth(jax.make_jaxpr(run)(c0).jaxpr) == 2
    assert scan_depth(jax.make_jaxpr(lambda c, t: jax.jvp(run, (c,), (t,)))(c0, t0).jaxpr) == 1

    ref = run(c0)
    out, tan = jax.jit(lambda c, t: jax.jvp(run, (c,), (t,)))(c0, t0)
    for k in ref.metrics.names:  # rounding: XLA fuses the jvp program differently (the Wk
        # high pass amplifies it to ~4e-14 in the comfort metrics, ~2e-13 in the suite's
        # less-optimised compile, tests/conftest.py)
        np.testing.assert_allclose(np.asarray(getattr(out.metrics, k)),
                                   np.asarray(getattr(ref.metrics, k)), rtol=5e-13)
    for x, y in zip(jax.tree.leaves(out.trajectory), jax.tree.leaves(ref.trajectory),
                    strict=True):
        assert x.shape == y.shape == roads.shape  # under jit(vmap): see _blocks_forward_jvp
        # rounding only (the Wk-weighted a_w: ~3e-12 of its largest value)
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-12,
                                   atol=1e-11 * float(np.max(np.abs(y))))
    _, tan_remat = jax.jit(lambda c, t: jax.jvp(lambda c: run(c, remat_segment=300),
                                                (c,), (t,)))(c0, t0)
    for k in ref.metrics.names:
        np.testing.assert_allclose(np.asarray(getattr(tan.metrics, k)),
                                   np.asarray(getattr(tan_remat.metrics, k)), rtol=1e-10,
                                   atol=1e-300)
    np.testing.assert_allclose(np.asarray(tan.trajectory.a_s),
                               np.asarray(tan_remat.trajectory.a_s), rtol=1e-10,
                               atol=1e-14 * float(np.max(np.abs(tan_remat.trajectory.a_s))))


def test_no_second_derivative_on_soft_soil():
    """README: first derivatives only; on soft soil a second derivative fails with a clear
    error (the contact solve's derivative rule is not differentiable), not a wrong number."""
    roads = jaxsus.generate_roads(0, jaxsus.iso_road(), 2, 300, 1e-3)  # the suite's standard shape

    def f(c):
        m = jaxsus.Model(terrain=jaxsus.get_soil("sandy_loam_15"), controller=jaxsus.VIC())
        m = eqx.tree_at(lambda m: m.controller.C_base, m, c)
        return jnp.mean(jaxsus.simulate(m, roads).metrics.rms_body_acc)

    assert np.isfinite(float(jax.grad(f)(2500.0)))
    with pytest.raises(ValueError, match="differentiat"):
        jax.grad(jax.grad(f))(2500.0)
