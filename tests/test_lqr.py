"""LQR (docs/model.md section 4) against scipy and python-control; refusal; gradients.

The plant matrices are built here from the equations of motion (docs/model.md section 2),
never taken from jaxsus, and both Riccati solvers run on them. Measured agreement of
jaxsus's design with scipy/python-control: K 3e-13, S 6.6e-13 (relative, elementwise),
closed-loop eigenvalues 4e-13; asserted at 30x-100x that.
"""

import control
import jax
import numpy as np
import pytest
import scipy.linalg as sla

import jaxsus


def _eom_state_space(v):
    """(A, B, B_w, C, D) from docs/model.md section 2, in the LQR state of section 4.

    x = [z_s - z_u, v_s, (z_u - z_u0) - (z_r - z_r0), v_u], u = F, w = dz_r/dt. On a rigid
    road without lift-off W - W_s = k_t ((z_r - z_r0) - (z_u - z_u0)) = -k_t x3. The
    equations are linear, so each column is the derivative for a unit state or input.
    """
    m_s, m_u, k_s, c_s, k_t = (float(x) for x in (v.m_s, v.m_u, v.k_s, v.c_s, v.tire.k_t))

    def deriv(x, F, w):
        x1, vs, x3, vu = x
        a_s = (-k_s * x1 - c_s * (vs - vu) + F) / m_s
        a_u = (k_s * x1 + c_s * (vs - vu) - F + (-k_t * x3)) / m_u
        return np.array([vs - vu, a_s, vu - w, a_u]), a_s

    eye, zero = np.eye(4), np.zeros(4)
    A = np.column_stack([deriv(eye[j], 0.0, 0.0)[0] for j in range(4)])
    C = np.array([[deriv(eye[j], 0.0, 0.0)[1] for j in range(4)]])
    B = deriv(zero, 1.0, 0.0)[0][:, None]
    B_w = deriv(zero, 0.0, 1.0)[0][:, None]
    D = np.array([[deriv(zero, 1.0, 0.0)[1]]])
    return A, B, B_w, C, D


def _cost(C, D, q1, q2, q3):
    """Q = q1 C'C + diag(q2, 0, q3, 0), R = q1 D'D, N = q1 C'D (J = q1 a_s^2 + ...)."""
    Q = q1 * (C.T @ C) + np.diag([q2, 0.0, q3, 0.0])  # q1 * (c_i c_j): exactly symmetric
    return Q, q1 * (D.T @ D), q1 * (C.T @ D)


def test_state_space_from_the_equations_of_motion():
    for kw in ({}, {"m_s": 300.0, "m_u": 40.0, "c_s": 1500.0, "k_s": 25e3,
                    "tire": jaxsus.Tire(k_t=180e3)}):
        v = jaxsus.Vehicle(**kw)
        ours = jaxsus.rigid_state_space(v)
        for name, got, want in zip("A B B_w C D".split(), ours, _eom_state_space(v)):
            np.testing.assert_allclose(np.asarray(got), want, rtol=1e-15, atol=0, err_msg=name)


@pytest.mark.parametrize("weights", [(0.8, 1000.0, 1000.0), (2.0, 5e4, 10.0), (0.1, 1.0, 1e5)])
@pytest.mark.parametrize("vehicle_kw", [{}, {"m_s": 300.0, "c_s": 1500.0, "k_s": 25e3}])
def test_lqr_against_scipy_and_python_control(weights, vehicle_kw):
    v = jaxsus.Vehicle(**vehicle_kw)
    d = jaxsus.lqr_design(v, *weights)
    A, B, _, C, D = _eom_state_space(v)
    Q, R, N = _cost(C, D, *weights)
    # jaxsus's own matrices are the ones derived here (B included).
    for name, got, want in (("A", d.A, A), ("B", d.B, B), ("Q", d.Q, Q), ("R", d.R, R),
                            ("N", d.N, N)):
        np.testing.assert_allclose(np.asarray(got), want, rtol=1e-14, atol=0, err_msg=name)
    # Independent solves on the independent matrices.
    S_sp = sla.solve_continuous_are(A, B, Q, R, s=N)
    K_sp = np.linalg.solve(R, B.T @ S_sp + N.T)[0]
    K_ct, S_ct, E_ct = control.lqr(A, B, Q, R, N)
    scale = np.abs(S_sp).max()
    np.testing.assert_allclose(np.asarray(d.S), S_sp, rtol=2e-11, atol=1e-14 * scale)
    np.testing.assert_allclose(np.asarray(d.S), S_ct, rtol=2e-11, atol=1e-14 * scale)
    np.testing.assert_allclose(np.asarray(d.K), K_sp, rtol=1e-11)
    np.testing.assert_allclose(np.asarray(d.K), np.asarray(K_ct)[0], rtol=1e-11)
    E = d.closed_loop_eigenvalues
    E_ct = np.asarray(E_ct)
    E_sp = np.linalg.eigvals(A - B @ K_sp[None, :])
    assert len(E) == 4
    for e in E:  # same spectrum, order-free
        assert np.min(np.abs(E_ct - e)) <= 1e-11 * abs(e)
        assert np.min(np.abs(E_sp - e)) <= 1e-11 * abs(e)
    assert np.all(E.real < 0)
    assert np.all(np.linalg.eigvalsh(np.asarray(d.S)) > 0)
    # The gain is optimal for the stated cost: the CARE residual on the independent
    # matrices vanishes relative to its terms (measured 5e-16).
    res = A.T @ np.asarray(d.S) + np.asarray(d.S) @ A + Q - (np.asarray(d.S) @ B + N) @ \
        np.linalg.solve(R, (np.asarray(d.S) @ B + N).T)
    assert np.abs(res).max() <= 1e-14 * np.abs(A.T @ np.asarray(d.S)).max()


@pytest.mark.parametrize("weights,match", [((0.8, 0.0, 0.0), "imaginary axis"),
                                           ((0.0, 1000.0, 1000.0), "R > 0"),
                                           ((-1.0, 1000.0, 1000.0), "R > 0"),
                                           ((0.8, -5.0, 1000.0), "semidefinite"),
                                           ((0.8, float("nan"), 1.0), "finite")])
def test_lqr_refuses_ill_posed_weights(weights, match):
    with pytest.raises(jaxsus.RiccatiError if "finite" not in match else jaxsus.JaxsusError,
                       match=match):
        jaxsus.lqr_design(jaxsus.Vehicle(), *weights)


def test_q2_q3_zero_has_no_solution_in_jaxsus_scipy_or_closed_form():
    """Cost q1 a_s^2 alone: u = -m_s C x makes it zero at no cost, and that closed loop
    A - B D^-1 C holds a_s = 0 (v_s constant: a double eigenvalue 0) with the wheel
    bouncing on the tire alone (+-j sqrt(k_t/m_u)): characteristic polynomial
    s^2 (s^2 + k_t/m_u), all on the imaginary axis, so there is no stabilising Riccati
    solution. jaxsus must refuse, as scipy does."""
    v = jaxsus.Vehicle()
    A, B, _, C, D = _eom_state_space(v)
    Q, R, N = _cost(C, D, 0.8, 0.0, 0.0)
    np.testing.assert_allclose(Q - N @ np.linalg.solve(R, N.T), 0.0, atol=1e-12 * np.abs(Q).max())
    w2 = float(v.tire.k_t) / float(v.m_u)
    np.testing.assert_allclose(np.poly(A - B @ np.linalg.solve(D, C)), [1.0, 0.0, w2, 0.0, 0.0],
                               rtol=1e-12, atol=1e-12 * w2)
    with pytest.raises((np.linalg.LinAlgError, ValueError)):
        sla.solve_continuous_are(A, B, Q, R, s=N)
    with pytest.raises(jaxsus.RiccatiError, match="imaginary axis"):
        jaxsus.lqr_design(v, 0.8, 0.0, 0.0)
    # Any q2, q3 > 0 makes it well posed again, in both.
    Q1, _, _ = _cost(C, D, 0.8, 1.0, 1.0)
    K_sp = np.linalg.solve(R, B.T @ sla.solve_continuous_are(A, B, Q1, R, s=N) + N.T)[0]
    np.testing.assert_allclose(np.asarray(jaxsus.lqr_design(v, 0.8, 1.0, 1.0).K), K_sp,
                               rtol=1e-10)


def test_lqr_gain_gradients_against_finite_differences():
    def K_of(theta):
        q1, q2, q3, m_s, k_t = theta
        v = jaxsus.Vehicle(m_s=m_s, tire=jaxsus.Tire(k_t=k_t))
        return jaxsus.lqr_design(v, q1, q2, q3).K

    theta = np.array([0.8, 1000.0, 1000.0, 420.0, 230e3])
    J = np.asarray(jax.jacrev(K_of)(theta))
    # Measured at a 1e-5 step: 9e-9 relative on every entry with a non-zero derivative;
    # K[0] does not depend on q3 or k_t (J 1e-17) where the differences leave 1.6e-10 of
    # the column's largest entry (the Riccati solve's round-off over the step).
    for i in range(len(theta)):
        h = 1e-5 * theta[i]
        e = np.zeros_like(theta)
        e[i] = h
        fd = (np.asarray(K_of(theta + e)) - np.asarray(K_of(theta - e))) / (2 * h)
        np.testing.assert_allclose(J[:, i], fd, rtol=1e-7, atol=1e-9 * np.abs(fd).max())


@pytest.mark.parametrize("weights", [(0.8, 1000.0, 1000.0), (2.0, 1e4, 1000.0)])
def test_lqr_design_in_float32(weights):
    # float32 matrices leave ~1e-7 relative cancellation error in Q - N R^-1 N': valid
    # weights must not be refused, and the gain must match float64 to float32 accuracy.
    import jax.numpy as jnp

    v64 = jaxsus.Vehicle()
    v32 = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), v64)
    K32 = np.asarray(jaxsus.lqr_design(v32, *weights).K)
    K64 = np.asarray(jaxsus.lqr_design(v64, *weights).K)
    assert K32.dtype == np.float32
    np.testing.assert_allclose(K32, K64, rtol=1e-5)  # measured 5.3e-7
