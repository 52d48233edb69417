"""The rut soil's viscous term (`RutSoil(damping=R)`, docs/rut-soil.md): off by default and
then the undamped program bit for bit; with R > 0 the sinkage is a state whose relaxation
has the closed-form time constant R b l / (k_t + k_soil); small R approaches the undamped
model; the derivative in R against a central difference; `--soil-damping` on the command
line against `simulate`.

Small: 2 roads x 0.3 s (an 8 Hz sine and an ISO class C road), every metric, so the undamped
and the damped programs compile once each (R is an array leaf: changing it compiles
nothing) and serve the flat-ground and command-line checks too; they are
test_rut_float32.py's float64 quarter-car runs (same shapes). The half car, its convoy and
the convoy of one share one metric selection (`CONVOY_METRICS`).
"""

import json
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from cli_check import assert_usage_error
from scipy.special import beta as beta_fn

import jaxsus
from jaxsus.cli import main

N_STEPS = 300  # 0.3 s at 1 ms
R_DEMO = 3e4  # Pa s/m, the SCM demos' damping_R
B_W, D_W, K_T = 0.30, 0.90, 230e3  # default tire: width, diameter (m), stiffness (N/m)
N, K_C, K_PHI, K_0 = 0.7, 5.27e3, 1515.04e3, 4e8  # default soil (SI), unloading stiffness
# the half car, its convoy and the convoy of one: one selection, so the flat-ground half car
# is the rough-road half car's program
CONVOY_METRICS = ("rms_body_acc", "rms_tire_defl", "mean_sink", "rms_dyn_sink",
                  "vertical_hysteresis_power")


@pytest.fixture(scope="module")
def roads():
    t = np.arange(N_STEPS) * 1e-3
    sine = 2e-3 * np.sin(2 * np.pi * 8.0 * t)
    rough = np.asarray(jaxsus.generate_roads(2, jaxsus.iso_road("C", 20.0), 1, N_STEPS, 1e-3,
                                             dtype=np.float64))[0]
    return np.stack([sine, rough])


@pytest.fixture(scope="module")
def damped_model():
    return jaxsus.Model(terrain=jaxsus.RutTerrain(jaxsus.RutSoil(damping=R_DEMO)))


# `init_state` as one compiled program per model (called eagerly, each of its solves' loops
# is a program of its own)
_init_state = eqx.filter_jit(jaxsus.init_state)


def _with_R(model, R):
    return eqx.tree_at(lambda m: m.terrain.rut.damping, model, jnp.asarray(R, jnp.float64))


def _metrics(model, roads):
    return jaxsus.simulate(model, roads, devices=None).metrics.as_dict()


@pytest.fixture(scope="module")
def undamped(roads):
    return _metrics(jaxsus.Model(terrain=jaxsus.RutTerrain()), roads)


# -- 1. off by default -----------------------------------------------------------------------
def test_zero_damping_is_the_undamped_program(roads, undamped):
    """R = 0 (given or not) runs the undamped program: the static flag is off and every
    metric is bit for bit a run constructed without the field."""
    terrain = jaxsus.RutTerrain(jaxsus.RutSoil(damping=0.0))
    assert not terrain.damped and not jaxsus.RutTerrain().damped
    assert jaxsus.RutTerrain(jaxsus.RutSoil(damping=1.0)).damped
    got = _metrics(jaxsus.Model(terrain=terrain), roads)
    for k, v in undamped.items():
        np.testing.assert_array_equal(np.asarray(got[k]), np.asarray(v), err_msg=k)


@pytest.mark.parametrize("kwargs,match", [
    (dict(damping=-1.0), "rut_soil.damping must be in [0, inf) Pa s/m"),
    (dict(damping=math.nan), "rut_soil.damping"),
])
def test_bad_damping_is_refused(kwargs, match):
    with pytest.raises(jaxsus.JaxsusError, match=match.replace("[", r"\[").replace(")", r"\)")):
        jaxsus.RutSoil(**kwargs)


def test_damping_needs_the_memory_and_the_point_road():
    with pytest.raises(jaxsus.JaxsusError, match="rut_soil.damping > 0 needs rut_terrain.mem"):
        jaxsus.RutTerrain(jaxsus.RutSoil(damping=R_DEMO), memory=False)
    with pytest.raises(jaxsus.JaxsusError, match="rut_soil.damping > 0 needs rut_terrain.env"):
        jaxsus.RutTerrain(jaxsus.RutSoil(damping=R_DEMO), enveloping=True)


# -- 2. the relaxation's time constant ----------------------------------------------------------
def _k_w():
    return 2 * (3 - N) / (3 * beta_fn(N + 1, 0.5)) * (K_C / B_W + K_PHI)


def test_relaxation_time_constant_is_the_closed_form(damped_model):
    """A wheel held at a compression 10 um above the static one over its steady window (held):
    the sinkage (the contact's rate, RK4 at tau / 200) relaxes exponentially to the undamped
    contact's with tau = R b l / (k_t + k_soil), l = sqrt(D z1) + x_r (front reach plus the
    rear arc's, x_r = sqrt(D p1 / k_0)) and k_soil the upward slope of W_soil (a finite
    difference); `RutContact.time_constant` gives the same."""
    model = damped_model
    veh, terrain, contact = model.vehicle, model.terrain, model.contact_strategy
    rut, tire = terrain.rut, veh.tire
    state = _init_state(model, jnp.zeros(()))
    carry = state.contact
    z1 = float(carry.z_end)
    q_s = veh.static_tire_deflection + carry.z_end
    _, _, stage, _ = contact.start(veh, terrain, q_s, carry)
    stage = contact.substep_start(veh, terrain, stage)
    rest_rate = contact.stage_solve(veh, terrain, q_s, stage, carry.z_end, None)[1]
    assert abs(float(rest_rate)) < 1e-9  # at rest

    length = math.sqrt(D_W * z1) + math.sqrt(D_W * _k_w() * z1 ** N / K_0)
    np.testing.assert_allclose(float(rut.loaded_length(z1, carry.zeta, tire)), length,
                               rtol=1e-9)
    W = jax.jit(lambda z: rut.window_force(z, carry.zeta, tire)[0])
    e = 1e-7
    k_soil = float(W(z1 + 2 * e) - W(z1 + e)) / e
    tau = R_DEMO * B_W * length / (K_T + k_soil)
    np.testing.assert_allclose(float(contact.time_constant(veh, terrain)), tau, rtol=1e-2)

    delta = 1e-5
    q = q_s + delta
    rate = lambda z: contact.stage_solve(veh, terrain, q, stage, z, None)[1]  # noqa: E731
    z_inf = float(rut.contact(q, carry.zeta, tire)[1])
    h = tau / 200.0

    def rk4(z, _):
        k1 = rate(z)
        k2 = rate(z + 0.5 * h * k1)
        k3 = rate(z + 0.5 * h * k2)
        k4 = rate(z + h * k3)
        z = z + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        return z, z
    zs = jax.jit(lambda z: jax.lax.scan(rk4, z, None, length=600)[1])(carry.z_end)  # 3 tau
    t = h * np.arange(1, 601)
    slope = np.polyfit(t, np.log(z_inf - np.asarray(zs)), 1)[0]
    print(f"tau closed form {tau * 1e3:.4f} ms, fitted {-1e3 / slope:.4f} ms, "
          f"k_soil {k_soil:.4g} N/m, l {length * 1e3:.2f} mm")
    np.testing.assert_allclose(-1.0 / slope, tau, rtol=2e-2)
    # The front arc's slope alone (eq. 18's g'(z1)) and its reach: the simpler estimate,
    # about 4 ms at the demos' R; the rear arc's elastic line stiffens the soil ~10x.
    C = (3 - N) * (K_C / B_W + K_PHI) * B_W * math.sqrt(D_W) / 3
    g_slope = (N + 0.5) * C * z1 ** (N - 0.5)
    tau_front = R_DEMO * B_W * math.sqrt(D_W * z1) / (K_T + g_slope)
    print(f"front-arc-only estimate {tau_front * 1e3:.3f} ms")
    assert 3e-3 < tau_front < 5e-3 and 5e-4 < tau < 1e-3


def test_a_damped_wheel_on_flat_ground_stays_at_rest(damped_model, roads):
    """The static state is the damped model's rest point (dz/dt = 0 there): on flat ground
    the damped run's sinkage stays at the undamped static one."""
    flat = np.zeros_like(roads)
    m = _metrics(damped_model, flat)
    z1 = float(_init_state(damped_model, jnp.zeros(())).contact.z_end)
    np.testing.assert_allclose(m["mean_sink"], z1, rtol=1e-12)
    assert np.all(np.asarray(m["rms_dyn_sink"]) < 1e-12)


def test_a_damped_half_car_on_flat_ground_stays_at_rest():
    """The half car's rest point is the steady state the library starts from (each wheel
    on its steady window, the rear in the front's rut: `init_state`, solved without time
    stepping): with damping on flat ground both wheels' sinkage stays there."""
    model = jaxsus.Model(vehicle=jaxsus.HalfCar(),
                         terrain=jaxsus.RutTerrain(jaxsus.RutSoil(damping=R_DEMO)))
    # the convoy test's roads' shape and metrics: its half car's program
    flat = np.zeros((2, model.vehicle.delay_steps + N_STEPS))
    m = jaxsus.simulate(model, flat, metrics=CONVOY_METRICS, devices=None).metrics
    z_static = np.asarray(_init_state(model, jnp.zeros(2)).contact.z_end)
    assert z_static[1] > 1.2 * z_static[0]  # the rear sinks deeper, in the front's rut
    np.testing.assert_allclose(np.asarray(m.mean_sink), [z_static] * 2, rtol=1e-12)
    assert np.all(np.asarray(m.rms_dyn_sink) < 1e-12)


# -- 3. small R, and the derivative in R -------------------------------------------------------
def test_small_damping_approaches_the_undamped_model(damped_model, roads, undamped):
    """On the sine road halving R halves the viscous term's effect on the sinkage's
    fluctuation and on the vertical hysteresis (a linear effect, within 25 %); the mean
    sinkage and the compaction resistance move by under 0.1 %. R stays where the explicit
    stages are accurate (h / tau <= 0.7 at 1.5e4 Pa s/m on the default grid). Not asserted:
    the body acceleration, whose change comes from smoothing the held road's steps at every
    period start and saturates once tau nears the sub-step (printed, with the rough road)."""
    rel = {}
    for R in (1.5e4, 3e4):
        m = _metrics(_with_R(damped_model, R), roads)
        rel[R] = {k: (np.asarray(m[k]) - np.asarray(undamped[k])) / np.asarray(undamped[k])
                  for k in ("rms_body_acc", "rms_tire_defl", "mean_sink", "rms_dyn_sink",
                            "compaction_resistance", "vertical_hysteresis_power")}
        print(R, {k: np.round(100 * v, 3).tolist() for k, v in rel[R].items()}, "%")
    for k in ("rms_dyn_sink", "vertical_hysteresis_power"):
        ratio = rel[3e4][k][0] / rel[1.5e4][k][0]
        assert 1.6 < ratio < 2.5, (k, ratio)
    for k in ("mean_sink", "compaction_resistance"):
        assert abs(rel[1.5e4][k][0]) < 1e-3 and abs(rel[3e4][k][0]) < 1e-3, k


def test_the_derivative_in_R_is_the_finite_difference(damped_model, roads):
    """On the roads' first 0.2 s, the size its tolerance was set for (over 0.3 s the
    difference departs from the tangent by 1.1e-3)."""
    names = ("rms_tire_defl", "rms_body_acc")
    roads = roads[:, :200]

    def f(R):
        m = jaxsus.simulate(_with_R(damped_model, R), roads, metrics=names,
                            devices=None).metrics
        return tuple(getattr(m, k) for k in names)

    R = jnp.asarray(2e4)
    _, tangent = jax.jvp(f, (R,), (jnp.ones(()),))
    h = 1e-3 * float(R)
    plus, minus = f(R + h), f(R - h)
    for k, t, a, b in zip(names, tangent, plus, minus, strict=True):
        fd = (np.asarray(a) - np.asarray(b)) / (2 * h)
        np.testing.assert_allclose(t, fd, rtol=1e-3, err_msg=k)
        assert np.all(np.abs(fd) > 0)


# -- 4. the command line ------------------------------------------------------------------------
def test_montecarlo_soil_damping_is_simulate_on_the_damped_terrain(capsys, tmp_path):
    code = main(["montecarlo", "--classes", "C", "--speeds", "20", "--terrain", "rut",
                 "--controllers", "passive", "--n-roads", "2", "--duration", "0.3",
                 "--seed", "3", "--soil-damping", str(R_DEMO), "--json", "--no-progress",
                 "--out", str(tmp_path)])
    out, err = capsys.readouterr()
    assert code == 0, err
    d = json.loads(out)
    (row,) = d["rows"]
    assert d["config"]["rut"]["soil_damping_pa_s_per_m"] == R_DEMO
    model = jaxsus.Model(terrain=jaxsus.RutTerrain(jaxsus.RutSoil(damping=R_DEMO)))
    roads = np.asarray(jaxsus.generate_roads(3, jaxsus.iso_road("C", 20.0), 2, N_STEPS, 1e-3,
                                             dtype=np.float64))
    m = _metrics(model, roads)
    for k, v in row["mean"].items():
        assert v == pytest.approx(np.mean(m[k]), rel=1e-10, abs=1e-300), k


@pytest.mark.parametrize("argv,match", [
    ("montecarlo --terrain soft --soil-damping 3e4",
     "--soil-damping only applies to --terrain rut"),
    ("compare --soil-damping 3e4", "--soil-damping only applies to --terrain rut"),
    ("montecarlo --terrain rut --soil-damping=-1", "--soil-damping must be >= 0"),
    ("montecarlo --terrain rut --soil-damping 3e4 --enveloping",
     "rut_soil.damping > 0 needs rut_terrain.enveloping=False"),
])
def test_soil_damping_is_refused_with_the_option_named(capsys, tmp_path, monkeypatch, argv,
                                                       match):
    monkeypatch.chdir(tmp_path)
    extra = [] if argv.startswith("compare") else ["--no-progress"]
    assert_usage_error(capsys, argv.split() + extra, tmp_path, match)


def test_a_damped_convoy_is_the_damped_decoupled_half_car():
    """Two quarter cars in convoy a wheelbase apart on the damped rut soil are the damped
    half car of dynamic index 1 (its corners decouple: the lead the front corner, the
    follower the rear one in the front's rut): the viscous sinkage state is carried per
    vehicle through the convoy as it is per corner through the half car; and a convoy of
    one is the damped vehicle alone."""
    car = jaxsus.HalfCar()
    car = jaxsus.HalfCar(I_y=float(car.M * car.l_f_eff * car.l_r_eff))
    n_l = car.delay_steps
    roads = np.asarray(jaxsus.generate_roads(4, jaxsus.iso_road("C", 20.0), 2, N_STEPS + n_l,
                                             1e-3, dtype=np.float64))
    terrain = jaxsus.RutTerrain(jaxsus.RutSoil(damping=R_DEMO))
    names = CONVOY_METRICS
    half = jaxsus.simulate(jaxsus.Model(vehicle=car, terrain=terrain), roads, metrics=names,
                           devices=None).metrics
    cv = jaxsus.Convoy(jaxsus.Vehicle(), n=2, gap=car.wheelbase_eff)
    convoy = jaxsus.simulate(jaxsus.Model(vehicle=cv, terrain=terrain), roads, metrics=names,
                             devices=None).metrics
    for k in names:
        np.testing.assert_allclose(getattr(convoy, k), getattr(half, k), rtol=1e-9, err_msg=k)
    one = jaxsus.simulate(jaxsus.Model(vehicle=jaxsus.Convoy(jaxsus.Vehicle(), n=1),
                                       terrain=terrain), roads[:, :N_STEPS], metrics=names,
                          devices=None).metrics
    alone = _metrics(jaxsus.Model(terrain=terrain), roads[:, :N_STEPS])  # the damped program
    for k in names:
        np.testing.assert_allclose(np.asarray(getattr(one, k))[:, 0], alone[k],
                                   rtol=1e-12, err_msg=k)
