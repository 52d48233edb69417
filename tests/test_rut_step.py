"""The rut soil as the simulator's terrain (docs/rut-soil.md, "Time stepping"): a quarter car
and a half car on `RutTerrain` through `simulate`, against the memoryless model, the closed
forms of the steady first pass (solved here independently with scipy's brentq), the steady
second pass, finite differences and a halved cell size.

Small and fast: every quarter-car run is 2 roads x 0.3 s, with one metric selection, so the
few compiled programs (rut soil at 5 mm, memory off, memoryless, the forward-mode
derivative, rut soil at 2.5 mm, the half car) each compile once and serve several tests;
the unloading stiffness is an array leaf, so changing it compiles nothing.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.special import beta as beta_fn

import jaxsus

N_STEPS = 300  # 0.3 s at 1 ms
METRICS = ("rms_body_acc", "rms_susp_defl", "rms_tire_defl", "mean_sink", "rms_dyn_sink",
           "damper_power", "rut_depth", "compaction_resistance", "compaction_power",
           "vertical_hysteresis_power")
W_S = (420.0 + 55.0) * 9.81  # static wheel load, N
B_W, D_W = 0.30, 0.90  # tire width, diameter, m
N, K_C, K_PHI = 0.7, 5.27e3, 1515.04e3  # sandy loam 15 % (Wong), SI
K_0 = 4e8
FLAT = np.zeros((2, N_STEPS))


def _run(model, roads, metrics=METRICS):
    return jaxsus.simulate(model, roads, metrics=metrics, devices=None).metrics


N_L = jaxsus.HalfCar().delay_steps  # the default half car's wheelbase delay, periods


@pytest.fixture(scope="module")
def long_roads():
    """2 ISO C roads at 20 m/s, long enough for the half car's 0.3 s (one generator
    program: a road's first samples do not depend on its length)."""
    return np.asarray(jaxsus.generate_roads(7, jaxsus.iso_road("C", 20.0), 2, N_L + N_STEPS,
                                            1e-3, dtype=np.float64))


@pytest.fixture(scope="module")
def roads(long_roads):
    return long_roads[:, :N_STEPS]


@pytest.fixture(scope="module")
def rut_model():
    return jaxsus.Model(terrain=jaxsus.RutTerrain())


@pytest.fixture(scope="module")
def rut_metrics(rut_model, roads):
    return _run(rut_model, roads)


def _with_k0(model, k_0):
    return eqx.tree_at(lambda m: m.terrain.rut.k_0, model, jnp.asarray(k_0, jnp.float64))


# -- closed forms of the steady first pass (docs/rut-soil.md) -----------------------------
def _k_w():
    return 2 * (3 - N) / (3 * beta_fn(N + 1, 0.5)) * (K_C / B_W + K_PHI)


def _g(z):  # eq. 18's load at sinkage z
    return B_W * (3 - N) * (K_C / B_W + K_PHI) * math.sqrt(D_W) * z ** (N + 0.5) / 3


def _rear_share(z, k_0):
    delta_e = _k_w() * z ** N / max(k_0, _k_w() * z ** (N - 1))
    return 4 / (3 * beta_fn(N + 1, 0.5)) * math.sqrt(delta_e / z)


def _z1(k_0):
    return brentq(lambda z: _g(z) * (1 + _rear_share(z, k_0)) - W_S, 1e-4, 0.1, xtol=1e-15,
                  rtol=1e-15)


def _eq18(W):
    return (3 * W / (B_W * (3 - N) * (K_C / B_W + K_PHI) * math.sqrt(D_W))) ** (2 / (2 * N + 1))


def test_the_terrain_sets_the_grid_from_speed_and_dt():
    t = jaxsus.RutTerrain()
    assert (t.n_sub, t.cell_size, t.rut.n_cells) == (4, 0.005, 81)
    slow = jaxsus.RutTerrain(speed=12.0)  # 12 mm per period: 3 cells of 4 mm
    assert slow.n_sub == 3 and slow.cell_size == pytest.approx(0.004)
    assert jaxsus.RutTerrain(speed=5.0).n_sub == 1
    with pytest.raises(jaxsus.JaxsusError, match=r"RutTerrain\(dt=...\) must equal Model"):
        jaxsus.Model(terrain=jaxsus.RutTerrain(), dt=2e-3)
    for kwargs, match in [({"speed": 0.0}, "rut_terrain.speed must be"),
                          ({"speed": -1.0}, "rut_terrain.speed must be"),
                          ({"n_sub": 0}, "rut_terrain.n_sub must be an integer >= 1"),
                          ({"n_sub": 1.5}, "rut_terrain.n_sub must be an integer >= 1")]:
        with pytest.raises(jaxsus.JaxsusError, match=match):
            jaxsus.RutTerrain(**kwargs)
    with pytest.raises(jaxsus.JaxsusError, match="rut_soil.k_0 must be"):
        jaxsus.RutSoil(k_0=0.0)
    with pytest.raises(jaxsus.JaxsusError, match="rut_soil.A_u must be"):
        jaxsus.RutSoil(A_u=-1.0)
    with pytest.raises(jaxsus.JaxsusError, match="substeps must be 1 on a RutTerrain"):
        jaxsus.Model(terrain=jaxsus.RutTerrain(), substeps=2)
    with pytest.raises(jaxsus.JaxsusError, match="not available on a RutTerrain"):
        jaxsus.Model(terrain=jaxsus.RutTerrain(), contact="unit_delay")
    with pytest.raises(jaxsus.JaxsusError, match="must be the rut terrain's"):
        jaxsus.Model(vehicle=jaxsus.HalfCar(speed=15.0), terrain=jaxsus.RutTerrain())
    with pytest.raises(jaxsus.JaxsusError, match="rut windows of the two wheels overlap"):
        jaxsus.Model(vehicle=jaxsus.HalfCar(L=0.35), terrain=jaxsus.RutTerrain())
    m = jaxsus.Model(terrain=jaxsus.RutTerrain())
    assert m.contact_strategy == jaxsus.RutContact()
    assert set(jaxsus.RUT_METRICS) <= set(jaxsus.metric_names_for(m.vehicle, m.terrain))
    assert jaxsus.metric_names_for(m.vehicle) == jaxsus.METRIC_NAMES  # memoryless: unchanged


def test_steady_rolling_is_the_closed_form_first_pass(rut_model):
    """Flat ground: the car starts in steady rolling and stays there; sinkage, rut depth and
    compaction resistance are the closed forms; k_0 -> infinity gives eq. 18's sinkage."""
    m = _run(rut_model, FLAT)
    z1 = _z1(K_0)
    p1 = _k_w() * z1 ** N
    k_u = max(K_0, p1 / z1)
    np.testing.assert_allclose(m.mean_sink, z1, rtol=1e-9)  # 26.240 mm
    assert abs(z1 - 26.240e-3) < 1e-6
    np.testing.assert_allclose(m.rut_depth, z1 - p1 / k_u, rtol=1e-9)
    R_c1 = B_W * (_k_w() * z1 ** (N + 1) / (N + 1) - p1 ** 2 / (2 * k_u))
    np.testing.assert_allclose(m.compaction_resistance, R_c1, rtol=1e-9)  # 576.3 N
    assert abs(R_c1 - 576.3) < 0.05
    np.testing.assert_allclose(m.compaction_power, 20.0 * R_c1, rtol=1e-9)
    assert np.all(m.rms_body_acc < 1e-8) and np.all(m.rms_dyn_sink < 1e-12)
    assert np.all(np.abs(m.vertical_hysteresis_power) < 1e-6)
    # Memory's limit, the same compiled program: z1 -> f(W_s) with an error ~ R ~ k_0^-1/2.
    for k_0 in (1e10, 1e14):
        z = np.asarray(_run(_with_k0(rut_model, k_0), FLAT).mean_sink)
        np.testing.assert_allclose(z, _z1(k_0), rtol=1e-9)
        err = abs(z[0] / _eq18(W_S) - 1)
        assert err < 1.2 * _rear_share(z[0], k_0)
    assert err < 1e-3


def test_memory_off_is_the_memoryless_model(roads, rut_metrics):
    """`RutTerrain(memory=False)` runs eq. 18 through the rut soil's sub-steps: it is the
    memoryless model with as many RK4 sub-steps, to rounding; its vertical hysteresis is
    near 0 (the rut soil's is not)."""
    off = _run(jaxsus.Model(terrain=jaxsus.RutTerrain(memory=False)), roads)
    memoryless = _run(jaxsus.Model(terrain=jaxsus.get_soil(), substeps=4), roads,
                      jaxsus.CORE_METRICS)
    for k in ("rms_body_acc", "rms_susp_defl", "rms_tire_defl"):
        np.testing.assert_allclose(getattr(off, k), getattr(memoryless, k), rtol=1e-12)
    hysteresis = np.asarray(rut_metrics.vertical_hysteresis_power)
    assert np.all(hysteresis > 20.0)  # tens of W (class C, 20 m/s)
    assert np.all(np.abs(off.vertical_hysteresis_power) < 0.2 * hysteresis)
    # memory changes the ride: a shallower mean sinkage than eq. 18, a stiffer tire load
    assert np.all(rut_metrics.mean_sink < off.mean_sink)
    assert np.all(rut_metrics.rms_tire_defl > memoryless.rms_tire_defl)


def test_the_derivative_in_k0_is_the_finite_difference(rut_model, roads):
    names = ("compaction_resistance", "mean_sink")

    def f(k_0):
        m = _run(_with_k0(rut_model, k_0), roads)
        return tuple(getattr(m, k) for k in names)

    k_0 = jnp.asarray(K_0)
    _, tangent = jax.jvp(f, (k_0,), (jnp.ones(()),))
    h = 1e-4 * K_0
    plus, minus = f(k_0 + h), f(k_0 - h)
    for k, t, a, b in zip(names, tangent, plus, minus, strict=True):
        fd = (np.asarray(a) - np.asarray(b)) / (2 * h)
        np.testing.assert_allclose(t, fd, rtol=1e-5, err_msg=k)
        assert np.all(np.abs(fd) > 0)


def test_halving_the_cell_changes_the_metrics_little(roads, rut_metrics):
    """Check 8 at a reduced size: 5 mm -> 2.5 mm cells (4 -> 8 sub-steps), 0.3 s of class C."""
    fine = _run(jaxsus.Model(terrain=jaxsus.RutTerrain(jaxsus.RutSoil(cell_size=2.5e-3))),
                roads)
    change = {k: np.max(np.abs(np.asarray(getattr(fine, k)) / getattr(rut_metrics, k) - 1))
              for k in METRICS}
    print({k: f"{100 * v:.2f} %" for k, v in change.items()})
    for k, v in change.items():
        assert v < (0.15 if k == "vertical_hysteresis_power" else 0.02), (k, v)


HALF_METRICS = METRICS + ("rms_acc_cg", "rms_acc_pitch")


def test_the_half_car_rolls_in_its_own_rut(rut_model, long_roads):
    """The rear wheel meets the front's rut through the cells between the axles. Flat ground:
    the start is a fixed point, the rear wheel in the steady second pass (the soil bin's);
    dynamic index 1 on a rough road: the front corner is the quarter car on its road."""
    plastic = lambda z: _k_w() * z ** (N + 1) / (N + 1) - (_k_w() * z ** N) ** 2 / (  # noqa: E731
        2 * max(K_0, _k_w() * z ** (N - 1)))
    car = jaxsus.HalfCar()
    # dynamic index 1: the corners' body motions decouple
    car = jaxsus.HalfCar(I_y=float(car.M * car.l_f_eff * car.l_r_eff))
    model = jaxsus.Model(vehicle=car, terrain=jaxsus.RutTerrain())
    flat = _run(model, np.zeros((2, N_L + N_STEPS)), HALF_METRICS)
    z1, z2 = _z1(K_0), float(flat.mean_sink[0, 1])
    np.testing.assert_allclose(flat.mean_sink, [[z1, z2]] * 2, rtol=1e-9)
    assert abs(z2 - 35.894e-3) < 1e-6  # the multi-pass table's second pass
    # the plastic work of the cells the rear takes from z1 to z2, in closed form
    R_c = [B_W * plastic(z1), B_W * (plastic(z2) - plastic(z1))]  # 576.3 N, 406.3 N
    np.testing.assert_allclose(flat.compaction_resistance, [R_c] * 2, rtol=1e-9)
    assert abs(R_c[1] - 406.3) < 0.05
    for k in ("rms_acc_cg", "rms_acc_pitch", "rms_body_acc", "rms_dyn_sink"):
        assert np.all(np.asarray(getattr(flat, k)) < 1e-8), k
    half = _run(model, long_roads, HALF_METRICS)
    front = _run(rut_model, long_roads[:, N_L:])  # the front wheel's road
    for k in METRICS:
        np.testing.assert_allclose(np.asarray(getattr(half, k))[:, 0], getattr(front, k),
                                   rtol=1e-9, err_msg=k)
    # the rear wheel, in the compacted rut: deeper, with less compaction work per metre
    assert np.all(half.mean_sink[:, 1] > half.mean_sink[:, 0] + 5e-3)
    assert np.all(half.compaction_resistance[:, 1] < 0.8 * half.compaction_resistance[:, 0])
