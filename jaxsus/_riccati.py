"""Continuous algebraic Riccati equation with a cross term, solved in JAX.

    A'S + SA - (SB + N) R^-1 (B'S + N') + Q = 0,   K = R^-1 (B'S + N').

Forward: the matrix-sign function of the Hamiltonian (Newton iteration with
determinant scaling; matmuls and inverses only, so it runs on any backend),
polished by Newton-Kleinman steps. Gradient: the last Newton-Kleinman step is
taken from a stop-gradient fixed point; Newton's Jacobian in S vanishes at the
root, so that step's derivative in (A, B, Q, R, N) is exactly the implicit
derivative of the stabilising solution.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ._validate import JaxsusError, is_concrete


class RiccatiError(JaxsusError):
    """The Riccati equation has no stabilising solution for these matrices."""


def _lyapunov(Acl, M):
    """X with Acl' X + X Acl + M = 0 (Kronecker form; fine for small n)."""
    n = Acl.shape[0]
    eye = jnp.eye(n, dtype=Acl.dtype)
    L = jnp.kron(Acl.T, eye) + jnp.kron(eye, Acl.T)
    X = jnp.linalg.solve(L, -M.reshape(-1)).reshape(n, n)
    return 0.5 * (X + X.T)


def _kleinman(S, A, B, Q, R, N):
    K = jnp.linalg.solve(R, B.T @ S + N.T)
    Acl = A - B @ K
    M = Q - N @ K - K.T @ N.T + K.T @ R @ K
    return _lyapunov(Acl, M)


def _matrix_sign(H, iters: int = 50):
    dim = H.shape[0]

    def body(_, Z):
        _, logdet = jnp.linalg.slogdet(Z)
        c = jnp.exp(-logdet / dim)
        Zc = c * Z
        return 0.5 * (Zc + jnp.linalg.inv(Zc))

    return jax.lax.fori_loop(0, iters, body, H)


def _hamiltonian(A, B, Q, R, N):
    Rinv = jnp.linalg.inv(R)
    Ah = A - B @ Rinv @ N.T
    G = B @ Rinv @ B.T
    Qh = Q - N @ Rinv @ N.T
    return jnp.block([[Ah, -G], [-Qh, -Ah.T]]), Qh


def check_care(A, B, Q, R, N) -> None:
    """Raise `RiccatiError` unless a stabilising solution exists (concrete inputs only).

    Conditions: R = R' > 0; Q - N R^-1 N' = (.)' >= 0; the Hamiltonian has no
    eigenvalue on the imaginary axis (stabilisability and detectability).
    """
    if not all(is_concrete(x) for x in (A, B, Q, R, N)):
        return
    # Tolerances follow the precision the matrices were built in (float32 leaves
    # ~1e-7 relative cancellation error in Q - N R^-1 N').
    eps = max(np.finfo(np.result_type(*(np.asarray(x).dtype for x in (A, B, Q, R, N)))).eps,
              np.finfo(np.float64).eps)
    A, B, Q, R, N = (np.asarray(x, dtype=float) for x in (A, B, Q, R, N))
    if not np.all(np.isfinite(np.concatenate([x.ravel() for x in (A, B, Q, R, N)]))):
        raise RiccatiError("LQR design matrices contain NaN or inf")
    r_eig = np.linalg.eigvalsh(0.5 * (R + R.T))
    if np.min(r_eig) <= 0:
        raise RiccatiError(
            f"LQR needs R > 0 (positive definite); its smallest eigenvalue is {np.min(r_eig):g}. "
            "For the quarter car R = q1 / m_s^2, so q1 must be > 0."
        )
    H, Qh = _hamiltonian(A, B, Q, R, N)
    qh_eig = np.linalg.eigvalsh(0.5 * (np.asarray(Qh) + np.asarray(Qh).T))
    scale = max(1.0, np.max(np.abs(Q)), np.max(np.abs(qh_eig)))
    if np.min(qh_eig) < -100 * eps * scale:
        raise RiccatiError(
            "LQR needs Q - N R^-1 N' >= 0 (positive semidefinite); its smallest eigenvalue is "
            f"{np.min(qh_eig):g}. For the quarter car that is diag(q2, 0, q3, 0): q2, q3 >= 0."
        )
    ev = np.linalg.eigvals(np.asarray(H))
    tol = max(1e-8, 1e3 * eps) * max(1.0, np.max(np.abs(ev)))
    on_axis = ev[np.abs(ev.real) <= tol]
    if on_axis.size:
        raise RiccatiError(
            "LQR has no stabilising solution: the Hamiltonian has eigenvalue(s) on the imaginary "
            f"axis ({', '.join(f'{e:.3g}' for e in on_axis[:4])}); the weights leave an "
            "undetectable or unstabilisable mode (for the quarter car: q2 = q3 = 0 leaves the "
            "body free; use q2 > 0 or q3 > 0)."
        )


def solve_care(A, B, Q, R, N=None):
    """Stabilising solution S of the CARE with cross term N (differentiable).

    Raises `RiccatiError` (concrete inputs) when none exists.
    """
    A, B, Q, R = (jnp.asarray(x) for x in (A, B, Q, R))
    N = jnp.zeros((A.shape[0], B.shape[1]), A.dtype) if N is None else jnp.asarray(N)
    check_care(A, B, Q, R, N)
    S, ok = _care(A, B, Q, R, N)
    if all(is_concrete(x) for x in (ok, S)):
        if not bool(ok):
            raise RiccatiError("LQR: the Riccati iteration did not converge to a stabilising "
                               "solution (residual or sign-function check failed); the weights "
                               "are too close to a problem without one")
        return S
    # Traced (inside a tuning loop's jit/grad/vmap): no exception is possible, so a failed
    # solve is NaN, which `simulate` then reports as a diverged run instead of silent garbage.
    return jnp.where(ok, S, jnp.nan)


@jax.jit
def _care(A, B, Q, R, N):
    """(S, ok): the stabilising solution and whether its checks pass. One compiled program
    per shape and dtype: op by op, the solve dispatches about a hundred small operations
    (seconds to compile in a fresh process, 0.4 s a call after)."""
    n = A.shape[0]
    sg = jax.lax.stop_gradient
    H, _ = _hamiltonian(sg(A), sg(B), sg(Q), sg(R), sg(N))
    W = _matrix_sign(H)
    eye = jnp.eye(n, dtype=A.dtype)
    lhs = jnp.concatenate([W[:n, n:], W[n:, n:] + eye], axis=0)
    rhs = -jnp.concatenate([W[:n, :n] + eye, W[n:, :n]], axis=0)
    S = jnp.linalg.lstsq(lhs, rhs)[0]
    S = 0.5 * (S + S.T)
    for _ in range(2):  # polish to machine precision
        S = _kleinman(S, sg(A), sg(B), sg(Q), sg(R), sg(N))
    S = _kleinman(sg(S), A, B, Q, R, N)  # carries the implicit derivative
    return S, sg(_solution_ok(W, S, A, B, Q, R, N))


def _solution_ok(W, S, A, B, Q, R, N):
    """In-graph check: the matrix-sign iteration converged (W^2 = I: no Hamiltonian
    eigenvalue on the imaginary axis, so S is the stabilising solution) and S solves the
    CARE to a relative residual of sqrt(eps)."""
    tol = jnp.sqrt(jnp.finfo(S.dtype).eps)
    eye = jnp.eye(W.shape[0], dtype=W.dtype)
    sign_err = jnp.linalg.norm(W @ W - eye) / jnp.linalg.norm(W)
    G = (S @ B + N) @ jnp.linalg.solve(R, B.T @ S + N.T)
    res = A.T @ S + S @ A - G + Q
    scale = 2.0 * jnp.linalg.norm(A.T @ S) + jnp.linalg.norm(G) + jnp.linalg.norm(Q)
    rel = jnp.linalg.norm(res) / scale
    return jnp.isfinite(rel) & (rel <= tol) & (sign_err <= tol)


def care_gain(S, B, R, N):
    """K = R^-1 (B'S + N')."""
    return jnp.linalg.solve(R, B.T @ S + N.T)
