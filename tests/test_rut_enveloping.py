"""The rut soil's enveloping option (`RutTerrain(enveloping=True)`): every cell of the contact
window at its own road height, that of the road sample held while the wheel crosses it.

Checks: on a flat road and a road of constant height it is the point road's model exactly
(quarter car, half car); `window_force` with cell heights against an independent numpy
evaluation of the window formulas (numerical quadrature, not the library's closed form) and
its slope against a central difference; the cell heights and each wheel's road window
against their definitions, and a step in the road felt no earlier than the window reaches
it; on long sinusoids the difference to the point road falls with the wavelength; on ISO C
roads the enveloped contact dissipates less; a previewing controller reads its own window;
the command line. float64, small sizes (every rut program takes seconds to compile): one
batch of roads per vehicle, shared by the tests through module fixtures.
"""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from cli_check import assert_usage_error
from scipy.integrate import quad

import jaxsus
from jaxsus._simulate import lookahead_steps
from jaxsus._step import _wheel_roads
from jaxsus.cli import main

DT, V = 1e-3, 20.0
N_Q = 800  # quarter-car periods (0.8 s)
LAMBDAS = (2.0, 4.0, 8.0)  # sinusoid wavelengths, m (the window spans 0.4 m)
AMP = 2e-3  # their amplitude, m
STEP_AT = 400  # the step road's first raised sample
N_H = 120  # half-car periods


def _terrain(enveloping, **kw):
    return jaxsus.RutTerrain(speed=V, dt=DT, enveloping=enveloping, **kw)


def _quarter_roads():
    x = V * DT * np.arange(N_Q)
    sines = [AMP * np.sin(2 * np.pi * x / lam) for lam in LAMBDAS]
    step = np.where(np.arange(N_Q) >= STEP_AT, 0.02, 0.0)
    iso = np.asarray(jaxsus.generate_roads(11, jaxsus.iso_road("C", V), 2, N_Q, DT))
    return np.stack([np.zeros(N_Q), np.full(N_Q, 0.37), step, *sines, *iso])


FLAT, CONST, STEP, SINE, ISO = 0, 1, 2, slice(3, 3 + len(LAMBDAS)), slice(6, 8)


@pytest.fixture(scope="module")
def quarter():
    """`(roads, point run, enveloping run)` of the quarter car (trajectories kept)."""
    roads = _quarter_roads()
    runs = [jaxsus.simulate(jaxsus.Model(terrain=_terrain(env)), roads, trajectory=True)
            for env in (False, True)]
    return roads, *runs


@pytest.fixture(scope="module")
def half():
    car = jaxsus.HalfCar()
    n = car.delay_steps + N_H
    k = np.arange(n)
    roads = np.stack([np.zeros(n), np.full(n, -0.21),
                      np.where(k >= car.delay_steps + N_H // 2, 0.02, 0.0)])
    runs = [jaxsus.simulate(jaxsus.Model(vehicle=car, terrain=_terrain(env)), roads,
                            trajectory=True) for env in (False, True)]
    return car, roads, *runs


def _same_metrics(a, b, rows):
    for k, va in a.metrics.as_dict().items():
        if va is None:
            continue
        np.testing.assert_allclose(np.asarray(getattr(b.metrics, k))[rows],
                                   np.asarray(va)[rows], rtol=1e-13, atol=1e-300, err_msg=k)


def test_flat_and_constant_roads_are_the_point_model(quarter, half):
    _, pt, env = quarter
    _same_metrics(pt, env, [FLAT, CONST])
    np.testing.assert_array_equal(np.asarray(env.trajectory.W)[[FLAT, CONST]],
                                  np.asarray(pt.trajectory.W)[[FLAT, CONST]])
    _, _, pt, env = half
    _same_metrics(pt, env, [0, 1])


def test_a_step_is_felt_no_earlier_than_the_window_reaches_it(quarter, half):
    """The cells of period k lie on samples up to k + N_a (`road_ahead`): up to period
    STEP_AT - N_a - 1 nothing ahead has changed, bit for bit; the wheel (its contact ~0.2 m
    long, shorter than the window's 0.3 m) feels the step before its bottom dead centre
    reaches it. The half car: its front wheel, N_L samples ahead of the rear."""
    _, pt, env = quarter
    n_a = _terrain(True).road_ahead
    W_p, W_e = np.asarray(pt.trajectory.W)[STEP], np.asarray(env.trajectory.W)[STEP]
    k0 = STEP_AT - n_a
    np.testing.assert_array_equal(W_e[:k0], W_p[:k0])
    assert np.any(W_e[k0:STEP_AT] != W_p[k0:STEP_AT])
    car, _, pt, env = half
    W_p, W_e = np.asarray(pt.trajectory.W)[2, :, 0], np.asarray(env.trajectory.W)[2, :, 0]
    k0 = N_H // 2 - n_a
    np.testing.assert_array_equal(W_e[:k0], W_p[:k0])
    assert np.any(W_e[k0:N_H // 2] != W_p[k0:N_H // 2])


@pytest.mark.parametrize("n_sub", [1, 3, 4])
def test_cell_heights_are_the_samples_the_wheel_crosses_them_in(n_sub):
    """Ground cell c (counted from the road's start, n_sub per sample) lies on sample
    floor(c / n_sub); in sub-step i of period k the bottom dead centre is on cell
    k n_sub + i and the window's cell m on cell k n_sub + i + m."""
    t = jaxsus.RutTerrain(speed=V, dt=DT, n_sub=n_sub, enveloping=True)
    n_b, n_a = t.road_behind, t.road_ahead
    rng = np.random.default_rng(n_sub)
    profile = rng.normal(size=200)
    k = 40
    got = np.asarray(t.cell_heights(profile[k - n_b:k + n_a + 1]))
    m = np.arange(t.rut.n_cells) - t.rut.n_rear
    for i in range(n_sub):
        cells = k * n_sub + i + m
        want = profile[cells // n_sub] - profile[k]
        np.testing.assert_array_equal(got[i], want)
    # every sample the window touches is served, no more
    assert n_a == max((i + m[-1]) // n_sub for i in range(n_sub))
    assert n_b == -min((i + m[0]) // n_sub for i in range(n_sub))


def test_each_wheel_reads_its_own_road_window():
    car = jaxsus.HalfCar()
    n_l, n_a = car.delay_steps, 15
    profile = np.arange(400.0)
    k = 10
    z_r0 = jnp.asarray([5.0, 2.0])
    got = np.asarray(_wheel_roads(car, profile[k], jnp.asarray(profile[k + 1:k + 1 + n_l + n_a]),
                                  n_a, z_r0))
    np.testing.assert_array_equal(got[0], profile[k + n_l:k + n_l + n_a + 1] - 5.0)  # front
    np.testing.assert_array_equal(got[1], profile[k:k + n_a + 1] - 2.0)  # rear
    got = np.asarray(_wheel_roads(jaxsus.Vehicle(), profile[k],
                                  jnp.asarray(profile[k + 1:k + 1 + n_a]), n_a, 1.0))
    np.testing.assert_array_equal(got, profile[k:k + n_a + 1] - 1.0)


# --- the window force, from the formulas ---------------------------------------------------

def _reference_window_force(rut, tire, z, zeta, h):
    """W_soil from the window formulas in numpy: per cell penetration d_m = z + h_m -
    x_m^2 / D; the front arc g(z_n) S_f / S_0(z_n) (S_0 on flat ground, z_n = max(z,
    (2 dx)^2 / D)), the rear half of the bottom
    dead centre's cell and every rear cell integrated numerically (scipy's quad)."""
    s = rut.soil
    n, k_c, k_phi = float(s.n), float(s.k_c), float(s.k_phi)
    b, D, dx = float(tire.width), float(tire.diameter), rut.cell_size
    k_0, A_u = float(rut.k_0), float(rut.A_u)
    beta = math.gamma(n + 1) * math.gamma(0.5) / math.gamma(n + 1.5)
    k_w = 2 * (3 - n) / (3 * beta) * (k_c / b + k_phi)

    def k_u(zt):
        return max(k_0 + A_u * zt, k_w * zt ** n / zt) if zt > 0 else k_0

    def virgin(d):
        return k_w * max(d, 0.0) ** n

    def p(d, zt):
        if d >= zt:
            return virgin(d)
        return min(virgin(d), max(0.0, k_w * zt ** n - k_u(zt) * (zt - d)))

    def line(A, B, lo, hi):
        f = lambda x: max(0.0, A - B * x * x)  # noqa: E731
        pts = [math.sqrt(A / B)] if A > 0 and lo < math.sqrt(A / B) < hi else None
        return quad(f, lo, hi, points=pts, epsabs=0, epsrel=1e-13, limit=200)[0]

    i0 = rut.n_rear
    x = (np.arange(rut.n_cells) - i0) * dx
    d = z + h - x * x / D
    S_f = sum((0.5 if j == i0 else 1.0) * p(d[j], zeta[j]) for j in range(i0, rut.n_cells))
    z_n = max(z, (2 * dx) ** 2 / D)  # the normaliser's sinkage (positive)
    S_0 = sum((0.5 if j == i0 else 1.0) * virgin(z_n - x[j] ** 2 / D)
              for j in range(i0, rut.n_cells))
    g = b * (3 - n) * (k_c / b + k_phi) * math.sqrt(D) * z_n ** ((2 * n + 1) / 2) / 3
    W = g * S_f / S_0
    top = max(zeta[i0], z)
    W += b * line(k_w * top ** n - k_u(top) * (top - z), k_u(top) / D, 0.0, dx / 2)
    for j in range(i0):
        xm = abs(x[j])
        ku = k_u(zeta[j])
        A = (virgin(d[j]) + ku * xm * xm / D if d[j] > zeta[j]
             else k_w * zeta[j] ** n - ku * (zeta[j] - (z + h[j])))
        W += b * min(line(A, ku / D, xm - dx / 2, xm + dx / 2), dx * virgin(d[j]))
    return W


def _random_states(rut, n_states, seed=3):
    """Window states (z, zeta, h): a rut of mixed depth behind, partly loaded cells ahead,
    road heights of a few mm (0 at the bottom dead centre)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_states):
        z = rng.uniform(0.02, 0.035)
        zeta = np.clip(rng.uniform(-0.01, 0.04, rut.n_cells), 0.0, None)
        h = rng.normal(0.0, 3e-3, rut.n_cells)
        h[rut.n_rear] = 0.0
        out.append((z, zeta, h))
    # a wheel carried by raised cells ahead, its lowest point above the bottom dead
    # centre's surface (z < 0: the front arc's normaliser at its floor)
    h = np.where(np.arange(rut.n_cells) > rut.n_rear + 2, 0.02, 0.0)
    out.append((-0.0041234, np.zeros(rut.n_cells), h))  # no cell entering at z (a kink)
    return out


def test_window_force_with_heights_is_the_formulas_and_its_slope_the_difference():
    rut = jaxsus.RutSoil(A_u=2e9)  # a growing unloading stiffness: every term of k_u
    rut = jaxsus.RutTerrain(rut, speed=V, dt=DT).rut  # the simulator's 5 mm cells
    tire = jaxsus.Vehicle().tire
    for z, zeta, h in _random_states(rut, 6):
        W, dW = rut.window_force(jnp.asarray(z), jnp.asarray(zeta), tire, heights=jnp.asarray(h))
        want = _reference_window_force(rut, tire, z, zeta, h)
        assert float(W) == pytest.approx(want, rel=1e-10)
        e = 1e-8
        Wp = rut.window_force(jnp.asarray(z + e), jnp.asarray(zeta), tire, heights=h)[0]
        Wm = rut.window_force(jnp.asarray(z - e), jnp.asarray(zeta), tire, heights=h)[0]
        assert float(dW) == pytest.approx(float(Wp - Wm) / (2 * e), rel=1e-6)
        # the heights move every cell as the sinkage does, the front arc's normaliser aside
        assert float(W) != pytest.approx(float(rut.window_force(z, zeta, tire)[0]), rel=1e-3)


def test_the_contact_solve_rides_on_a_cell_ahead():
    """A cell ahead raised above the wheel's lowest point carries it: the sinkage below
    the bottom dead centre's surface is negative, the tire force still k_t (q - z) = W_soil,
    and the bracket's lower end is where no cell is touched."""
    rut = jaxsus.RutTerrain(speed=V, dt=DT).rut
    tire = jaxsus.Vehicle().tire
    h = np.zeros(rut.n_cells)
    h[rut.n_rear + 4:] = 0.03  # a 3 cm ledge 2 cm ahead
    zeta = np.zeros(rut.n_cells)
    z_lo = float(rut.lowest_contact(jnp.asarray(h), tire.diameter))
    assert z_lo == pytest.approx((4 * rut.cell_size) ** 2 / float(tire.diameter) - 0.03)
    # one compiled solve for the four q (called eagerly, each call's loop compiles anew)
    contact = jax.jit(lambda q: rut.contact(q, zeta, tire, heights=h))
    for q in (0.5 * z_lo, 0.0, 0.01):  # q <= 0: lift-off on the point road, not here
        W, z = contact(jnp.asarray(q))
        assert z_lo < float(z) < q
        assert float(W) > 0
        W_soil = rut.window_force(z, zeta, tire, heights=h)[0]
        assert float(W) == pytest.approx(float(tire.k_t) * (q - float(z)), rel=1e-12)
        assert float(W) == pytest.approx(float(W_soil), rel=1e-9)
    W, z = contact(jnp.asarray(z_lo - 1e-4))
    assert float(W) == 0.0 and float(z) == 0.0


# --- what enveloping changes -----------------------------------------------------------------

def _first_harmonic(W, lam):
    """The complex amplitude of the tire force at the road's frequency v / lam, fitted over
    the run's second half (the start transient decayed)."""
    t = DT * np.arange(N_Q)[N_Q // 2:]
    w = 2 * np.pi * V / lam
    X = np.column_stack([np.cos(w * t), np.sin(w * t), np.ones_like(t)])
    c = np.linalg.lstsq(X, W[N_Q // 2:], rcond=None)[0]
    return c[0] + 1j * c[1]


def test_long_waves_approach_the_point_road(quarter):
    """On a sinusoid much longer than the window the enveloped contact tends to the point
    road's: the tire force's amplitude differs by a share that falls as 1 / wavelength. First
    order, not second: the front arc sees the road's slope (a rising road loads the wheel
    ahead of its bottom dead centre) while the tire in series sees the sample under it, so
    enveloping is not a mere time shift of the input."""
    _, pt, env = quarter
    W_p, W_e = np.asarray(pt.trajectory.W)[SINE], np.asarray(env.trajectory.W)[SINE]
    rel = np.array([abs(abs(_first_harmonic(W_e[i], lam)) / abs(_first_harmonic(W_p[i], lam))
                        - 1.0) for i, lam in enumerate(LAMBDAS)])
    print("relative amplitude difference at", LAMBDAS, "m:", rel)
    assert np.all(np.diff(rel) < 0)
    ratios = rel[:-1] / rel[1:]  # per doubling of the wavelength
    assert np.all((ratios > 1.6) & (ratios < 2.6)), ratios
    assert rel[-1] < 0.03


def test_rough_roads_dissipate_less_when_enveloped(quarter):
    _, pt, env = quarter
    hyst = (np.asarray(env.metrics.vertical_hysteresis_power)[ISO]
            / np.asarray(pt.metrics.vertical_hysteresis_power)[ISO])
    comp = (np.asarray(env.metrics.compaction_power)[ISO]
            / np.asarray(pt.metrics.compaction_power)[ISO])
    print("ISO C, enveloped / point: vertical hysteresis", hyst, "compaction", comp)
    assert np.all(hyst < 0.85)
    assert np.all(comp < 1.0)


# --- the look-ahead: the controller's and the contact's ---------------------------------------

def _probe(j, n):
    """u = -(z_r[k+j] - z_r[k]): the law that shows its window's sample j."""
    return jaxsus.Preview(K=np.zeros(4), K_preview=np.eye(n)[j - 1], dt=DT)


def test_a_previewing_controller_reads_its_own_window():
    """The step serves the longer of the two look-aheads; the controller reads its own
    (3 samples here, the contact 15), the contact its own (`_wheel_roads`, tested above)."""
    terrain = _terrain(True)
    n_a = terrain.road_ahead
    for n in (3, 20):
        m = jaxsus.Model(terrain=terrain, controller=_probe(n, n))
        assert lookahead_steps(m) == max(n, n_a)
        off = jaxsus.Model(terrain=_terrain(False), controller=_probe(n, n))
        assert lookahead_steps(off) == n  # the point road: the controller's look-ahead only
    car = jaxsus.HalfCar()
    assert lookahead_steps(jaxsus.Model(vehicle=car, terrain=terrain)) == car.delay_steps + n_a
    n = 3
    model = jaxsus.Model(terrain=terrain, controller=_probe(n, n))
    # 150 samples of a batch of the quarter car's shape: its generator program
    road = np.asarray(jaxsus.generate_roads(5, jaxsus.iso_road("C", V), 2, N_Q, DT))[0, :150]
    res = jaxsus.simulate(model, road, trajectory=True)
    k = np.arange(road.size)
    want = -(road[np.minimum(k + n, road.size - 1)] - road)
    np.testing.assert_allclose(np.asarray(res.trajectory.u), want, rtol=1e-15, atol=1e-18)


# --- the switch: validation, the command line --------------------------------------------------

def test_bad_switches_are_refused():
    with pytest.raises(jaxsus.JaxsusError, match="enveloping=True needs memory=True"):
        jaxsus.RutTerrain(memory=False, enveloping=True)
    with pytest.raises(jaxsus.JaxsusError, match="rut_terrain.enveloping must be True or False"):
        jaxsus.RutTerrain(enveloping="yes")
    from jaxsus.frf import check_rut_frf

    with pytest.raises(jaxsus.JaxsusError, match="point road"):
        check_rut_frf(jaxsus.Model(terrain=_terrain(True)))
    assert not jaxsus.RutTerrain().enveloping  # off by default


def test_cli_enveloping_is_simulate_on_the_enveloping_terrain(capsys, tmp_path, quarter):
    """The CLI on the ISO C roads of the shared batch: the library's enveloping run's
    metrics (a selection of them, as a full run's to rounding)."""
    roads, _, env = quarter
    path = tmp_path / "road.npy"
    np.save(path, roads[ISO])
    names = ("rms_body_acc", "vertical_hysteresis_power", "compaction_power")
    capsys.readouterr()
    code = main(["simulate", "--road", str(path), "--terrain", "rut", "--enveloping",
                 "--metrics", ",".join(names), "--json", "--no-progress"])
    out, err = capsys.readouterr()
    assert code == 0, err
    d = json.loads(out)
    for k in names:
        np.testing.assert_allclose(d[k], np.asarray(getattr(env.metrics, k))[ISO], rtol=1e-12,
                                   err_msg=k)
    for argv in (["simulate", "--road", path, "--enveloping"],
                 ["montecarlo", "--terrain", "soft", "--enveloping"],
                 ["compare", "--enveloping"]):
        assert_usage_error(capsys, argv, tmp_path, "--enveloping only applies to --terrain rut")
