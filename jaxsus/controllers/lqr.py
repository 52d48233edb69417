"""LQR designed on the rigid-road quarter car (paper sec. 5.2, docs/model.md section 4).

State x = [z_s - z_u, v_s, (z_u - z_u0) - (z_r - z_r0), v_u], input u = F,
disturbance w = dz_r/dt. Cost J = q1 a_s^2 + q2 (z_s - z_u)^2 + q3 (z_u - z_r)^2
with a_s = C x + D u, i.e. Q = q1 C'C + diag(q2, 0, q3, 0), R = q1 D'D,
N = q1 C'D. On soft soil the same gain sees the same state, whose tire entry
then also holds the dynamic sinkage: the model mismatch the paper studies.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..vehicles import Vehicle
from .._riccati import care_gain, solve_care
from .._validate import JaxsusError, is_concrete
from ._base import AbstractMemorylessController, Deviation

PAPER_WEIGHTS = (0.8, 1000.0, 1000.0)  # q1 (s^4/m^2), q2 (1/m^2), q3 (1/m^2)


def rigid_state_space(vehicle: Vehicle):
    """(A, B, B_w, C, D) of the rigid-road quarter car in the LQR state.

    x' = A x + B u + B_w w, a_s = C x + D u; u = F in N, w = dz_r/dt in m/s.
    """
    m_s, m_u, k_s, c_s, k_t = vehicle.m_s, vehicle.m_u, vehicle.k_s, vehicle.c_s, vehicle.tire.k_t
    z = jnp.zeros_like(m_s + k_s)
    one = jnp.ones_like(z)
    A = jnp.stack([
        jnp.stack([z, one, z, -one]),
        jnp.stack([-k_s / m_s, -c_s / m_s, z, c_s / m_s]),
        jnp.stack([z, z, z, one]),
        jnp.stack([k_s / m_u, c_s / m_u, -k_t / m_u, -c_s / m_u]),
    ])
    B = jnp.stack([z, one / m_s, z, -one / m_u])[:, None]
    B_w = jnp.stack([z, z, -one, z])[:, None]
    C = jnp.stack([-k_s / m_s, -c_s / m_s, z, c_s / m_s])[None, :]
    D = (one / m_s)[None, None]
    return A, B, B_w, C, D


class LQRDesign(eqx.Module):
    """Everything an LQR design produced (SI units; u = -K x)."""

    K: Float[Array, "4"]
    S: Float[Array, "4 4"]
    A: Float[Array, "4 4"]
    B: Float[Array, "4 1"]
    Q: Float[Array, "4 4"]
    R: Float[Array, "1 1"]
    N: Float[Array, "4 1"]

    @property
    def closed_loop_eigenvalues(self) -> np.ndarray:
        """Eigenvalues of A - B K, 1/s (numpy, complex)."""
        return np.linalg.eigvals(np.asarray(self.A - self.B @ self.K[None, :]))


def lqr_design(vehicle: Vehicle | None = None, q1=PAPER_WEIGHTS[0], q2=PAPER_WEIGHTS[1],
               q3=PAPER_WEIGHTS[2]) -> LQRDesign:
    """Solve the paper's LQR on the rigid model; differentiable in weights and vehicle.

    Raises `RiccatiError` (a `JaxsusError`) when the weights admit no stabilising gain.
    """
    vehicle = Vehicle() if vehicle is None else vehicle
    for name, q in (("q1", q1), ("q2", q2), ("q3", q3)):
        if is_concrete(q) and not np.isfinite(np.asarray(q, dtype=float)).all():
            raise JaxsusError(f"LQR weight {name} must be finite, got {q}")
    # the weights as arrays: a Python number would be static to the jit (one compile each)
    A, B, Q, R, N = _design_matrices(vehicle, *(jnp.asarray(q) for q in (q1, q2, q3)))
    S = solve_care(A, B, Q, R, N)
    K = _gain(S, B, R, N)[0]
    return LQRDesign(K=K, S=S, A=A, B=B, Q=Q, R=R, N=N)


_gain = jax.jit(care_gain)


@eqx.filter_jit  # one program, not a few dozen operations dispatched one by one
def _design_matrices(vehicle, q1, q2, q3):
    """(A, B, Q, R, N) of the paper's LQR on the rigid model (docs/model.md section 4)."""
    A, B, _, C, D = rigid_state_space(vehicle)
    q1, q2, q3 = (jnp.asarray(q, dtype=A.dtype) for q in (q1, q2, q3))
    z = jnp.zeros_like(q2)
    Q = q1 * C.T @ C + jnp.diag(jnp.stack([q2, z, q3, z]))
    Q = 0.5 * (Q + Q.T)  # exactly symmetric (solvers check it bitwise)
    return A, B, Q, q1 * D.T @ D, q1 * C.T @ D


class LQR(AbstractMemorylessController):
    """u = F = -K x on the LQR state (docs/model.md section 4).

    **Fields:** `K`: gain, shape (4,), units [N/m, N s/m, N/m, N s/m]; on the half car
    (4,) for both corners alike or (4, 2), one column per corner (front, rear).
    Build it with `LQR.design(vehicle, q1, q2, q3)`.
    """

    K: Float[Array, "4 ..."] = eqx.field(converter=jnp.asarray)

    def __check_init__(self):
        shape = np.shape(self.K)
        if is_concrete(self.K) and shape[-1:] != (4,) and not (len(shape) == 2
                                                               and shape[0] == 4):
            raise JaxsusError(f"LQR.K must have 4 entries (or 4 per corner, shape (4, 2)), "
                              f"got shape {shape}")

    @classmethod
    def design(cls, vehicle=None, q1=PAPER_WEIGHTS[0], q2=PAPER_WEIGHTS[1],
               q3=PAPER_WEIGHTS[2]) -> "LQR":
        """The paper's LQR for `vehicle` (default `Vehicle()`); for a `HalfCar` each corner's
        own design (its quarter car, `vehicle.corner(i)`), K of shape (4, 2)."""
        if vehicle is not None and vehicle.n_corners > 1:
            return cls(K=jnp.stack([lqr_design(vehicle.corner(i), q1, q2, q3).K
                                    for i in range(vehicle.n_corners)], axis=-1))
        return cls(K=lqr_design(vehicle, q1, q2, q3).K)

    def force(self, vehicle, x: Deviation, memory):
        state = jnp.stack([x.z_s - x.z_u, x.v_s, x.z_u - x.z_r, x.v_u])
        if jnp.ndim(self.K) == 1:  # one gain (for every corner of the state's trailing axis)
            return -jnp.dot(self.K, state)
        return -jnp.sum(self.K * state, axis=0)  # one gain per corner
