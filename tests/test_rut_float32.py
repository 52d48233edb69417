"""The rut soil in float32 against float64 on the same inputs (docs/rut-soil.md).

`simulate` runs in the roads' dtype (the model cast to it). Here the column law's
primitives, the window force, and every metric of the quarter car and the half car on the
rut soil (`metric_names_for`) are computed in float32 and compared with float64 on the
same float32-representable inputs: float64 is the reference, its own rounding 2^29 times
smaller.

Bounds, measured then asserted with a margin (docs/rut-drafts/rut-f32.md):

- the column law, relative to the column's scale (p_max, zeta, k_w zeta^(n+1)/(n+1)):
  measured <= 1.2e-6 (pressure and the unloading line), 1.0e-7 (rebound depth), 1.8e-6
  (plastic work); asserted 1e-5 (1e-6 for the rebound depth);
- the metrics, relative: measured <= 3.2e-6 on 4 roads x 1 s (ISO C, 20 m/s), asserted
  2e-5 (the bound of the memoryless model's float32 test, tests/test_dynamics.py), except
  the ISO 2631 comfort metrics (Wk's 0.4 Hz high pass amplifies rounding, as without
  memory: measured <= 7.6e-5, asserted that test's 3e-4). The vertical hysteresis power, a
  small sum of large terms of both signs (W - W_s) dz, agrees to 1.8e-6 and needs no wider
  bound. The compaction resistance and power divide the plastic work by the track rolled,
  v dt per period: a float32 running sum of the cells' lengths (a constant added once per
  period) drifted by 1.3e-5 in 1000 periods; now measured 1.5e-6.

Before the contact solve's Newton stop was capped (`jaxsus.rut_soil._NEWTON_RTOL_MAX`)
the same runs disagreed by up to 3.7e-4 (the tire deflection): float32's sqrt(rtol) of
2.8e-3 stopped the solve far from its root where a column's kink breaks quadratic
convergence. The 2e-5 bound would fail then.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsus
from jaxsus._simulate import cast_model

N_STEPS = 300  # 0.3 s at 1 ms
B_W = 0.30  # the default tire's width, m
N = 0.7  # the default soil's exponent
COMFORT = ("wk_rms_body_acc", "vdv_body_acc")


def _rtol(name):
    return 3e-4 if name in COMFORT else 2e-5


@pytest.fixture(scope="module")
def roads():
    """2 ISO C roads at 20 m/s, long enough for the half car's wheelbase delay too."""
    n = jaxsus.HalfCar().delay_steps + N_STEPS
    return np.asarray(jaxsus.generate_roads(11, jaxsus.iso_road("C", 20.0), 2, n, 1e-3,
                                            dtype=np.float64))


@pytest.fixture(scope="module")
def soils():
    """The default rut soil (k_0 = 4e8 Pa/m) in float64 and cast to float32."""
    rut64 = jaxsus.RutSoil(k_0=4e8)
    rut32 = cast_model(jaxsus.Model(terrain=jaxsus.RutTerrain(rut64)), jnp.float32).terrain.rut
    assert all(x.dtype == jnp.float32 for x in jax.tree.leaves(rut32))
    return rut64, rut32


def _compare(vehicle, roads, rut=None):
    terrain = jaxsus.RutTerrain(jaxsus.RutSoil() if rut is None else rut, speed=20.0, dt=1e-3)
    model = jaxsus.Model(vehicle=vehicle, terrain=terrain)
    names = jaxsus.metric_names_for(vehicle, terrain)
    # unsharded: one program per dtype, as small as it gets (results do not depend on it)
    m64 = jaxsus.simulate(model, roads, metrics=names, devices=None).metrics
    m32 = jaxsus.simulate(model, roads.astype(np.float32), metrics=names, devices=None).metrics
    for k in names:
        a, b = np.asarray(getattr(m64, k)), np.asarray(getattr(m32, k))
        assert a.dtype == np.float64 and b.dtype == np.float32, k
        np.testing.assert_allclose(b, a, rtol=_rtol(k), atol=0, err_msg=k)
    # the soil did work: the rut metrics are not trivially equal
    assert np.all(np.asarray(m64.vertical_hysteresis_power) > 10.0)
    assert np.all(np.asarray(m64.compaction_resistance) > 300.0)


def test_the_quarter_car_on_rut_soil_in_float32(roads):
    _compare(jaxsus.QuarterCar(), roads[:, :N_STEPS])


def test_the_half_car_on_rut_soil_in_float32(roads):
    _compare(jaxsus.HalfCar(), roads)


def test_the_viscous_rut_soil_in_float32(roads):
    """The damped soil (the sinkage a state integrated with the vehicle's, SCM's R = 3e4
    Pa s/m) holds the same bounds: its rate divides the force balance's residual by R b l."""
    _compare(jaxsus.QuarterCar(), roads[:, :N_STEPS], jaxsus.RutSoil(damping=3e4))


@jax.jit
def _column(rut, Z, d, zeta, zi, zo):
    """The column law's primitives at once (one compiled program per dtype)."""
    b = jnp.asarray(B_W, Z.dtype)
    return (rut.pressure(d, Z, b), rut.rebound_depth(zeta, b), rut.plastic_work(zi, zo, b),
            rut.unloading_stiffness(zeta, b))


def test_the_column_law_in_float32(soils):
    """Pressure (virgin curve and unloading line), unloading stiffness, rebound depth and
    plastic work at past maxima 0.1-50 mm and penetrations across the line's elastic band
    (zeta - 3 delta_e to zeta + 1.5 delta_e, delta_e = p_max / k_u the elastic rebound)."""
    rut64, rut32 = soils
    k_w = float(rut64.column_modulus(B_W))
    zeta = np.geomspace(1e-4, 0.05, 60).astype(np.float32)
    delta_e = k_w * zeta.astype(np.float64) ** N / 4e8
    Z = np.repeat(zeta[:, None], 91, axis=1)
    d = (Z + np.linspace(-3.0, 1.5, 91)[None, :] * delta_e[:, None]).astype(np.float32)
    zi = np.concatenate([np.zeros(20), zeta[::3]]).astype(np.float32)
    zo = (zi + np.geomspace(1e-6, 2e-2, zi.size)).astype(np.float32)
    args = (Z, d, zeta, zi, zo)
    out32 = [np.asarray(v) for v in _column(rut32, *args)]
    out64 = [np.asarray(v) for v in _column(rut64, *(a.astype(np.float64) for a in args))]
    assert all(v.dtype == np.float32 for v in out32)
    (p32, s32, e32, k32), (p64, s64, e64, k64) = out32, out64

    Z64, d64 = Z.astype(np.float64), d.astype(np.float64)
    p_max = k_w * Z64 ** N
    err = np.abs(p32 - p64) / p_max
    line = (p64 > 0) & (p64 < k_w * d64 ** N)  # on the unloading line
    assert line.sum() > 1000 and (~line).sum() > 1000
    assert np.max(err[line]) < 1e-5  # measured 1.1e-6
    assert np.max(err[~line]) < 1e-5  # measured 1.2e-6 (virgin curve, and 0)
    np.testing.assert_allclose(k32, k64, rtol=1e-6, atol=0)  # k_0: exact
    np.testing.assert_allclose(s32, s64, rtol=1e-6, atol=0)  # measured 1.0e-7
    scale = k_w * zo.astype(np.float64) ** (N + 1) / (N + 1)
    assert np.max(np.abs(e32 - e64) / scale) < 1e-5  # measured 1.5e-6 (1.8e-6 of e)


def test_the_window_force_in_float32(soils):
    """W_soil and its slope over windows of a past pass at z1 (the rut of a wheel at z1,
    roughened by 1 %), the wheel from inside its rut (part of the window on the unloading
    line, the rear arc's lines) to past z1 (the front on the virgin curve): float32 against
    float64, relative to W_soil and its slope at z1."""
    rut64, rut32 = soils
    tire = jaxsus.Vehicle().tire
    tire32 = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), tire)
    force = jax.jit(jax.vmap(lambda rut, z, zeta, t: rut.window_force(z, zeta, t),
                             in_axes=(None, 0, None, None)))
    rng = np.random.default_rng(3)
    x = rut64.offsets()
    for z1 in (0.01, 0.02, 0.03, 0.04):
        zeta = np.maximum(z1 - x * x / tire.diameter, 0.0) * (1 + 0.01 * rng.random(x.size))
        zeta = zeta.astype(np.float32)
        z = (np.append(np.linspace(0.97, 1.3, 12), 1.0) * z1).astype(np.float32)
        W32, dW32 = force(rut32, z, zeta, tire32)
        W64, dW64 = force(rut64, z.astype(np.float64), zeta.astype(np.float64), tire)
        W1, dW1 = float(W64[-1]), float(dW64[-1])  # at z1
        assert W32.dtype == jnp.float32
        assert np.any(np.asarray(W64) < 0.5 * W1)  # the wheel was inside its rut too
        assert np.max(np.abs(np.asarray(W32) - np.asarray(W64))) < 2e-5 * W1  # 2.8e-6
        assert np.max(np.abs(np.asarray(dW32) - np.asarray(dW64))) < 1e-5 * dW1  # 7.5e-7
