"""Road preview: a law that sees the coming road samples, and its LQ-optimal design.

At the start of period k a previewing controller sees, besides the suspension
state, the road samples z_r[k+1] ... z_r[k+N] of the coming N periods (a
look-ahead sensor; horizon T_p = N dt). The linear preview law is

    u = -K . x - sum_{j=1..N} K_j (z_r[k+j] - z_r[k]),

x the LQR state of `lqr.py` (z_s - z_u, v_s, (z_u - z_u0) - (z_r - z_r0), v_u):
4 + N parameters. On soft soil the same law reads the same quantities (the
preview sees the undisturbed surface, not the sinkage).

`preview_lqr` is the analytic optimum on the rigid road (docs/model.md, "Road
preview"): the quarter car discretised exactly over dt with the force and the
road held (zero-order hold), the period-start cost q1 a_s^2 + q2 (z_s - z_u)^2 +
q3 (z_u - z_r)^2, the state augmented with the road samples z_r[k..k+N] as a
shift register whose last entry follows the road's AR(1) beyond the horizon,
and the discrete algebraic Riccati equation with the cross term solved by the
structure-preserving doubling algorithm (numpy, float64).
"""

from __future__ import annotations

import json
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float  # noqa: F401

from .._road import DEFAULT_F_MIN
from .._validate import JaxsusError, check_nonnegative, is_concrete, read_json
from ..vehicles import Vehicle
from ._base import AbstractController, Deviation
from .lqr import PAPER_WEIGHTS

DEFAULT_HORIZON = 0.2  # s: 4 m ahead at 20 m/s


def horizon_steps(horizon: float, dt: float, *, name: str = "horizon") -> int:
    """N = horizon / dt as a whole number of periods; `JaxsusError` if it is not one."""
    h, d = float(horizon), float(dt)
    if not (math.isfinite(h) and h >= 0.0):
        raise JaxsusError(f"{name} must be a finite number >= 0 s, got {horizon}")
    if not (math.isfinite(d) and d > 0.0):
        raise JaxsusError(f"dt must be > 0 s, got {dt}")
    n = round(h / d)
    if abs(n * d - h) > 1e-9 * max(h, d):
        raise JaxsusError(f"{name} = {h:g} s is not a whole number of periods of dt = {d:g} s "
                          f"(nearest: {n * d:g} s = {n} periods)")
    return int(n)


def _noise_seed(v):
    """`Preview.noise_seed` as a uint32 scalar; a concrete value must be an integer in
    [0, 2^32) (a float or a negative seed would be cast without a word)."""
    if is_concrete(v):
        a = np.asarray(v)
        if (a.shape != () or not np.issubdtype(a.dtype, np.integer)
                or not 0 <= int(a) < 2 ** 32):
            raise JaxsusError(f"Preview.noise_seed must be an integer in [0, 2**32), got {v!r}")
    return jnp.asarray(v, dtype=jnp.uint32)


class Preview(AbstractController):
    """The linear preview law (module docstring); memory: the period index (for the noise).

    **Fields:**
    - `K`: state gains on the LQR state, shape (4,), [N/m, N s/m, N/m, N s/m].
    - `K_preview`: gains on z_r[k+j] - z_r[k], j = 1..N, shape (N,), N/m.

    On the half car both may have a trailing corner axis (front, rear): K (4, 2),
    K_preview (N, 2), each corner's window the N samples ahead of its own wheel (the
    rear's, up to N_L samples, the road the front wheel has already met:
    `wheelbase_preview`).
    - `dt`: the control period the gains were made for, s (the model's must match).
    - `sigma_p`: preview sensor noise, m (white, independent per sample and period; 0: none).
    - `noise_seed`: the seed of the noise's own PRNG key, an integer in [0, 2^32) (an array
      leaf: another seed compiles nothing new). The draw depends on the seed and the period
      only, so every road of one `simulate` call sees the same noise sequence (common
      random numbers); roads that need independent noise need their own seeds, one call
      each (or `jax.vmap` over controllers and roads).
    """

    K: Float[Array, "4"] = eqx.field(converter=jnp.asarray)
    K_preview: Float[Array, " N"] = eqx.field(converter=jnp.asarray)
    dt: float = eqx.field(static=True, default=1e-3)
    # static: without noise (the default) the step draws no random numbers at all
    sigma_p: float = eqx.field(static=True, default=0.0, converter=float)
    noise_seed: Array = eqx.field(converter=_noise_seed, default=0)

    def __check_init__(self):
        if is_concrete(self.K) and np.shape(self.K) not in ((4,), (4, 2)):
            raise JaxsusError(f"Preview.K must have 4 entries (or 4 per corner, shape (4, 2)), "
                              f"got shape {np.shape(self.K)}")
        if is_concrete(self.K_preview) and (np.ndim(self.K_preview) not in (1, 2) or (
                np.ndim(self.K_preview) == 2 and np.shape(self.K_preview)[1] != 2)):
            raise JaxsusError("Preview.K_preview must be a 1-D array of N gains (N/m), or N per "
                              f"corner (shape (N, 2)), got shape {np.shape(self.K_preview)}")
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise JaxsusError(f"Preview.dt must be > 0 s, got {self.dt}")
        check_nonnegative("Preview.sigma_p", self.sigma_p, "m")
        for name in ("K", "K_preview"):
            v = getattr(self, name)
            if is_concrete(v) and not np.all(np.isfinite(np.asarray(v))):
                raise JaxsusError(f"Preview.{name} must be finite")

    @property
    def preview_steps(self) -> int:
        """N, the number of road samples ahead the law reads."""
        return int(np.shape(self.K_preview)[0])

    @property
    def horizon_s(self) -> float:
        return self.preview_steps * self.dt

    def force(self, vehicle, x: Deviation, memory):
        state = jnp.stack([x.z_s - x.z_u, x.v_s, x.z_u - x.z_r, x.v_u])
        # one gain for every corner of the state's trailing axis, or one per corner
        u = -jnp.dot(self.K, state) if jnp.ndim(self.K) == 1 else -jnp.sum(self.K * state, 0)
        if self.preview_steps == 0:
            return u
        ahead = x.preview
        if ahead is None:
            raise JaxsusError("the Preview controller needs the road ahead: run it through "
                              "jaxsus.simulate (the step serves the window)")
        if self.sigma_p > 0:
            key = jax.random.fold_in(jax.random.PRNGKey(self.noise_seed), memory)
            ahead = ahead + self.sigma_p * jax.random.normal(key, ahead.shape, ahead.dtype)
        if jnp.ndim(self.K_preview) == 1:
            return u - jnp.dot(self.K_preview, ahead - x.z_r)
        return u - jnp.sum(self.K_preview * (ahead - x.z_r), axis=0)  # per corner: (N, 2)

    def init_memory(self, dtype):
        return jnp.zeros((), jnp.uint32)  # the period index k

    def update_memory(self, memory, body_acc, x, dt):
        return memory + jnp.uint32(1)

    # --- the parameter file: K, K_preview, dt (s), optionally horizon_s and level_gain ---

    def to_dict(self) -> dict:
        return {"K": np.asarray(self.K).tolist(), "K_preview": np.asarray(self.K_preview).tolist(),
                "dt": self.dt, "horizon_s": self.horizon_s}

    @classmethod
    def from_dict(cls, d: dict, *, source: str = "preview parameters") -> "Preview":
        if not isinstance(d, dict):
            raise JaxsusError(f"{source}: expected a JSON object with keys K, K_preview, dt")
        known = {"K", "K_preview", "dt", "horizon_s", "level_gain", "weights"}
        unknown = sorted(set(d) - known)
        if unknown:
            raise JaxsusError(f"{source}: unknown key(s) {', '.join(unknown)}; expected K, "
                              "K_preview, dt and optionally horizon_s")
        missing = [k for k in ("K", "K_preview", "dt") if k not in d]
        if missing:
            raise JaxsusError(f"{source}: missing key(s) {', '.join(missing)}")
        try:
            K = np.asarray(d["K"], dtype=float)
            Kp = np.asarray(d["K_preview"], dtype=float)
            dt = float(d["dt"])
        except (TypeError, ValueError):
            raise JaxsusError(f"{source}: K, K_preview and dt must be numbers") from None
        if K.shape not in ((4,), (4, 2)):
            raise JaxsusError(f"{source}: K must hold 4 numbers (or 4 rows [front, rear], the "
                              f"half car's), got shape {K.shape}")
        if Kp.ndim != 1 and not (Kp.ndim == 2 and Kp.shape[1] == 2) and Kp.size:
            raise JaxsusError(f"{source}: K_preview must be a list of numbers (or of [front, "
                              "rear] pairs, the half car's)")
        if K.ndim == 2 and Kp.ndim == 1 and Kp.size == 0:
            Kp = np.zeros((0, 2))
        if not (math.isfinite(dt) and dt > 0):
            raise JaxsusError(f"{source}: dt must be > 0 s, got {d['dt']}")
        if d.get("horizon_s") is not None:
            n = horizon_steps(d["horizon_s"], dt, name=f"{source}: horizon_s")
            if n != Kp.shape[0]:
                raise JaxsusError(f"{source}: K_preview holds {Kp.shape[0]} gains but horizon_s "
                                  f"= {float(d['horizon_s']):g} s at dt = {dt:g} s is {n} "
                                  "periods")
        return cls(K=K, K_preview=Kp, dt=dt)

    @classmethod
    def from_json(cls, path: str) -> "Preview":
        return cls.from_dict(read_json(path, "preview parameter file"), source=path)


# --- the analytic design -----------------------------------------------------------------

def _expm(M: np.ndarray) -> np.ndarray:
    """exp(M) by scaling and squaring of a Taylor series (float64; small matrices)."""
    norm = np.linalg.norm(M, 1)
    s = max(0, int(math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0)
    A = M / 2.0**s
    E, term = np.eye(M.shape[0]), np.eye(M.shape[0])
    for k in range(1, 30):  # ||A|| <= 0.25: the terms fall below 1e-17 well before k = 30
        term = term @ A / k
        E = E + term
        if np.abs(term).max() < 1e-18 * np.abs(E).max():
            break
    for _ in range(s):
        E = E @ E
    return E


def absolute_state_space(vehicle: Vehicle, k_t=None):
    """`(A, B_F, B_r, C, D)` of the quarter car in absolute deviations y = (z_s, v_s, z_u, v_u)
    from rest: y' = A y + B_F F + B_r z_r, a_s = C y + D F (SI units). `k_t` (N/m) replaces
    the tire stiffness (the linearised soft model's k_eq)."""
    m_s, m_u, k_s, c_s = (float(vehicle.m_s), float(vehicle.m_u), float(vehicle.k_s),
                          float(vehicle.c_s))
    k_t = float(vehicle.tire.k_t) if k_t is None else float(k_t)
    A = np.array([[0.0, 1.0, 0.0, 0.0],
                  [-k_s / m_s, -c_s / m_s, k_s / m_s, c_s / m_s],
                  [0.0, 0.0, 0.0, 1.0],
                  [k_s / m_u, c_s / m_u, -(k_s + k_t) / m_u, -c_s / m_u]])
    B_F = np.array([0.0, 1.0 / m_s, 0.0, -1.0 / m_u])
    B_r = np.array([0.0, 0.0, 0.0, k_t / m_u])
    C = A[1].copy()
    D = 1.0 / m_s
    return A, B_F, B_r, C, D


def zoh(A, B, dt):
    """Exact discretisation over `dt` with the inputs held: `(A_d, B_d)`."""
    n, m = A.shape[0], B.shape[1]
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A * dt, B * dt
    E = _expm(M)
    return E[:n, :n], E[:n, n:]


def preview_system(vehicle: Vehicle, q1, q2, q3, n: int, dt: float,
                   f_min: float = DEFAULT_F_MIN, k_t=None):
    """The augmented discrete LQ problem: `(A, B, Q, R, S)` with the state
    X = (z_s, v_s, z_u, v_u, z_r[k], ..., z_r[k+n]) (absolute deviations, m and m/s),
    X_{k+1} = A X_k + B F_k, per-period cost X'QX + 2 X'S F + F'R F."""
    Ac, B_F, B_r, C, D = absolute_state_space(vehicle, k_t)
    Ad, Bd = zoh(Ac, np.stack([B_F, B_r], axis=1), dt)
    nx = 4 + n + 1
    A = np.zeros((nx, nx))
    A[:4, :4] = Ad
    A[:4, 4] = Bd[:, 1]  # the road sample of this period, held
    for j in range(n):  # the shift register
        A[4 + j, 5 + j] = 1.0
    A[4 + n, 4 + n] = math.exp(-2.0 * math.pi * f_min * dt)  # beyond the horizon: AR(1)
    B = np.zeros((nx, 1))
    B[:4, 0] = Bd[:, 0]
    # a_s = C y + D F; susp = z_s - z_u; tire = z_u - z_r[k]
    c_a = np.zeros(nx)
    c_a[:4] = C
    c_d = np.zeros(nx)
    c_d[0], c_d[2] = 1.0, -1.0
    c_t = np.zeros(nx)
    c_t[2], c_t[4] = 1.0, -1.0
    Q = q1 * np.outer(c_a, c_a) + q2 * np.outer(c_d, c_d) + q3 * np.outer(c_t, c_t)
    S = (q1 * D * c_a)[:, None]
    R = np.array([[q1 * D * D]])
    return A, B, 0.5 * (Q + Q.T), R, S


def solve_dare(A, B, Q, R, S=None, *, tol=1e-13, max_iter=100):
    """P of the discrete algebraic Riccati equation with cross term S (numpy, float64):
    P = A'PA - (A'PB + S)(R + B'PB)^-1 (B'PA + S') + Q, by the structure-preserving
    doubling algorithm (quadratic convergence)."""
    n = A.shape[0]
    S = np.zeros((n, B.shape[1])) if S is None else S
    Ri = np.linalg.inv(R)
    Ak = A - B @ Ri @ S.T
    G = B @ Ri @ B.T
    H = Q - S @ Ri @ S.T
    eye = np.eye(n)
    for _ in range(max_iter):
        W = eye + G @ H
        WiA = np.linalg.solve(W, Ak)
        WiG = np.linalg.solve(W, G)
        H_new = H + Ak.T @ H @ WiA
        G = G + Ak @ WiG @ Ak.T
        Ak = Ak @ WiA
        done = np.abs(H_new - H).max() <= tol * max(1.0, np.abs(H_new).max())
        H = 0.5 * (H_new + H_new.T)
        if done:
            return H
    raise JaxsusError("the preview Riccati equation did not converge (weights admit no "
                      "stabilising law?)")


class PreviewDesign(eqx.Module):
    """The LQ-optimal preview law of `preview_lqr` (SI units).

    **Fields:** `K` (4,) on the LQR state; `K_preview` (N,) on z_r[k+j] - z_r[k], N/m;
    `level_gain` (N/m), the gain on the absolute road level that the law drops (small:
    the road's AR(1) pole is close to 1); `dt`, s; `P` the Riccati solution; `cost` the
    LQ cost per period of the augmented problem (for reference: X'PX is the cost-to-go).
    """

    K: np.ndarray
    K_preview: np.ndarray
    level_gain: float
    dt: float
    P: np.ndarray

    @property
    def horizon_s(self) -> float:
        return len(self.K_preview) * self.dt

    def controller(self) -> Preview:
        return Preview(K=self.K, K_preview=self.K_preview, dt=self.dt)

    def to_dict(self) -> dict:
        return {"K": self.K.tolist(), "K_preview": self.K_preview.tolist(), "dt": self.dt,
                "horizon_s": self.horizon_s, "level_gain": self.level_gain}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)


def preview_lqr(vehicle: Vehicle | None = None, q1=PAPER_WEIGHTS[0], q2=PAPER_WEIGHTS[1],
                q3=PAPER_WEIGHTS[2], horizon: float = DEFAULT_HORIZON, dt: float = 1e-3, *,
                f_min: float = DEFAULT_F_MIN, k_t=None) -> PreviewDesign:
    """The LQ-optimal preview law on the rigid road (module docstring), horizon in s
    (a whole number of periods dt, s; 0: the discrete-time LQR of the same cost).

    `k_t` (N/m) replaces the tire stiffness: the design on the linearised soft model
    (the tire in series with the soil, `jaxsus.frf`'s k_eq).
    """
    vehicle = Vehicle() if vehicle is None else vehicle
    for name, q in (("q1", q1), ("q2", q2), ("q3", q3)):
        if not (math.isfinite(float(q)) and float(q) >= 0):
            raise JaxsusError(f"LQR weight {name} must be a finite number >= 0, got {q}")
    if float(q1) <= 0:
        raise JaxsusError(f"LQR weight q1 must be > 0 (it weights the force through a_s), "
                          f"got {q1}")
    n = horizon_steps(horizon, dt)
    A, B, Q, R, S = preview_system(vehicle, float(q1), float(q2), float(q3), n, float(dt),
                                   float(f_min), k_t)
    P = solve_dare(A, B, Q, R, S)
    G = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A + S.T)[0]  # u = -G X
    Ka, Kr = G[:4], G[4:]  # absolute state gains; road gains on z_r[k+j], j = 0..n
    # In the LQR state x = (z_s - z_u, v_s, z_u - z_r, v_u): Ka . y = K . x + K_3 z_r[k]
    # with K = (Ka_0, Ka_1, Ka_0 + Ka_2, Ka_3); write z_r[k+j] = z_r[k] + increment.
    K = np.array([Ka[0], Ka[1], Ka[0] + Ka[2], Ka[3]])
    level = float(K[2] + Kr.sum())
    return PreviewDesign(K=K, K_preview=Kr[1:].copy(), level_gain=level, dt=float(dt), P=P)


def wheelbase_preview(vehicle, q1=PAPER_WEIGHTS[0], q2=PAPER_WEIGHTS[1], q3=PAPER_WEIGHTS[2],
                      horizon: float | None = None, front_horizon: float = 0.0, *,
                      f_min: float = DEFAULT_F_MIN, k_t=None) -> Preview:
    """Per-corner LQ preview laws on a `HalfCar` (`preview_lqr` on each corner's quarter
    car, rigid road): the rear corner previews `horizon` s (default: the wheelbase delay
    N_L dt, the road between the axles, which the front wheel has already met: no
    sensor); the front corner `front_horizon` s (default 0: no sensor, its LQR). The
    rear's horizon may reach no further than the front wheel plus its sensor,
    N_L dt + `front_horizon`. `k_t` (N/m, one or one per corner) replaces the tire
    stiffness (the linearised soft model's k_eq, `jaxsus.frf.linearise(...).k_eq`).
    Returns a `Preview` with K (4, 2) and K_preview (N, 2)."""
    if getattr(vehicle, "n_corners", 1) != 2:
        raise JaxsusError("wheelbase_preview needs a HalfCar")
    dt, n_l = vehicle.dt, vehicle.delay_steps
    n_r = n_l if horizon is None else horizon_steps(horizon, dt)
    n_f = horizon_steps(front_horizon, dt, name="front_horizon")
    if n_r > n_l + n_f:
        raise JaxsusError(f"the rear corner's horizon ({n_r} periods) must be at most the "
                          f"wheelbase delay N_L = {n_l} plus the front sensor's {n_f} periods")
    k_ts = [None, None] if k_t is None else list(np.broadcast_to(np.asarray(k_t, float), (2,)))
    designs = [preview_lqr(vehicle.corner(i), q1, q2, q3, n * dt, dt, f_min=f_min, k_t=k_ts[i])
               for i, n in ((0, n_f), (1, n_r))]
    n = max(n_f, n_r)
    Kp = np.zeros((n, 2))
    for i, d in enumerate(designs):
        Kp[:len(d.K_preview), i] = d.K_preview
    return Preview(K=np.stack([d.K for d in designs], axis=-1), K_preview=Kp, dt=dt)
