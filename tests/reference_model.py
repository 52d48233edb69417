"""Independent reference implementation of docs/model.md sections 1-6, 9 and 10 (one road).

Pure numpy + scipy, written plainly for correctness, not speed. It is the test
oracle for the JAX library and deliberately shares no code with ``jaxsus``.

Conventions (see docs/model.md):
  * upward positive; states z_s, v_s, z_u, v_u measured from the static
    equilibrium on a rigid road with z_r = 0;
  * q = q_s + z_r - z_u, W = k_t max(0, q - z0), z0 = f(W) (soft) or 0 (rigid),
    solved exactly with ``scipy.optimize.brentq`` at every evaluation of the
    dynamics;
  * controller force and road sample held (zero-order hold) over each control
    period; metrics sampled at the start of every period;
  * optional actuator (section 10): the command limited at the period start, then
    the applied force F_a either in closed form at each RK4 stage time or, with
    solve_ivp, as a fifth ODE state F_a' = (u_s - F_a) / tau;
  * optional end stops (section 14): beyond the travel s_max an elastic stop adds
    -k_es (|d| - s_max) sign(d) to the force on the body (the opposite on the wheel),
    d = z_s - z_u, at every evaluation of the dynamics; the range metrics
    liftoff_fraction, end_stop_fraction and peak_end_stop_force;
  * ISO 2631-1 comfort (section 9): the period-start a_s weighted by Wk, either with
    scipy's bilinear transform of each analog factor (prewarped at its corner) and
    ``sosfilt`` (the scheme the in-scan filter documents), or exactly by FFT.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp
from scipy.linalg import solve_continuous_are
from scipy.optimize import brentq
from scipy.signal import bilinear, freqs, sosfilt

G = 9.81

DEFAULT_VEHICLE = {"m_s": 420.0, "m_u": 55.0, "k_s": 40e3, "c_s": 2.5e3, "k_t": 230e3,
                   "width": 0.30, "diameter": 0.90}
DEFAULT_SOIL = {"n": 0.7, "k_c": 5.27e3, "k_phi": 1515.04e3}  # SI: N/m^(n+1), N/m^(n+2)
DEFAULT_VIC = {"M_base": 900.0, "C_base": 2500.0, "K_base": 3000.0, "alpha": 1e5, "beta": 60.0,
               "gamma": 2e4, "lambda_": 1e5, "epsilon": 300.0, "delta_ref": 0.005, "a_ref": 2.5,
               "M_range": (420.0, 3000.0), "C_range": (0.0, 8000.0), "K_range": (0.0, 30000.0)}
DEFAULT_SKYHOOK_C = 5000.0  # N s/m, ideal skyhook F = -c_sky * v_s

# Section 6's six: what the compiled peers in benchmarks/ compute (they import this name).
METRIC_NAMES = ("rms_body_acc", "rms_susp_defl", "peak_susp_defl", "rms_tire_defl",
                "mean_abs_power", "mean_pos_power")
ACTUATOR_METRIC_NAMES = ("rms_force", "saturation_fraction")  # section 10; simulate_ref only
COMFORT_METRIC_NAMES = ("wk_rms_body_acc", "vdv_body_acc")  # section 9; simulate_ref only
RANGE_METRIC_NAMES = ("liftoff_fraction", "end_stop_fraction",
                      "peak_end_stop_force")  # section 14; simulate_ref only
DEFAULT_TRAVEL = 0.075  # m, the rattle space (section 12)

ISO_CLASS_GD = {c: 16e-6 * 4.0 ** i for i, c in enumerate("ABCDEFGH")}  # G_d(n0), m^3

_BRENT_RTOL = 4.0 * np.finfo(float).eps  # smallest rtol brentq accepts (8.9e-16)


# ----------------------------------------------------------------------------
# Soil contact
# ----------------------------------------------------------------------------
def sinkage_ref(W, soil, width, diameter) -> float:
    """Bekker rigid-wheel sinkage, paper eq. 18: z0 = f(W); 0 for W <= 0."""
    W = float(W)
    if W <= 0.0:
        return 0.0
    n = float(soil["n"])
    denom = width * (3.0 - n) * (soil["k_c"] / width + soil["k_phi"]) * math.sqrt(diameter)
    return (3.0 * W / denom) ** (2.0 / (2.0 * n + 1.0))


def contact_ref(q, k_t, soil, width, diameter):
    """Exact tire-soil algebraic loop. Returns (W, z0).

    For q > 0, z0 is the root in (0, q) of h(z) = z - f(k_t (q - z)) (brentq),
    W = k_t (q - z0). For q <= 0 the wheel is off the ground: (0, 0).
    """
    q = float(q)
    if q <= 0.0:
        return 0.0, 0.0

    def h(z):
        return z - sinkage_ref(k_t * (q - z), soil, width, diameter)

    h0 = h(0.0)
    if h0 >= 0.0:  # f(k_t q) underflowed to 0: no sinkage representable
        return k_t * q, 0.0
    xtol = min(1e-15, 1e-13 * q)
    z0 = brentq(h, 0.0, q, xtol=xtol, rtol=_BRENT_RTOL, maxiter=500)
    W = k_t * (q - z0)
    return W, z0


def contact_rigid_ref(q, k_t):
    q = float(q)
    return (k_t * q, 0.0) if q > 0.0 else (0.0, 0.0)


def static_sinkage_ref(vehicle=DEFAULT_VEHICLE, soil=DEFAULT_SOIL) -> float:
    W_s = (vehicle["m_s"] + vehicle["m_u"]) * G
    return sinkage_ref(W_s, soil, vehicle["width"], vehicle["diameter"])


def k_soil_ref(W, soil, width, diameter) -> float:
    """Soil stiffness dW/dz0 = (2n+1)/2 * W / z0 at load W."""
    z0 = sinkage_ref(W, soil, width, diameter)
    return (2.0 * soil["n"] + 1.0) / 2.0 * W / z0


# ----------------------------------------------------------------------------
# LQR on the rigid-road nominal model
# ----------------------------------------------------------------------------
def lqr_matrices_ref(vehicle=DEFAULT_VEHICLE, q1=0.8, q2=1000.0, q3=1000.0):
    """(A, B, C, D, Q, R, N) for x = [z_s - z_u, v_s, z_u - z_r, v_u], u = F."""
    m_s, m_u = vehicle["m_s"], vehicle["m_u"]
    k_s, c_s, k_t = vehicle["k_s"], vehicle["c_s"], vehicle["k_t"]
    A = np.array([
        [0.0, 1.0, 0.0, -1.0],
        [-k_s / m_s, -c_s / m_s, 0.0, c_s / m_s],
        [0.0, 0.0, 0.0, 1.0],
        [k_s / m_u, c_s / m_u, -k_t / m_u, -c_s / m_u],
    ])
    B = np.array([[0.0], [1.0 / m_s], [0.0], [-1.0 / m_u]])
    C = np.array([[-k_s / m_s, -c_s / m_s, 0.0, c_s / m_s]])  # a_s = C x + D u
    D = np.array([[1.0 / m_s]])
    Q = q1 * C.T @ C + np.diag([q2, 0.0, q3, 0.0])
    R = q1 * D.T @ D
    N = q1 * C.T @ D
    return A, B, C, D, Q, R, N


def lqr_ref(vehicle=DEFAULT_VEHICLE, q1=0.8, q2=1000.0, q3=1000.0):
    """Returns (K, S, E): gain (4,), Riccati solution (4,4), eig(A - B K)."""
    A, B, _C, _D, Q, R, N = lqr_matrices_ref(vehicle, q1, q2, q3)
    S = solve_continuous_are(A, B, Q, R, s=N)
    K = np.linalg.solve(R, B.T @ S + N.T)  # (1, 4)
    E = np.linalg.eigvals(A - B @ K)
    return K.ravel(), S, E


# ----------------------------------------------------------------------------
# ISO 8608 road (exact discretisation of docs/model.md sec. 3), numpy RNG
# ----------------------------------------------------------------------------
def iso8608_roads_ref(n_roads, n_steps, dt, road_class="C", v=20.0, f_min=0.01, n0=0.1,
                      seed=0, z_start=0.0):
    """(n_roads, n_steps) profiles: z_{k+1} = phi z_k + sigma sqrt((1-phi^2)/(2a)) xi_k.

    sigma = pi n0 sqrt(2 G_d(n0) v), a = 2 pi f_min, phi = exp(-a dt),
    xi = np.random.default_rng(seed).standard_normal((n_roads, n_steps - 1)).
    """
    Gd = ISO_CLASS_GD[road_class] if isinstance(road_class, str) else float(road_class)
    sigma = math.pi * n0 * math.sqrt(2.0 * Gd * v)
    a = 2.0 * math.pi * f_min
    phi = math.exp(-a * dt)
    gain = sigma * math.sqrt((1.0 - phi * phi) / (2.0 * a))
    xi = np.random.default_rng(seed).standard_normal((n_roads, max(n_steps - 1, 0)))
    z = np.empty((n_roads, n_steps))
    z[:, 0] = z_start
    for k in range(n_steps - 1):
        z[:, k + 1] = phi * z[:, k] + gain * xi[:, k]
    return z


# ----------------------------------------------------------------------------
# Simulation
# ----------------------------------------------------------------------------
# ----------------------------------------------------------------------------
# ISO 2631-1 Wk weighting (section 9)
# ----------------------------------------------------------------------------
def _wk_factors():
    """The four analog factors of section 9: (num, den) polynomials in s, and the Hz each
    is prewarped at (its corner; the upward step at the geometric mean of f5 and f6)."""
    w1, w2, w3, w4, w5, w6 = (2.0 * math.pi * f for f in (0.4, 100.0, 12.5, 12.5, 2.37, 3.35))
    q4, q5, q6 = 0.63, 0.91, 0.91
    r2 = math.sqrt(2.0)
    return [([1.0, 0.0, 0.0], [1.0, r2 * w1, w1 ** 2], 0.4),
            ([w2 ** 2], [1.0, r2 * w2, w2 ** 2], 100.0),
            ([1.0 / w3, 1.0], [1.0 / w4 ** 2, 1.0 / (q4 * w4), 1.0], 12.5),
            ([1.0, w5 / q5, w5 ** 2], [1.0, w6 / q6, w6 ** 2], math.sqrt(2.37 * 3.35))]


def wk_analog_ref(f_hz):
    """The complex analog Wk at f_hz (Hz), via scipy.signal.freqs (its abs is the gain)."""
    w = 2.0 * np.pi * np.asarray(f_hz, float)
    h = np.ones_like(w, dtype=complex)
    for b, a, _ in _wk_factors():
        h = h * freqs(b, a, worN=w)[1]
    return h


def wk_filter_ref(a_s, dt):
    """a_s (samples every dt s) weighted by the discrete Wk, from rest: scipy's bilinear
    transform of each factor with the sample rate chosen to prewarp it at its corner
    (capped at 1/(4 dt), where the tan stays finite), then sosfilt."""
    rows = []
    for b, a, f_p in _wk_factors():
        w_p = 2.0 * math.pi * min(f_p, 0.25 / dt)
        bz, az = bilinear(b, a, fs=w_p / (2.0 * math.tan(0.5 * w_p * dt)))
        bz = np.concatenate([bz, np.zeros(3 - len(bz))])  # in powers of 1/z: pad the tail
        rows.append(np.concatenate([bz / az[0], az / az[0]]))
    return sosfilt(np.array(rows), np.asarray(a_s, float))


def wk_exact_ref(a_s, dt):
    """a_s weighted by the exact analog Wk, from rest: FFT with 30 s of zero padding
    (a linear convolution: the slowest Wk mode, 1.78 /s, has decayed by e^-53)."""
    a = np.asarray(a_s, float)
    n = a.size
    n_fft = n + int(math.ceil(30.0 / dt))
    f = np.fft.rfftfreq(n_fft, dt)
    return np.fft.irfft(np.fft.rfft(a, n_fft) * wk_analog_ref(f), n_fft)[:n]


def comfort_ref(a_s, dt, exact=False) -> dict:
    """wk_rms_body_acc (m/s^2) and vdv_body_acc (m/s^1.75) of a_s sampled every dt s."""
    a_w = wk_exact_ref(a_s, dt) if exact else wk_filter_ref(a_s, dt)
    return {"wk_rms_body_acc": float(np.sqrt(np.mean(a_w ** 2))),
            "vdv_body_acc": float(np.sum(a_w ** 4 * dt) ** 0.25)}


def _clip(x, rng):
    lo, hi = rng
    return min(max(x, lo), hi)


def simulate_ref(road, dt, controller, terrain, vehicle=DEFAULT_VEHICLE, soil=DEFAULT_SOIL,
                 vic=DEFAULT_VIC, lqr_weights=(0.8, 1000.0, 1000.0), skyhook_c=DEFAULT_SKYHOOK_C,
                 method="rk4", substeps=1, return_trajectory=False, *, ivp_method="DOP853",
                 lqr_K=None, actuator=None, command=None, end_stop=None) -> dict:
    """Simulate one road (one sample per control period, ZOH) and return metrics.

    controller in {"passive", "lqr", "vic", "skyhook"}; terrain in {"rigid", "soft"};
    method "rk4" (classical RK4, ``substeps`` per period) or "solve_ivp"
    (per period, ``ivp_method`` DOP853/Radau, rtol 1e-10, atol 1e-13).
    ``actuator``: None (ideal) or a dict with any of ``bandwidth_hz``, ``force_limit``,
    ``power_limit`` (None = absent). ``command``: a function k -> command (N) used
    instead of the controller (e.g. a step). ``end_stop``: None (no stops) or a dict with
    ``travel`` (m, default 0.075) and ``stiffness`` (N/m, default 10 k_s).
    """
    road = np.asarray(road, dtype=float).ravel()
    N = road.size
    if N == 0:
        raise ValueError("empty road")
    if controller not in ("passive", "lqr", "vic", "skyhook"):
        raise ValueError(f"unknown controller {controller!r}")
    if terrain not in ("rigid", "soft"):
        raise ValueError(f"unknown terrain {terrain!r}")
    if method not in ("rk4", "solve_ivp"):
        raise ValueError(f"unknown method {method!r}")

    m_s, m_u = float(vehicle["m_s"]), float(vehicle["m_u"])
    k_s, c_s, k_t = float(vehicle["k_s"]), float(vehicle["c_s"]), float(vehicle["k_t"])
    b, Dw = float(vehicle["width"]), float(vehicle["diameter"])
    W_s = (m_s + m_u) * G
    q_s = W_s / k_t
    soft = terrain == "soft"

    if soft:
        def contact(q):
            return contact_ref(q, k_t, soil, b, Dw)
        z_eq = road[0] - sinkage_ref(W_s, soil, b, Dw)
    else:
        def contact(q):
            return contact_rigid_ref(q, k_t)
        z_eq = road[0]
    z_s0 = z_u0 = z_eq
    z_r0 = road[0]

    if controller == "lqr":
        if lqr_K is None:
            lqr_K = lqr_ref(vehicle, *lqr_weights)[0]
        K = [float(k) for k in np.asarray(lqr_K, float).ravel()]

    stops = end_stop is not None
    s_max = float((end_stop or {}).get("travel", DEFAULT_TRAVEL))
    k_es = float((end_stop or {}).get("stiffness") or 10.0 * k_s)

    def stop_force(d):
        """The stop's force on the body, N (0 inside the travel or without stops)."""
        if not stops or abs(d) <= s_max:
            return 0.0
        return -k_es * (abs(d) - s_max) * math.copysign(1.0, d)

    def deriv(zs, vs, zu, vu, F, zr):
        W, _ = contact(q_s + zr - zu)
        fe = k_s * (zs - zu) + c_s * (vs - vu) - stop_force(zs - zu)
        return vs, (F - fe) / m_s, vu, (fe - F + (W - W_s)) / m_u

    def rk4_period(x, F, zr):
        h = dt / substeps
        zs, vs, zu, vu = x
        for _ in range(substeps):
            k1 = deriv(zs, vs, zu, vu, F, zr)
            k2 = deriv(zs + 0.5 * h * k1[0], vs + 0.5 * h * k1[1],
                       zu + 0.5 * h * k1[2], vu + 0.5 * h * k1[3], F, zr)
            k3 = deriv(zs + 0.5 * h * k2[0], vs + 0.5 * h * k2[1],
                       zu + 0.5 * h * k2[2], vu + 0.5 * h * k2[3], F, zr)
            k4 = deriv(zs + h * k3[0], vs + h * k3[1], zu + h * k3[2], vu + h * k3[3], F, zr)
            zs = zs + h / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
            vs = vs + h / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
            zu = zu + h / 6.0 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
            vu = vu + h / 6.0 * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
        return (zs, vs, zu, vu)

    def ivp_period(x, F, zr):
        sol = solve_ivp(lambda t, y: deriv(y[0], y[1], y[2], y[3], F, zr), (0.0, dt),
                        np.array(x, float), method=ivp_method, rtol=1e-10, atol=1e-13)
        if not sol.success:
            raise RuntimeError(f"solve_ivp failed: {sol.message}")
        y = sol.y[:, -1]
        return (float(y[0]), float(y[1]), float(y[2]), float(y[3]))

    act = dict(actuator or {})
    bw, F_max, P_max = (act.get(key) for key in ("bandwidth_hz", "force_limit", "power_limit"))
    tau = None if bw is None else 1.0 / (2.0 * math.pi * bw)

    def limited(u, v_rel):
        """(u_s, saturated): the force limit, then the positive-power limit."""
        u_s, sat = u, False
        if F_max is not None and abs(u) > F_max:
            u_s, sat = math.copysign(F_max, u), True
        if P_max is not None and u_s * v_rel > P_max:
            u_s, sat = math.copysign(P_max / abs(v_rel), u_s), True
        return u_s, sat

    def rk4_lagged(x, Fa0, u_s, zr):
        """RK4 with F_a in closed form at each stage time (exact for the held u_s)."""
        h = dt / substeps
        y = np.array(x, float)

        def Fa(t):
            return u_s + (Fa0 - u_s) * math.exp(-t / tau)

        for i in range(substeps):
            t0 = i * h
            k1 = np.array(deriv(*y, Fa(t0), zr))
            k2 = np.array(deriv(*(y + 0.5 * h * k1), Fa(t0 + 0.5 * h), zr))
            k3 = np.array(deriv(*(y + 0.5 * h * k2), Fa(t0 + 0.5 * h), zr))
            k4 = np.array(deriv(*(y + h * k3), Fa(t0 + h), zr))
            y = y + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return tuple(float(v) for v in y), Fa(dt)

    def ivp_lagged(x, Fa0, u_s, zr):
        """The lag as a fifth ODE state, not its closed form."""
        def rhs(t, y):
            return (*deriv(y[0], y[1], y[2], y[3], y[4], zr), (u_s - y[4]) / tau)

        sol = solve_ivp(rhs, (0.0, dt), np.array([*x, Fa0], float), method=ivp_method,
                        rtol=1e-10, atol=1e-13)
        if not sol.success:
            raise RuntimeError(f"solve_ivp failed: {sol.message}")
        y = sol.y[:, -1]
        return (float(y[0]), float(y[1]), float(y[2]), float(y[3])), float(y[4])

    step = rk4_period if method == "rk4" else ivp_period
    lagged_step = rk4_lagged if method == "rk4" else ivp_lagged

    traj = {key: np.empty(N) for key in ("z_s", "v_s", "z_u", "v_u", "a_s", "F", "W", "z0",
                                         "u", "saturated", "F_es")}
    x = (z_eq, 0.0, z_eq, 0.0)
    a_prev = 0.0  # |a_s| of the previous period (VIC unit delay)
    Fa = 0.0  # applied force at the period start (only used with a lag)
    for k in range(N):
        zs, vs, zu, vu = x
        zr = float(road[k])
        defl = zs - zu
        fe = k_s * defl + c_s * (vs - vu)
        if controller == "passive":
            F = 0.0
        elif controller == "lqr":
            xl = (defl, vs, (zu - z_u0) - (zr - z_r0), vu)
            F = -(K[0] * xl[0] + K[1] * xl[1] + K[2] * xl[2] + K[3] * xl[3])
        elif controller == "skyhook":
            F = -skyhook_c * vs
        else:  # vic
            d = abs(defl)
            a = a_prev
            K_d = _clip(vic["K_base"] + vic["alpha"] * d, vic["K_range"])
            M_d = _clip(vic["M_base"] + vic["beta"] * a - vic["gamma"] * (d - vic["delta_ref"]),
                        vic["M_range"])
            C_d = _clip(vic["C_base"] - vic["lambda_"] * (d - vic["delta_ref"])
                        + vic["epsilon"] * (a - vic["a_ref"]), vic["C_range"])
            x_e = zs - z_s0
            F = (1.0 - m_s / M_d) * fe - (m_s / M_d) * (C_d * vs + K_d * x_e)
        if command is not None:
            F = float(command(k))
        u = F
        u_s, sat = limited(u, vs - vu)
        F = Fa if tau is not None else u_s  # applied at the period start
        a_s = (F - fe + stop_force(defl)) / m_s  # the stop acts on the body too
        W, z0 = contact(q_s + zr - zu)
        traj["z_s"][k], traj["v_s"][k], traj["z_u"][k], traj["v_u"][k] = zs, vs, zu, vu
        traj["a_s"][k], traj["F"][k], traj["W"][k], traj["z0"][k] = a_s, F, W, z0
        traj["u"][k], traj["saturated"][k] = u, sat
        traj["F_es"][k] = stop_force(defl)
        a_prev = abs(a_s)
        if tau is None:
            x = step(x, u_s, zr)
        else:
            x, Fa = lagged_step(x, Fa, u_s, zr)

    defl = traj["z_s"] - traj["z_u"]
    power = traj["F"] * (traj["v_s"] - traj["v_u"])
    out = {
        "rms_body_acc": float(np.sqrt(np.mean(traj["a_s"] ** 2))),
        "rms_susp_defl": float(np.sqrt(np.mean(defl ** 2))),
        "peak_susp_defl": float(np.max(np.abs(defl))),
        "rms_tire_defl": float(np.sqrt(np.mean(((traj["W"] - W_s) / k_t) ** 2))),
        "mean_abs_power": float(np.mean(np.abs(power))),
        "mean_pos_power": float(np.mean(np.maximum(power, 0.0))),
        "rms_force": float(np.sqrt(np.mean(traj["F"] ** 2))),
        "saturation_fraction": float(np.mean(traj["saturated"])),
        "liftoff_fraction": float(np.mean(traj["W"] == 0.0)),
        "end_stop_fraction": float(np.mean(np.abs(defl) > s_max)),
        "peak_end_stop_force": float(np.max(np.abs(traj["F_es"]))),
        **comfort_ref(traj["a_s"], dt),
    }
    if return_trajectory:
        out["trajectory"] = traj
    return out
