"""LQR (MODEL.md section 4) against scipy and python-control; refusal; gradients."""

import control
import jax
import numpy as np
import pytest
import scipy.linalg as sla

import jaxsus


def _np(d):
    return [np.asarray(x) for x in (d.A, d.B, d.Q, d.R, d.N)]


@pytest.mark.parametrize("weights", [(0.8, 1000.0, 1000.0), (2.0, 5e4, 10.0), (0.1, 1.0, 1e5)])
@pytest.mark.parametrize("vehicle_kw", [{}, {"m_s": 300.0, "c_s": 1500.0, "k_s": 25e3}])
def test_lqr_against_scipy_and_python_control(weights, vehicle_kw):
    v = jaxsus.Vehicle(**vehicle_kw)
    d = jaxsus.lqr_design(v, *weights)
    A, B, Q, R, N = _np(d)
    # Independent construction of the paper's cost from its definition.
    m_s, m_u, k_s, c_s, k_t = (float(x) for x in (v.m_s, v.m_u, v.k_s, v.c_s, v.tire.k_t))
    A_ind = np.array([[0, 1, 0, -1], [-k_s / m_s, -c_s / m_s, 0, c_s / m_s], [0, 0, 0, 1],
                      [k_s / m_u, c_s / m_u, -k_t / m_u, -c_s / m_u]])
    C = A_ind[1:2]
    D = np.array([[1 / m_s]])
    q1, q2, q3 = weights
    np.testing.assert_allclose(A, A_ind, rtol=1e-14)
    np.testing.assert_allclose(Q, q1 * C.T @ C + np.diag([q2, 0, q3, 0]), rtol=1e-14)
    np.testing.assert_allclose(R, q1 * D.T @ D, rtol=1e-14)
    np.testing.assert_allclose(N, q1 * C.T @ D, rtol=1e-14)
    S_sp = sla.solve_continuous_are(A, B, Q, R, s=N)
    K_sp = np.linalg.solve(R, B.T @ S_sp + N.T)[0]
    K_ct, S_ct, E_ct = control.lqr(A, B, Q, R, N)
    scale = np.abs(S_sp).max()
    np.testing.assert_allclose(np.asarray(d.S), S_sp, rtol=1e-8, atol=1e-10 * scale)
    np.testing.assert_allclose(np.asarray(d.S), S_ct, rtol=1e-8, atol=1e-10 * scale)
    np.testing.assert_allclose(np.asarray(d.K), K_sp, rtol=1e-8)
    np.testing.assert_allclose(np.asarray(d.K), np.asarray(K_ct)[0], rtol=1e-8)
    E = d.closed_loop_eigenvalues
    E_ct = np.asarray(E_ct)
    for e in E:  # same spectrum, order-free
        assert np.min(np.abs(E_ct - e)) <= 1e-8 * abs(e)
    assert np.all(E.real < 0)
    assert np.all(np.linalg.eigvalsh(np.asarray(d.S)) > 0)


@pytest.mark.parametrize("weights,match", [((0.8, 0.0, 0.0), "imaginary axis"),
                                           ((0.0, 1000.0, 1000.0), "R > 0"),
                                           ((-1.0, 1000.0, 1000.0), "R > 0"),
                                           ((0.8, -5.0, 1000.0), "semidefinite"),
                                           ((0.8, float("nan"), 1.0), "finite")])
def test_lqr_refuses_ill_posed_weights(weights, match):
    with pytest.raises(jaxsus.RiccatiError if "finite" not in match else jaxsus.JaxsusError,
                       match=match):
        jaxsus.lqr_design(jaxsus.Vehicle(), *weights)


def test_scipy_also_has_no_solution_for_q2_q3_zero():
    d = jaxsus.lqr_design(jaxsus.Vehicle(), 0.8, 1.0, 1.0)
    A, B, Q, R, N = _np(d)
    Q0 = Q - np.diag([1.0, 0, 1.0, 0])
    with pytest.raises((np.linalg.LinAlgError, ValueError)):
        sla.solve_continuous_are(A, B, Q0, R, s=N)


def test_lqr_gain_gradients_against_finite_differences():
    def K_of(theta):
        q1, q2, q3, m_s, k_t = theta
        v = jaxsus.Vehicle(m_s=m_s, tire=jaxsus.Tire(k_t=k_t))
        return jaxsus.lqr_design(v, q1, q2, q3).K

    theta = np.array([0.8, 1000.0, 1000.0, 420.0, 230e3])
    J = np.asarray(jax.jacrev(K_of)(theta))
    for i in range(len(theta)):
        h = 1e-5 * theta[i]
        e = np.zeros_like(theta)
        e[i] = h
        fd = (np.asarray(K_of(theta + e)) - np.asarray(K_of(theta - e))) / (2 * h)
        np.testing.assert_allclose(J[:, i], fd, rtol=1e-5, atol=1e-8 * np.abs(fd).max())


@pytest.mark.parametrize("weights", [(0.8, 1000.0, 1000.0), (2.0, 1e4, 1000.0)])
def test_lqr_design_in_float32(weights):
    # float32 matrices leave ~1e-7 relative cancellation error in Q - N R^-1 N': valid
    # weights must not be refused, and the gain must match float64 to float32 accuracy.
    import jax.numpy as jnp

    v64 = jaxsus.Vehicle()
    v32 = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), v64)
    K32 = np.asarray(jaxsus.lqr_design(v32, *weights).K)
    K64 = np.asarray(jaxsus.lqr_design(v64, *weights).K)
    np.testing.assert_allclose(K32, K64, rtol=2e-3)
