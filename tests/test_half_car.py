"""The half car (docs/model.md, "The half car"): every check against an independent reference.

- the equivalence check: with dynamic index I_y / (M l_f l_r) = 1 and M = 2 m_s each corner
  is the quarter car on its own road (front on samples N_L.., rear on 0..);
- a small numpy RK4 integrator of the half car's equations (written out here, with the
  reference contact of tests/reference_model.py) at the default dynamic index 0.496;
- the static loads, the wheelbase delay, the metrics' definitions, gradients against
  central finite differences, and the bad-input errors.
"""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsus
import reference_model as ref
from jaxsus import HalfCar, Model

G = 9.81
DT = 1e-3
N_SAMPLES = 420  # road samples: 251 periods at the default N_L = 169
SOIL = jaxsus.get_soil("sandy_loam_15")


@pytest.fixture(scope="module")
def roads():
    return np.asarray(jaxsus.generate_roads(7, jaxsus.iso_road("C"), 2, N_SAMPLES, DT))


def unit_index_car(**kw):
    """Dynamic index 1 with the dynamics' (L_eff) arms, M = 2 m_s."""
    hc = HalfCar(**kw)
    return HalfCar(M=840.0, I_y=840.0 * float(hc.l_f_eff) * float(hc.l_r_eff), **kw)


# --- the vehicle -------------------------------------------------------------------------

def test_defaults_and_geometry():
    hc = HalfCar()
    assert hc.delay_steps == round(3.378 / (20.0 * 1e-3)) == 169
    assert hc.wheelbase_eff == pytest.approx(169 * 0.02, rel=1e-15)  # 3.380 m
    assert float(hc.l_f) == float(hc.l_r) == pytest.approx(3.378 / 2)
    assert float(hc.l_f_eff) + float(hc.l_r_eff) == pytest.approx(3.380, rel=1e-14)
    assert float(hc.dynamic_index) == pytest.approx(1190.0 / (840.0 * 1.69 * 1.69), rel=1e-12)
    # static loads: M g l_r / L + m_u g and M g l_f / L + m_u g; their sum (M + 2 m_u) g
    hc = HalfCar(l_f=1.633, l_r=1.745)
    W = np.asarray(hc.static_load)
    assert W == pytest.approx([840 * G * 1.745 / 3.378 + 55 * G, 840 * G * 1.633 / 3.378 + 55 * G],
                              rel=1e-14)
    assert W.sum() == pytest.approx((840 + 2 * 55) * G, rel=1e-14)
    q = hc.corner(1)
    assert float(q.m_s) == pytest.approx(840 * 1.633 / 3.378, rel=1e-14)


@pytest.mark.parametrize("terrain", ["rigid", "soft"])
def test_static_equilibrium_is_at_rest(terrain):
    # HMMWV-like l_f != l_r: unequal corner loads and sinkages, a tilted rest; a flat road
    # stays at rest
    hc = HalfCar(l_f=1.633, l_r=1.745)
    model = Model(vehicle=hc, terrain=jaxsus.Rigid() if terrain == "rigid" else SOIL)
    res = jaxsus.simulate(model, np.full(400, 0.03), trajectory=True)
    assert float(jnp.max(jnp.abs(res.trajectory.a_s))) < 1e-9
    W = np.asarray(res.trajectory.W)
    np.testing.assert_allclose(W.sum(axis=-1), (840 + 2 * 55) * G, rtol=1e-12)
    if terrain == "soft":
        z = np.asarray(res.metrics.mean_sink)
        want = [ref.sinkage_ref(w, ref.DEFAULT_SOIL, 0.30, 0.90) for w in hc.static_load]
        assert z == pytest.approx(want, rel=1e-9)
        assert z[0] > z[1]  # the front carries more (l_f < l_r)


# --- 15.6.1: the equivalence check -----------------------------------------------------

CORE = ("rms_body_acc", "rms_susp_defl", "peak_susp_defl", "rms_tire_defl", "mean_abs_power",
        "mean_pos_power")


@pytest.mark.parametrize("terrain,controller", [("rigid", "passive"), ("soft", "passive"),
                                                ("soft", "vic"), ("soft", "lqr")])
def test_unit_dynamic_index_is_two_quarter_cars(roads, terrain, controller):
    hc = unit_index_car()
    n_l = hc.delay_steps
    ter = jaxsus.Rigid() if terrain == "rigid" else SOIL
    ctrl = {"passive": jaxsus.Passive(), "vic": jaxsus.VIC(),
            "lqr": jaxsus.LQR.design(hc)}[controller]
    ctrl_q = ctrl if controller != "lqr" else jaxsus.LQR.design(jaxsus.Vehicle())
    road = roads[0]  # one road: the batched path is tested below
    names = CORE + ("rms_force",)
    sim = lambda m, r: jaxsus.simulate(m, r, metrics=names).metrics  # noqa: E731
    half = sim(Model(vehicle=hc, terrain=ter, controller=ctrl), road)
    n = N_SAMPLES - n_l
    front = sim(Model(terrain=ter, controller=ctrl_q), road[n_l:])
    rear = sim(Model(terrain=ter, controller=ctrl_q), road[:n])
    for k in names:
        h = np.asarray(getattr(half, k))
        for i, q in enumerate((front, rear)):
            want = np.asarray(getattr(q, k))
            err = abs(h[i] - want) / abs(want) if want != 0 else abs(h[i])
            assert err < 1e-9, (k, i, err)


# --- an independent numpy reference of the equations of motion -------------------------

def half_car_ref(road, dt, n_l, p, soil=None, K=None):
    """RK4 of the half car (docs/model.md), force held over the period, road held: one
    profile, rear on sample k, front on k + n_l. `p`: dict of M, I_y, l_f, l_r, m_u, k_s,
    c_s, k_t, width, diameter; `K`: per-corner LQR gains (2, 4) or None (passive).
    Returns per-period signals."""
    M, I_y, lf, lr = p["M"], p["I_y"], p["l_f"], p["l_r"]
    m_u, k_s, c_s, k_t = p["m_u"], p["k_s"], p["c_s"], p["k_t"]
    L = lf + lr
    Ws = M * G * np.array([lr, lf]) / L + m_u * G
    qs = Ws / k_t

    def tire(q):
        if soil is None:
            return np.array([ref.contact_rigid_ref(x, k_t) for x in q])
        return np.array([ref.contact_ref(x, k_t, soil, p["width"], p["diameter"]) for x in q])

    def corner(x):
        zb, vb, th, om, zuf, vuf, zur, vur = x
        return (np.array([zb + lf * th, zb - lr * th]), np.array([vb + lf * om, vb - lr * om]),
                np.array([zuf, zur]), np.array([vuf, vur]))

    def deriv(x, F, zr):
        zs, vs, zu, vu = corner(x)
        W = tire(qs + zr - zu)[:, 0]
        f = -k_s * (zs - zu) - c_s * (vs - vu) + F
        ab = (f[0] + f[1]) / M
        al = (lf * f[0] - lr * f[1]) / I_y
        au = (-f + W - Ws) / m_u
        return np.array([x[1], ab, x[3], al, vu[0], au[0], vu[1], au[1]]), W

    zr0 = np.array([road[n_l], road[0]])
    z_star = (np.array([ref.sinkage_ref(w, soil, p["width"], p["diameter"]) for w in Ws])
              if soil is not None else np.zeros(2))
    zu0 = zr0 - z_star
    x = np.array([(lr * zu0[0] + lf * zu0[1]) / L, 0.0, (zu0[0] - zu0[1]) / L, 0.0,
                  zu0[0], 0.0, zu0[1], 0.0])
    rest = corner(x)
    out = {k: [] for k in ("a_s", "defl", "tire", "a_cg", "alpha", "F", "vrel", "sink")}
    for k in range(len(road) - n_l):
        zr = np.array([road[k + n_l], road[k]])
        zs, vs, zu, vu = corner(x)
        if K is None:
            F = np.zeros(2)
        else:
            st = np.stack([zs - rest[0] - (zu - rest[2]), vs, (zu - rest[2]) - (zr - zr0), vu])
            F = -np.einsum("ci,ic->c", K, st)
        dx, W = deriv(x, F, zr)
        out["a_s"].append([dx[1] + lf * dx[3], dx[1] - lr * dx[3]])
        out["a_cg"].append(dx[1])
        out["alpha"].append(dx[3])
        out["defl"].append(zs - zu)
        out["tire"].append((W - Ws) / k_t)
        out["F"].append(F)
        out["vrel"].append(vs - vu)
        out["sink"].append(tire(qs + zr - zu)[:, 1])
        k1 = dx
        k2 = deriv(x + 0.5 * dt * k1, F, zr)[0]
        k3 = deriv(x + 0.5 * dt * k2, F, zr)[0]
        k4 = deriv(x + dt * k3, F, zr)[0]
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return {k: np.asarray(v) for k, v in out.items()}


def _rms(x, axis=0):
    return np.sqrt(np.mean(np.square(x), axis=axis))


@pytest.mark.parametrize("terrain,controller", [("rigid", "passive"), ("rigid", "lqr"),
                                                ("soft", "passive")])
def test_against_numpy_reference(roads, terrain, controller):
    hc = HalfCar(l_f=1.633, l_r=1.745, m_u=np.array([55.0, 60.0]))  # index 0.50, unequal
    road = roads[0, :300]
    p = {"M": 840.0, "I_y": 1190.0, "l_f": float(hc.l_f_eff), "l_r": float(hc.l_r_eff),
         "m_u": np.array([55.0, 60.0]), "k_s": 40e3, "c_s": 2.5e3, "k_t": 230e3,
         "width": 0.30, "diameter": 0.90}
    K = None
    ctrl = jaxsus.Passive()
    if controller == "lqr":  # per corner: the reference LQR of each corner's quarter car
        Ks = []
        for i, lever in enumerate((1.745, 1.633)):
            v = dict(ref.DEFAULT_VEHICLE, m_s=840.0 * lever / 3.378, m_u=p["m_u"][i])
            Ks.append(ref.lqr_ref(v)[0])
        K = np.array(Ks)
        ctrl = jaxsus.LQR.design(hc)
        assert np.asarray(ctrl.K).T == pytest.approx(K, rel=1e-8)
        ctrl = jaxsus.LQR(K=K.T)  # the same gains in both
    soil = None if terrain == "rigid" else ref.DEFAULT_SOIL
    r = half_car_ref(road, DT, hc.delay_steps, p, soil, K)
    m = jaxsus.simulate(Model(vehicle=hc, terrain=jaxsus.Rigid() if soil is None else SOIL,
                              controller=ctrl), road).metrics
    want = {"rms_body_acc": _rms(r["a_s"]), "rms_susp_defl": _rms(r["defl"]),
            "peak_susp_defl": np.abs(r["defl"]).max(0), "rms_tire_defl": _rms(r["tire"]),
            "rms_acc_cg": _rms(r["a_cg"]), "rms_acc_pitch": _rms(r["alpha"]),
            "damper_power": np.mean(2.5e3 * r["vrel"]**2, axis=0),
            "mean_abs_power": np.mean(np.abs(r["F"] * r["vrel"]), axis=0),
            "mean_sink": np.mean(r["sink"], axis=0)}
    for k, v in want.items():
        got = np.asarray(getattr(m, k))
        assert got == pytest.approx(v, rel=1e-9, abs=1e-15), k


# --- gradients ---------------------------------------------------------------------------

def test_gradients_match_central_differences(roads):
    road = jnp.asarray(roads[0, :260])

    def f(x):  # (M, I_y, VIC C_base) -> rms_acc_cg + rms_acc_pitch on soft soil
        hc = HalfCar(M=x[0], I_y=x[1])
        model = Model(vehicle=hc, terrain=SOIL, controller=jaxsus.VIC(C_base=x[2]))
        m = jaxsus.simulate(model, road, metrics=("rms_acc_cg", "rms_acc_pitch")).metrics
        return m.rms_acc_cg + m.rms_acc_pitch

    x0 = jnp.array([840.0, 1190.0, 2500.0])
    g = np.asarray(jax.jit(jax.grad(f))(x0))
    f = jax.jit(f)
    for i in range(3):
        h = 1e-5 * float(x0[i])
        e = jnp.zeros(3).at[i].set(h)
        fd = (float(f(x0 + e)) - float(f(x0 - e))) / (2 * h)
        assert g[i] == pytest.approx(fd, rel=1e-5), i


# --- the metric selection, the trajectory ----------------------------------------------

def test_metric_names_and_selection(roads):
    model = Model(vehicle=HalfCar())
    assert set(jaxsus.HALF_CAR_METRICS) <= set(jaxsus.metric_names_for(model.vehicle))
    m = jaxsus.simulate(model, roads[:, :300], metrics=("rms_acc_pitch", "rms_body_acc")).metrics
    assert m.names == ("rms_body_acc", "rms_acc_pitch")
    assert np.shape(m.rms_body_acc) == (2, 2) and np.shape(m.rms_acc_pitch) == (2,)
    with pytest.raises(jaxsus.JaxsusError, match="rms_acc_cg"):
        jaxsus.simulate(Model(), roads[:, :300], metrics="rms_acc_cg")
    full = jaxsus.simulate(model, roads[:, :300], trajectory=True)
    assert full.t.shape == (300 - 169,)
    assert full.trajectory.a_s.shape == (2, 300 - 169, 2)
    # the rear wheel's road is the profile, the front's N_L samples ahead
    assert np.array_equal(np.asarray(full.trajectory.z_r)[:, :, 1], roads[:, :131])
    assert np.array_equal(np.asarray(full.trajectory.z_r)[:, :, 0], roads[:, 169:300])


# --- bad input ---------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs,match", [
    ({"M": -1.0}, r"half_car.M must be in \(0, inf\) kg"),
    ({"I_y": 0.0}, r"half_car.I_y must be in \(0, inf\)"),
    ({"l_f": 1.0, "l_r": 2.0}, r"half_car.l_f \+ l_r must equal L = 3.378 m"),
    ({"l_f": -1.0, "l_r": 4.378}, r"half_car.l_f must be in \(0, inf\) m"),
    ({"L": 0.05}, r"wheelbase delay N_L = round\(L / \(v dt\)\) must be in \[3, inf\)"),
    ({"speed": 0.0}, r"half_car.speed must be in \(0, inf\) m/s"),
    ({"m_u": [55.0, 55.0, 55.0]}, r"half_car.m_u must be one number or one per corner"),
    ({"k_s": [40e3, -1.0]}, r"half_car.k_s must be in \(0, inf\) N/m"),
])
def test_bad_input(kwargs, match):
    with pytest.raises(jaxsus.JaxsusError, match=match):
        HalfCar(**kwargs)


def test_bad_model_and_road():
    with pytest.raises(jaxsus.JaxsusError, match="HalfCar\\(dt=...\\) must equal"):
        Model(vehicle=HalfCar(), dt=2e-3)
    with pytest.raises(jaxsus.JaxsusError, match="more than N_L = 169 samples"):
        jaxsus.simulate(Model(vehicle=HalfCar()), np.zeros(169))


# --- 15.6.2 and 15.6.3: the frequency response and the modes ------------------------

def quarter_car_H_ref(f_hz, m_s, m_u, k_s, c_s, k_eq):
    """a_s / z_r of the passive quarter car, from its two equations of motion (numpy)."""
    out = []
    for f in f_hz:
        s = 2j * np.pi * f
        ks = k_s + c_s * s
        Mx = np.array([[m_s * s**2 + ks, -ks], [-ks, m_u * s**2 + ks + k_eq]])
        z_s, _ = np.linalg.solve(Mx, np.array([0.0, k_eq]))
        out.append(s**2 * z_s)
    return np.array(out)


@pytest.mark.parametrize("terrain", ["rigid", "soft"])
def test_frf_closed_form_at_unit_dynamic_index(terrain):
    from jaxsus import frf

    hc = unit_index_car()
    ter = jaxsus.Rigid() if terrain == "rigid" else SOIL
    lin = frf.linearise(Model(vehicle=hc, terrain=ter))
    k_t = 230e3
    if terrain == "rigid":
        k_eq = k_t
    else:
        W_s = (420.0 + 55.0) * G
        k_soil = ref.k_soil_ref(W_s, ref.DEFAULT_SOIL, 0.30, 0.90)
        k_eq = k_t * k_soil / (k_t + k_soil)
    assert np.asarray(lin.k_eq) == pytest.approx([k_eq, k_eq], rel=1e-9)
    f = np.geomspace(0.3, 30.0, 200)
    Hq = quarter_car_H_ref(f, 420.0, 55.0, 40e3, 2.5e3, k_eq)
    tau = hc.wheelbase_eff / 20.0
    assert lin.delay == pytest.approx(tau, rel=1e-15)
    w = 2 * np.pi * f
    heave, pitch = np.asarray(lin.response(f, "heave")), np.asarray(lin.response(f, "pitch"))
    delay = np.exp(-1j * w * tau)
    np.testing.assert_allclose(heave, Hq * (1 + delay) / 2, rtol=1e-9, atol=1e-9 * abs(Hq).max())
    np.testing.assert_allclose(pitch, Hq * (1 - delay) / hc.wheelbase_eff, rtol=1e-9,
                               atol=1e-9 * abs(Hq).max())
    # the magnitudes of docs/model.md: |cos(w L_eff / 2v)| and 2 |sin(.)| / L_eff
    np.testing.assert_allclose(np.abs(heave), np.abs(Hq) * np.abs(np.cos(w * tau / 2)),
                               rtol=1e-8, atol=1e-9 * abs(Hq).max())
    np.testing.assert_allclose(np.abs(pitch), np.abs(Hq) * 2 * np.abs(np.sin(w * tau / 2))
                               / hc.wheelbase_eff, rtol=1e-8, atol=1e-9 * abs(Hq).max())


def half_car_A_ref(M, I_y, lf, lr, m_u, k_s, c_s, k_eq):
    """The 8 x 8 state matrix of the passive half car, (z_b, v_b, th, om, z_uf, z_ur,
    v_uf, v_ur), written out from its equations of motion."""
    A = np.zeros((8, 8))
    arm = np.array([lf, -lr])
    A[0, 1] = A[2, 3] = A[4, 6] = A[5, 7] = 1.0
    for c in range(2):
        # f_c = -k_s (z_b + arm th - z_u) - c_s (v_b + arm om - v_u) on the body
        row_f = np.zeros(8)
        row_f[[0, 2, 4 + c]] = -k_s, -k_s * arm[c], k_s
        row_f[[1, 3, 6 + c]] = -c_s, -c_s * arm[c], c_s
        A[1] += row_f / M
        A[3] += arm[c] * row_f / I_y
        A[6 + c] += -row_f / m_u
        A[6 + c, 4 + c] -= k_eq[c] / m_u
    return A


@pytest.mark.parametrize("terrain,undamped,want", [
    # docs/model.md (the half car's modes): bounce, pitch, wheel hop front and rear, Hz
    ("rigid", True, [1.431, 2.029, 11.17, 11.19]),
    ("rigid", False, [1.463, 2.132]),
    ("soft", True, [1.317, 1.860, 8.24, 8.29]),
])
def test_eigenfrequencies(terrain, undamped, want):
    from jaxsus import frf

    c_s = 1e-9 if undamped else 2.5e3
    hc = HalfCar(c_s=c_s)
    ter = jaxsus.Rigid() if terrain == "rigid" else SOIL
    lin = frf.linearise(Model(vehicle=hc, terrain=ter))
    modes = lin.modes()
    got = [m["f_hz"] for m in modes]
    assert got[:len(want)] == pytest.approx(want, abs=0.006)
    if not undamped:
        assert [m["damping_ratio"] for m in modes[:2]] == pytest.approx([0.24, 0.35], abs=0.005)
    # and the eigenvalues of the matrix written out by hand
    A = half_car_A_ref(840.0, 1190.0, hc.wheelbase_eff / 2, hc.wheelbase_eff / 2, 55.0, 40e3,
                       c_s, np.asarray(lin.k_eq))
    lam = np.linalg.eigvals(A)
    lam = lam[lam.imag > 0]
    np.testing.assert_allclose(sorted(np.abs(lam) / (2 * np.pi)), got, rtol=1e-10)


def test_frf_json_layout_and_simulated_estimate():
    from jaxsus import frf

    model = Model(vehicle=HalfCar())
    f = np.geomspace(0.5, 20.0, 300)
    res = frf.run_frf({"rigid": model}, simulate_estimate=False, f_hz=f)
    obj = frf.frf_json(res)["rigid"]
    for k in ("heave", "pitch"):
        assert set(obj[k]) >= {"f_hz", "gain_db", "peaks_hz", "peaks_db"}
        assert obj[k]["simulated"] is None
    assert obj["delay_steps"] == 169 and obj["wheelbase_eff_m"] == pytest.approx(3.38)
    assert [m["f_hz"] for m in obj["modes"]][:2] == pytest.approx([1.463, 2.132], abs=6e-4)
    # the simulated H1 estimate agrees with the linearisation where the response is smooth
    # (Welch segments long against the wheelbase delay: the delayed input stays inside)
    sim = frf.simulated_frf(model, n_roads=1, duration=16.384, nperseg=16384)
    for k in ("heave", "pitch"):
        s = sim[k]
        lin_db = np.asarray(res["rigid"]["lin"].gain_db(s.f_hz, k))
        band = (s.f_hz > 1.0) & (s.f_hz < 20.0) & (s.coherence > 0.97)
        assert band.sum() > 20
        assert np.median(np.abs(s.gain_db[band] - lin_db[band])) < 0.3, k


# --- the coupled half-car LQ design with wheelbase preview ---------------------------

def coupled_problem_ref(M, I_y, lf, lr, m_u, k_s, c_s, k_t, n_l, n_f, dt, q, f_min=0.01):
    """The augmented discrete LQ problem of the coupled design, written out here: the
    half car's continuous matrices, their zero-order hold (scipy's expm), the profile's
    shift register z[k..k+n_l+n_f] (rear on 0, front on n_l, AR(1) at the end), and the
    sum of both corners' quarter-car costs."""
    import scipy.linalg

    q1, q2, q3 = q
    A = half_car_A_ref(M, I_y, lf, lr, m_u, k_s, c_s, [k_t, k_t])
    arm = np.array([lf, -lr])
    B_F = np.zeros((8, 2))
    B_F[1] = 1 / M
    B_F[3] = arm / I_y
    B_F[6, 0] = B_F[7, 1] = -1 / m_u
    B_r = np.zeros((8, 2))
    B_r[6, 0] = B_r[7, 1] = k_t / m_u
    E = scipy.linalg.expm(np.block([[A, B_F, B_r], [np.zeros((4, 12))]]) * dt)
    Ad, Bd = E[:8, :8], E[:8, 8:]
    n = n_l + n_f
    nx = 8 + n + 1
    Aa = np.zeros((nx, nx))
    Aa[:8, :8] = Ad
    Aa[:8, 8 + n_l] += Bd[:, 2]
    Aa[:8, 8] += Bd[:, 3]
    Aa[8:8 + n, 9:9 + n] = np.eye(n)
    Aa[-1, -1] = np.exp(-2 * np.pi * f_min * dt)
    Ba = np.zeros((nx, 2))
    Ba[:8] = Bd[:, :2]
    # corner accelerations a = Ca X + D F; deflections and tire deflections
    Ca = np.zeros((2, nx))
    Ca[:, :8] = A[[1]] + arm[:, None] * A[[3]]
    D = B_F[[1]] + arm[:, None] * B_F[[3]]
    Q = q1 * Ca.T @ Ca
    for c, road in ((0, 8 + n_l), (1, 8)):
        d = np.zeros(nx)
        d[[0, 2, 4 + c]] = 1.0, arm[c], -1.0
        t = np.zeros(nx)
        t[[4 + c, road]] = 1.0, -1.0
        Q = Q + q2 * np.outer(d, d) + q3 * np.outer(t, t)
    return Aa, Ba, Q, q1 * D.T @ D, q1 * Ca.T @ D


@pytest.mark.parametrize("n_front", [0, 20])
def test_coupled_design_against_scipy_dare(n_front):
    import scipy.linalg

    hc = HalfCar(speed=20.0, dt=2e-3)  # N_L = 84
    q = (1.0, 3e4, 3e4)
    des = jaxsus.half_car_preview_lqr(hc, *q, front_horizon=n_front * 2e-3)
    lf = lr = hc.wheelbase_eff / 2
    A, B, Q, R, S = coupled_problem_ref(840.0, 1190.0, lf, lr, 55.0, 40e3, 2.5e3, 230e3,
                                        hc.delay_steps, n_front, 2e-3, q)
    P = scipy.linalg.solve_discrete_are(A, B, Q, R, s=S)
    G = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A + S.T)
    np.testing.assert_allclose(des.P, P, rtol=1e-7, atol=1e-9 * np.abs(P).max())
    np.testing.assert_allclose(des.K_abs, G, rtol=1e-7, atol=1e-8 * np.abs(G).max())
    assert des.K_road.shape == (2, hc.delay_steps + n_front)
    assert np.all(np.abs(des.level_gain) < 1e-2 * np.abs(des.K_state).max())


def test_coupled_design_decouples_at_unit_dynamic_index():
    # dynamic index 1: the two quarter cars' preview laws, the rear's over the wheelbase
    hc = unit_index_car(dt=2e-3)
    n_l, n_f, dt = hc.delay_steps, 10, 2e-3
    des = jaxsus.half_car_preview_lqr(hc, front_horizon=n_f * dt)
    rear = jaxsus.preview_lqr(jaxsus.Vehicle(), horizon=(n_l + n_f) * dt, dt=dt)
    front = jaxsus.preview_lqr(jaxsus.Vehicle(), horizon=n_f * dt, dt=dt)
    arm = hc.wheelbase_eff / 2
    # the quarter-car laws in absolute coordinates: K on (z_s, v_s, z_u, v_u), then z_r[k+j]
    def absolute(d):
        K = d.K
        Ka = np.array([K[0], K[1], K[2] - K[0], K[3]])
        Kr = np.concatenate([[d.level_gain - K[2] - d.K_preview.sum()], d.K_preview])
        return Ka, Kr
    (Kf, Krf), (Kr_, Krr) = absolute(front), absolute(rear)
    G = des.K_abs
    want_f = [Kf[0], Kf[1], arm * Kf[0], arm * Kf[1], Kf[2], 0.0, Kf[3], 0.0]
    want_r = [Kr_[0], Kr_[1], -arm * Kr_[0], -arm * Kr_[1], 0.0, Kr_[2], 0.0, Kr_[3]]
    scale = np.abs(G[:, :8]).max()
    np.testing.assert_allclose(G[0, :8], want_f, rtol=1e-6, atol=1e-8 * scale)
    np.testing.assert_allclose(G[1, :8], want_r, rtol=1e-6, atol=1e-8 * scale)
    road_f = np.zeros(n_l + n_f + 1)
    road_f[n_l:] = Krf
    np.testing.assert_allclose(G[0, 8:], road_f, rtol=1e-6, atol=1e-8 * np.abs(Krr).max())
    np.testing.assert_allclose(G[1, 8:], Krr, rtol=1e-6, atol=1e-8 * np.abs(Krr).max())


def test_coupled_and_wheelbase_preview_run_and_pay(roads):
    # on a rigid road the wheelbase preview lowers the LQ cost of the rear corner, the
    # coupled law that of both
    hc = HalfCar()
    model = lambda c: Model(vehicle=hc, controller=c)  # noqa: E731
    q = (1.0, 3e4, 3e4)
    names = ("rms_body_acc", "rms_susp_defl", "rms_tire_defl")

    def cost(c):
        m = jaxsus.simulate(model(c), roads, metrics=names).metrics
        return (q[0] * np.asarray(m.rms_body_acc)**2 + q[1] * np.asarray(m.rms_susp_defl)**2
                + q[2] * np.asarray(m.rms_tire_defl)**2).mean(axis=0)

    lqr = cost(jaxsus.wheelbase_preview(hc, *q, horizon=0.0))
    wb = cost(jaxsus.wheelbase_preview(hc, *q))
    coupled = cost(jaxsus.half_car_preview_lqr(hc, *q).controller())
    no_preview = cost(jaxsus.half_car_preview_lqr(hc, *q, wheelbase=False).controller())
    assert wb[1] < 0.9 * lqr[1]  # the rear corner's cost
    assert coupled.sum() < 0.9 * no_preview.sum() and coupled.sum() < wb.sum()


# --- the command line ----------------------------------------------------------------

def test_cli_simulate_and_frf(tmp_path, capsys, roads):
    import json

    from jaxsus.cli import main

    road = tmp_path / "r.npy"
    np.save(road, roads[:, :300])
    spec = tmp_path / "half.json"
    spec.write_text(json.dumps({"M": 900.0, "l_f": 1.633, "l_r": 1.745, "m_u": [55.0, 60.0]}))
    assert main(["simulate", "--vehicle", str(spec), "--road", str(road), "--terrain", "rigid",
                 "--metrics", "rms_body_acc,rms_acc_cg", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"rms_body_acc_front", "rms_body_acc_rear", "rms_acc_cg"}
    assert out["vehicle"]["delay_steps"] == 169
    want = jaxsus.simulate(Model(vehicle=HalfCar.from_json(str(spec))), roads[:, :300]).metrics
    assert out["rms_body_acc_rear"] == pytest.approx(np.asarray(want.rms_body_acc)[:, 1],
                                                     rel=1e-12)
    assert main(["frf", "--vehicle", "half", "--no-sim", "--json", "--terrain", "rigid",
                 "--out", str(tmp_path / "frf")]) == 0
    obj = json.loads(capsys.readouterr().out)["rigid"]
    assert {"heave", "pitch", "modes"} <= set(obj)
    assert min(obj["heave"]["gain_db"]) < 0  # the wheelbase filter's nulls
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"mass": 900.0}))
    assert main(["simulate", "--vehicle", str(bad), "--road", str(road)]) != 0
    assert "unknown key(s) mass" in capsys.readouterr().err


def test_range_warning_counts_roads_not_corners():
    from jaxsus._range import range_warning

    msg = range_warning({"liftoff_fraction": np.array([[0.5, 0.2], [0.0, 0.0], [0.0, 0.3]])},
                        False, 0.075)
    assert msg.startswith("2 of 3 roads outside the model's range")
