"""The coupled half-car LQ law with wheelbase preview (docs/model.md, "The half car").

The analytic anchor of the half car's controllers: one law for both actuators from the
whole state (heave, pitch and both wheels) and the road profile from the rear wheel up to
the front wheel and, with a sensor, beyond it. The rear wheel meets at period k + j the
sample the front met at k + j - N_L, so the profile between the axles is known without a
sensor: the rear's preview comes for free.

The design (`half_car_preview_lqr`) follows `preview_lqr` (section 13 of the model) on the
8-state model: the linear half car (rigid road, or the tire in series with the soil via
`k_t`) discretised exactly over dt with the forces and the two wheels' roads held; the
state augmented with the profile samples z[k], ..., z[k + N_L + N_f] as a shift register
(the rear wheel on z[k], the front on z[k + N_L], the last sample following the road's
AR(1)); per period the cost is the sum over both corners of the quarter car's
q1 a_s^2 + q2 (z_s - z_u)^2 + q3 (z_u - z_r)^2; the discrete algebraic Riccati equation
with its cross term is solved by `solve_dare` (structure-preserving doubling, float64).
With dynamic index 1 the corners decouple and the law is the two quarter cars' preview
laws (the rear's over N_L + N_f samples).

The law (`CoupledPreview`) in the rear wheel's frame (every height relative to its road
z[k]): u = -K_a y - sum_{j=1..n} K_j (z[k+j] - z[k]), y = (z_b - z[k], v_b, theta, omega,
z_u,f - z[k], z_u,r - z[k], v_u,f, v_u,r); the gain on the road level itself is small
(the AR(1) pole is close to 1): dropped and reported (`level_gain`).
"""

from __future__ import annotations

import json
import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._road import DEFAULT_F_MIN
from .._validate import JaxsusError, is_concrete
from ._base import AbstractMemorylessController, Deviation
from .lqr import PAPER_WEIGHTS
from .preview import horizon_steps, solve_dare, zoh

STATE_NAMES = ("z_b", "v_b", "theta", "omega", "z_uf", "z_ur", "v_uf", "v_ur")


def half_car_state_space(vehicle, k_t=None):
    """`(A, B_F, B_r, C, D)` of the linear half car in absolute deviations from rest
    y = (z_b, v_b, theta, omega, z_u,f, z_u,r, v_u,f, v_u,r) (m, m/s, rad, rad/s):
    y' = A y + B_F F + B_r z_r, F and z_r (front, rear); the corners' body accelerations
    a_s = C y + D F (SI units, numpy float64). `k_t` (N/m, one or one per corner) replaces
    the tire stiffness (the linearised soft model's k_eq)."""
    M, I_y = float(vehicle.M), float(vehicle.I_y)
    arm = np.array([float(vehicle.l_f_eff), -float(vehicle.l_r_eff)])
    per = lambda x: np.broadcast_to(np.asarray(x, float), (2,))  # noqa: E731
    m_u, k_s, c_s = per(vehicle.m_u), per(vehicle.k_s), per(vehicle.c_s)
    k_t = per(vehicle.tire.k_t if k_t is None else k_t)
    A = np.zeros((8, 8))
    B_F = np.zeros((8, 2))
    B_r = np.zeros((8, 2))
    A[0, 1] = A[2, 3] = A[4, 6] = A[5, 7] = 1.0
    for c in range(2):
        # the suspension's force on the body at corner c, as a row on y
        f = np.zeros(8)
        f[[0, 2, 4 + c]] = -k_s[c], -k_s[c] * arm[c], k_s[c]
        f[[1, 3, 6 + c]] = -c_s[c], -c_s[c] * arm[c], c_s[c]
        A[1] += f / M
        A[3] += arm[c] * f / I_y
        A[6 + c] -= f / m_u[c]
        A[6 + c, 4 + c] -= k_t[c] / m_u[c]
        B_F[1, c] = 1.0 / M
        B_F[3, c] = arm[c] / I_y
        B_F[6 + c, c] = -1.0 / m_u[c]
        B_r[6 + c, c] = k_t[c] / m_u[c]
    C = A[1][None, :] + arm[:, None] * A[3][None, :]
    D = B_F[1][None, :] + arm[:, None] * B_F[3][None, :]
    return A, B_F, B_r, C, D


def half_car_preview_system(vehicle, q1, q2, q3, n_front: int, dt: float,
                            f_min: float = DEFAULT_F_MIN, k_t=None, wheelbase: bool = True):
    """The augmented discrete LQ problem `(A, B, Q, R, S)` of the module docstring: state
    X = (y, z[k], ..., z[k + N_L + n_front]) (absolute deviations), X_{k+1} = A X_k + B F_k,
    per-period cost X'QX + 2 X'S F + F'R F. `wheelbase` False: no preview at all, the two
    wheels' roads X = (y, z_r, z_f) as independent AR(1) processes (n_front must be 0)."""
    n_l = vehicle.delay_steps
    phi = math.exp(-2.0 * math.pi * f_min * dt)
    Ac, B_F, B_r, C, D = half_car_state_space(vehicle, k_t)
    Ad, Bd = zoh(Ac, np.concatenate([B_F, B_r], axis=1), dt)
    if wheelbase:
        n = n_l + int(n_front)
        front = 8 + n_l  # the front wheel's road: the register's entry N_L
        nx = 8 + n + 1
        A = np.zeros((nx, nx))
        for j in range(n):  # the shift register
            A[8 + j, 9 + j] = 1.0
        A[8 + n, 8 + n] = phi  # beyond the horizon: AR(1)
    else:
        if n_front:
            raise JaxsusError("a front sensor's preview needs the wheelbase preview")
        front, nx = 9, 10
        A = np.zeros((nx, nx))
        A[8, 8] = A[9, 9] = phi
    A[:8, :8] = Ad
    A[:8, front] = Bd[:, 2]  # the front wheel's road, held
    A[:8, 8] = Bd[:, 3]  # the rear wheel's: entry 0
    B = np.zeros((nx, 2))
    B[:8] = Bd[:, :2]
    arm = np.array([float(vehicle.l_f_eff), -float(vehicle.l_r_eff)])
    Ca = np.zeros((2, nx))
    Ca[:, :8] = C
    Q = q1 * Ca.T @ Ca
    for c, road in ((0, front), (1, 8)):
        d = np.zeros(nx)  # z_s - z_u at corner c
        d[0], d[2], d[4 + c] = 1.0, arm[c], -1.0
        t = np.zeros(nx)  # z_u - z_r at corner c
        t[4 + c], t[road] = 1.0, -1.0
        Q += q2 * np.outer(d, d) + q3 * np.outer(t, t)
    S = q1 * Ca.T @ D
    R = q1 * D.T @ D
    return A, B, 0.5 * (Q + Q.T), 0.5 * (R + R.T), S


class CoupledPreview(AbstractMemorylessController):
    """The coupled half-car law with wheelbase preview (module docstring), SI units.

    **Fields:**
    - `K_state`: gains on y (rear-wheel frame), shape (2, 8): rows front and rear actuator,
      columns `STATE_NAMES` [N/m, N s/m, N/rad, N s/rad, N/m, N/m, N s/m, N s/m].
    - `K_road`: gains on z[k+j] - z[k], j = 1..n, shape (2, n), N/m; n = N_L + the front
      sensor's samples (n >= N_L: the road up to the front wheel is always read).
    - `dt`: the period the gains were made for, s (the model's must match).
    """

    K_state: Float[Array, "2 8"] = eqx.field(converter=jnp.asarray)
    K_road: Float[Array, "2 n"] = eqx.field(converter=jnp.asarray)
    dt: float = eqx.field(static=True, default=1e-3)

    def __check_init__(self):
        if is_concrete(self.K_state) and np.shape(self.K_state) != (2, 8):
            raise JaxsusError(f"CoupledPreview.K_state must have shape (2, 8), got "
                              f"{np.shape(self.K_state)}")
        if is_concrete(self.K_road) and (np.ndim(self.K_road) != 2
                                         or np.shape(self.K_road)[0] != 2):
            raise JaxsusError(f"CoupledPreview.K_road must have shape (2, n), got "
                              f"{np.shape(self.K_road)}")

    @property
    def preview_steps(self) -> int:
        """n: the profile samples ahead of the rear wheel the law reads."""
        return int(np.shape(self.K_road)[1])

    def force(self, vehicle, x: Deviation, memory):
        if getattr(vehicle, "n_corners", 1) != 2:
            raise JaxsusError("CoupledPreview runs on a HalfCar")
        n_l = vehicle.delay_steps
        if self.preview_steps < n_l:
            raise JaxsusError(f"CoupledPreview reads {self.preview_steps} samples ahead but the "
                              f"half car's wheelbase spans N_L = {n_l}")
        win = x.preview[..., 1]  # the profile ahead of the rear wheel: z[k+1..k+n] - z_r0,r
        zr = x.z_r[..., 1]  # z[k] - z_r0,r
        # The front corner's deviations are from its own start; in the rear's frame they
        # are shifted by c = z_r0,f - z_r0,r (the road's rise between the wheels at k = 0).
        c = win[..., n_l - 1] - x.z_r[..., 0]
        shift = jnp.stack([c, jnp.zeros_like(c)], axis=-1)
        zs, zu = x.z_s + shift, x.z_u + shift
        lf, lr = vehicle.l_f_eff, vehicle.l_r_eff
        L = lf + lr
        y = jnp.stack([(lr * zs[..., 0] + lf * zs[..., 1]) / L - zr,
                       (lr * x.v_s[..., 0] + lf * x.v_s[..., 1]) / L,
                       (zs[..., 0] - zs[..., 1]) / L,
                       (x.v_s[..., 0] - x.v_s[..., 1]) / L,
                       zu[..., 0] - zr, zu[..., 1] - zr, x.v_u[..., 0], x.v_u[..., 1]])
        return -(self.K_state @ y) - self.K_road @ (win - zr)

    def to_dict(self) -> dict:
        return {"K_state": np.asarray(self.K_state).tolist(),
                "K_road": np.asarray(self.K_road).tolist(), "dt": self.dt}

    @classmethod
    def from_dict(cls, d: dict, *, source: str = "coupled law parameters") -> "CoupledPreview":
        """The law of a JSON object with keys K_state (2 x 8), K_road (2 x n) and dt (s), as
        `to_dict` (and `CoupledPreviewDesign.to_dict`) write it."""
        if not isinstance(d, dict) or not {"K_state", "K_road", "dt"} <= set(d):
            raise JaxsusError(f"{source}: expected a JSON object with keys K_state, K_road, dt")
        try:
            Ks = np.asarray(d["K_state"], dtype=float)
            Kr = np.asarray(d["K_road"], dtype=float)
            dt = float(d["dt"])
        except (TypeError, ValueError):
            raise JaxsusError(f"{source}: K_state, K_road and dt must be numbers") from None
        if not (math.isfinite(dt) and dt > 0):
            raise JaxsusError(f"{source}: dt must be > 0 s, got {d['dt']}")
        return cls(K_state=Ks, K_road=Kr, dt=dt)

    @classmethod
    def from_json(cls, path: str) -> "CoupledPreview":
        """`from_dict` of the JSON file `path`."""
        from .._validate import read_json

        return cls.from_dict(read_json(path, "coupled law parameter file"), source=path)


class CoupledPreviewDesign(eqx.Module):
    """The coupled half-car LQ law of `half_car_preview_lqr` (SI units).

    **Fields:** `K_state` (2, 8) and `K_road` (2, n) as in `CoupledPreview`; `K_abs`
    (2, 8 + n + 1) the gains in absolute coordinates (state, then z[k..k+n]); `level_gain`
    (2,) N/m, the gain on the road level the law drops; `P` the Riccati solution; `dt` s;
    `delay_steps` N_L; `front_steps` the front sensor's samples.
    """

    K_state: np.ndarray
    K_road: np.ndarray
    K_abs: np.ndarray
    level_gain: np.ndarray
    P: np.ndarray
    dt: float
    delay_steps: int
    front_steps: int

    def controller(self) -> CoupledPreview:
        return CoupledPreview(K_state=self.K_state, K_road=self.K_road, dt=self.dt)

    def to_dict(self) -> dict:
        return {"K_state": self.K_state.tolist(), "K_road": self.K_road.tolist(),
                "dt": self.dt, "delay_steps": self.delay_steps,
                "front_steps": self.front_steps, "level_gain": self.level_gain.tolist()}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)


def half_car_preview_lqr(vehicle, q1=PAPER_WEIGHTS[0], q2=PAPER_WEIGHTS[1],
                         q3=PAPER_WEIGHTS[2], front_horizon: float = 0.0, *,
                         wheelbase: bool = True, f_min: float = DEFAULT_F_MIN,
                         k_t=None) -> CoupledPreviewDesign:
    """The coupled half-car LQ law with wheelbase preview on the rigid road (module
    docstring) for the `HalfCar` `vehicle` at its own dt: the rear's preview is the road
    between the axles (no sensor); `front_horizon` (s, a whole number of periods) adds a
    front sensor. `wheelbase` False: the coupled LQR without any preview (the two wheels'
    roads independent AR(1) processes; the law reads only the front wheel's road, through
    K_road's last column). `k_t` (N/m) replaces the tire stiffness (the linearised soft
    model)."""
    if getattr(vehicle, "n_corners", 1) != 2:
        raise JaxsusError("half_car_preview_lqr needs a HalfCar")
    for name, q in (("q1", q1), ("q2", q2), ("q3", q3)):
        if not (math.isfinite(float(q)) and float(q) >= 0):
            raise JaxsusError(f"LQR weight {name} must be a finite number >= 0, got {q}")
    if float(q1) <= 0:
        raise JaxsusError(f"LQR weight q1 must be > 0 (it weights the forces through a_s), "
                          f"got {q1}")
    dt = vehicle.dt
    n_f = horizon_steps(front_horizon, dt, name="front_horizon")
    A, B, Q, R, S = half_car_preview_system(vehicle, float(q1), float(q2), float(q3), n_f, dt,
                                            float(f_min), k_t, wheelbase)
    P = solve_dare(A, B, Q, R, S)
    G = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A + S.T)  # u = -G X, (2, nx)
    Ka, Kr = G[:, :8], G[:, 8:]
    if not wheelbase:  # (z[k], z[k + N_L]) -> the register's entries 0 and N_L
        n_l = vehicle.delay_steps
        full = np.zeros((2, n_l + 1))
        full[:, 0], full[:, n_l] = Kr[:, 0], Kr[:, 1]
        Kr = full
    # Heights relative to the rear's road z[k]: a level e (z_b, z_uf, z_ur and every z[k+j]
    # raised together) costs Ka e + sum(Kr): the dropped level gain.
    e = np.zeros(8)
    e[[0, 4, 5]] = 1.0
    level = Ka @ e + Kr.sum(axis=1)
    return CoupledPreviewDesign(K_state=Ka, K_road=Kr[:, 1:].copy(), K_abs=G, level_gain=level,
                                P=P, dt=float(dt), delay_steps=vehicle.delay_steps,
                                front_steps=n_f)
