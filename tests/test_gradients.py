"""Reverse-mode gradients of every metric against central finite differences (float64).

One jacrev over the six metrics per parameter group; finite differences of the
same forward function (one compile, then cached).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsus


def _metric_vector(m):
    return jnp.stack([jnp.mean(getattr(m, k)) for k in jaxsus.METRIC_NAMES])


def _check(f, theta, rel_step=1e-6, rtol=2e-4):
    theta = jnp.asarray(theta, dtype=jnp.float64)
    J = np.asarray(jax.jit(jax.jacrev(f))(theta))
    f_jit = jax.jit(f)
    assert np.all(np.isfinite(J))
    for i in range(theta.shape[0]):
        h = rel_step * max(abs(float(theta[i])), 1e-3)
        e = jnp.zeros_like(theta).at[i].set(h)
        fd = (np.asarray(f_jit(theta + e)) - np.asarray(f_jit(theta - e))) / (2 * h)
        for j, k in enumerate(jaxsus.METRIC_NAMES):
            scale = abs(fd[j]) + 1e-6 * np.max(np.abs(fd)) + 1e-12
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

    _check(f, [420.0, 40e3, 2.5e3, 230e3, 0.7, 5.27e3, 1515.04e3])


def test_gradients_vic_parameters(short_roads):
    base = jaxsus.Model(terrain=jaxsus.get_soil("sandy_loam_15"), controller=jaxsus.VIC())
    names = ("M_base", "C_base", "K_base", "alpha", "beta", "gamma", "lambda_", "epsilon")

    def f(th):
        m = eqx.tree_at(lambda m: tuple(getattr(m.controller, n) for n in names), base, tuple(th))
        return _metric_vector(jaxsus.simulate(m, short_roads).metrics)

    v = jaxsus.VIC()
    _check(f, [float(getattr(v, n)) for n in names])


def test_gradients_through_lqr_design(short_roads):
    vehicle = jaxsus.Vehicle()

    def f(th):
        q1, q2, q3, m_s = th
        veh = eqx.tree_at(lambda v: v.m_s, vehicle, m_s)
        m = jaxsus.Model(vehicle=veh, terrain=jaxsus.Rigid(),
                         controller=jaxsus.LQR.design(veh, q1, q2, q3))
        return _metric_vector(jaxsus.simulate(m, short_roads).metrics)

    _check(f, [0.8, 1000.0, 1000.0, 420.0])


def test_gradient_is_finite_on_a_flat_road():
    # All metrics are 0 at rest (sqrt at 0, max at a tie): the guarded gradient stays finite.
    model = jaxsus.Model(terrain=jaxsus.get_soil(), controller=jaxsus.VIC())
    g = jax.grad(lambda c: jaxsus.simulate(eqx.tree_at(lambda m: m.controller.C_base, model, c),
                                           jnp.zeros(50)).metrics.rms_body_acc)(2500.0)
    assert np.isfinite(float(g))
