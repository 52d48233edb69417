"""The actuator of docs/model.md section 10 (bandwidth, force and power limits).

Against independent references: the closed-form step response of the lag and the
exact (matrix exponential) solution of the linear quarter car driven through it; the
numpy/scipy reference model's own actuator (tests/reference_model.py: RK4 with the lag
in closed form at the stage times, and solve_ivp with the lag as a fifth ODE state);
limits checked on the trajectories; gradients against central finite differences.
"""

import json
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_model as ref
import scipy.linalg

import jaxsus
from jaxsus._metrics import RANGE_METRICS
from jaxsus.cli import main

M_S, M_U, K_S, C_S, K_T = 420.0, 55.0, 40e3, 2.5e3, 230e3  # docs/model.md section 7


class StepCommand(jaxsus.AbstractMemorylessController):
    """A constant command u0 from k = 0: a lone step, since F_a(0) = 0."""

    u0: float

    def force(self, vehicle, x, memory):
        return self.u0 + 0.0 * x.z_s


def _iso_road(n_steps, seed=11):
    return jaxsus.generate_roads(seed, jaxsus.iso_road("C", 20.0), 1, n_steps, 1e-3)[0]


# ------------------------------------------------------------------------------------
# The ideal actuator is the default, and leaves every result as it was
# ------------------------------------------------------------------------------------
def test_default_model_has_the_ideal_actuator(soil):
    model = jaxsus.Model(terrain=soil, controller=jaxsus.VIC())
    assert model.actuator == jaxsus.Actuator() and model.actuator.is_ideal
    roads = jaxsus.generate_roads(3, jaxsus.iso_road("C", 20.0), 2, 300, 1e-3)
    a = jaxsus.simulate(model, roads, trajectory=True)
    b = jaxsus.simulate(jaxsus.Model(terrain=soil, controller=jaxsus.VIC(),
                                     actuator=jaxsus.Actuator(None, None, None)),
                        roads, trajectory=True)
    for k in jaxsus.METRIC_NAMES:
        np.testing.assert_array_equal(np.asarray(getattr(a.metrics, k)),
                                      np.asarray(getattr(b.metrics, k)), err_msg=k)
    np.testing.assert_array_equal(np.asarray(a.trajectory.F), np.asarray(a.trajectory.u))
    assert float(jnp.max(a.metrics.saturation_fraction)) == 0.0
    # rms_force is the RMS of the applied force at the period starts
    np.testing.assert_allclose(np.asarray(a.metrics.rms_force),
                               np.sqrt(np.mean(np.asarray(a.trajectory.F) ** 2, axis=-1)),
                               rtol=1e-13)


def test_limits_that_never_act_change_nothing(soil):
    # No lag, limits far beyond any command: the limited command is the command itself,
    # so every result, trajectory included, is bitwise the ideal actuator's. (With the
    # trajectory, `far` is the program of the unlagged limits test below: 2 x 300 too.)
    roads = jaxsus.generate_roads(4, jaxsus.iso_road("C", 20.0), 2, 300, 1e-3)
    ideal = jaxsus.simulate(jaxsus.Model(terrain=soil, controller=jaxsus.LQR.design()), roads,
                            trajectory=True)
    far = jaxsus.simulate(jaxsus.Model(terrain=soil, controller=jaxsus.LQR.design(),
                                       actuator=jaxsus.Actuator(force_limit=1e12,
                                                                power_limit=1e15)), roads,
                          trajectory=True)
    for k in jaxsus.METRIC_NAMES:
        np.testing.assert_array_equal(np.asarray(getattr(far.metrics, k)),
                                      np.asarray(getattr(ideal.metrics, k)), err_msg=k)
    for k in far.trajectory._fields:
        np.testing.assert_array_equal(np.asarray(getattr(far.trajectory, k)),
                                      np.asarray(getattr(ideal.trajectory, k)), err_msg=k)


# ------------------------------------------------------------------------------------
# The lag: exact for the held command, RK4 stages at their own times
# ------------------------------------------------------------------------------------
def _exact_step_response(u0, f_bw, t):
    """Linear quarter car on rigid ground (no lift-off), from rest, driven by
    F_a' = (u0 - F_a)/tau, F_a(0) = 0: the matrix exponential of the augmented system.
    Rows: z_s, v_s, z_u, v_u, F_a at the times t."""
    tau = 1.0 / (2.0 * math.pi * f_bw)
    A = np.zeros((6, 6))  # state z_s, v_s, z_u, v_u, F_a, and the constant u0
    A[0, 1] = A[2, 3] = 1.0
    A[1, :5] = [-K_S / M_S, -C_S / M_S, K_S / M_S, C_S / M_S, 1.0 / M_S]
    A[3, :5] = [K_S / M_U, C_S / M_U, -(K_S + K_T) / M_U, -C_S / M_U, -1.0 / M_U]
    A[4, 4], A[4, 5] = -1.0 / tau, 1.0 / tau
    x0 = np.array([0.0, 0.0, 0.0, 0.0, 0.0, u0])
    return np.stack([scipy.linalg.expm(A * ti) @ x0 for ti in t])[:, :5]


def test_lone_command_step_is_the_exact_exponential():
    u0, f_bw, n, dt = 800.0, 4.0, 400, 1e-3
    t = dt * np.arange(n)
    exact = _exact_step_response(u0, f_bw, t)
    errs = []
    for substeps in (1, 2, 4):
        model = jaxsus.Model(terrain=jaxsus.Rigid(), controller=StepCommand(u0), dt=dt,
                             substeps=substeps, actuator=jaxsus.Actuator(bandwidth_hz=f_bw))
        tr = jaxsus.simulate(model, jnp.zeros(n), trajectory=True).trajectory
        # The applied force at the period starts is the closed form u0 (1 - e^(-t/tau)),
        # whatever the integrator (measured 8e-13 N); the command is the step itself.
        np.testing.assert_allclose(np.asarray(tr.F), u0 * -np.expm1(-2 * math.pi * f_bw * t),
                                   rtol=0, atol=1e-12 * u0)
        np.testing.assert_array_equal(np.asarray(tr.u), u0)
        assert float(tr.F[0]) == 0.0  # F_a(0) = 0
        got = np.stack([np.asarray(tr.z_s), np.asarray(tr.v_s), np.asarray(tr.z_u),
                        np.asarray(tr.v_u)], axis=1)
        errs.append(np.max(np.abs(got - exact[:, :4]) / np.max(np.abs(exact[:, :4]), axis=0)))
    # The body and wheel follow the exact solution to RK4's truncation error, and fourth
    # order holds only if each stage sees F_a at its own time, counted from the period
    # start (a force held over the period would leave O(h)). Measured 2.4e-7, 1.5e-8,
    # 9.2e-10 (orders 4.02, 4.01).
    assert errs[0] < 1e-6, errs
    for coarse, fine in zip(errs, errs[1:]):
        assert np.log2(coarse / fine) == pytest.approx(4.0, abs=0.2), errs


# ------------------------------------------------------------------------------------
# Every limit at once against the independent reference
# ------------------------------------------------------------------------------------
ACTUATORS = {"lag+force+power": dict(bandwidth_hz=12.0, force_limit=400.0, power_limit=60.0),
             "force+power": dict(force_limit=300.0, power_limit=40.0),
             "lag": dict(bandwidth_hz=6.0)}


@pytest.mark.parametrize("act", list(ACTUATORS))
@pytest.mark.parametrize("name,terrain,substeps", [("lqr", "rigid", 1), ("vic", "soft", 1),
                                                   ("skyhook", "rigid", 3)])
def test_metrics_match_the_reference_actuator(vehicle, soil, act, name, terrain, substeps):
    road = np.asarray(_iso_road(600))
    ctrl = {"lqr": jaxsus.LQR.design(vehicle), "vic": jaxsus.VIC(),
            "skyhook": jaxsus.Skyhook(c_sky=ref.DEFAULT_SKYHOOK_C)}[name]
    model = jaxsus.Model(vehicle=vehicle, terrain=jaxsus.Rigid() if terrain == "rigid" else soil,
                         controller=ctrl, substeps=substeps,
                         actuator=jaxsus.Actuator(**ACTUATORS[act]))
    res = jaxsus.simulate(model, road, trajectory=True)
    want = ref.simulate_ref(road, 1e-3, name, terrain, substeps=substeps,
                            actuator=ACTUATORS[act], return_trajectory=True)
    ours = res.metrics.as_dict()
    if "force_limit" in ACTUATORS[act]:
        assert want["saturation_fraction"] > 0.1  # the limits do act here
    for k in jaxsus.METRIC_NAMES:  # the same scheme: round-off only (measured 1.5e-14)
        assert float(ours[k]) == pytest.approx(want[k], rel=5e-13, abs=1e-300), k
    tr = want["trajectory"]
    np.testing.assert_allclose(np.asarray(res.trajectory.F), tr["F"], rtol=0,
                               atol=1e-10 * np.max(np.abs(tr["F"])))
    np.testing.assert_allclose(np.asarray(res.trajectory.u), tr["u"], rtol=0,
                               atol=1e-10 * np.max(np.abs(tr["u"])))


def test_lag_agrees_with_the_lag_as_an_ode_state(vehicle):
    # solve_ivp integrates F_a' = (u_s - F_a)/tau with the suspension (no closed form):
    # the difference is RK4's truncation at dt = 1 ms (measured at most 2.4e-7, and the
    # same number of saturated periods), and no larger than the reference's own RK4 is
    # from it.
    act = ACTUATORS["lag+force+power"]
    road = np.asarray(_iso_road(300))
    model = jaxsus.Model(vehicle=vehicle, terrain=jaxsus.Rigid(),
                         controller=jaxsus.Skyhook(c_sky=ref.DEFAULT_SKYHOOK_C),
                         actuator=jaxsus.Actuator(**act))
    ours = jaxsus.simulate(model, road).metrics.as_dict()
    ivp = ref.simulate_ref(road, 1e-3, "skyhook", "rigid", actuator=act, method="solve_ivp")
    rk4 = ref.simulate_ref(road, 1e-3, "skyhook", "rigid", actuator=act)
    for k in jaxsus.METRIC_NAMES:
        if k == "saturation_fraction":  # a count: one period may flip between schemes
            assert abs(float(ours[k]) - ivp[k]) <= 2.0 / road.size
            continue
        err = abs(float(ours[k]) - ivp[k])
        assert err <= 3e-6 * ivp[k], (k, err / ivp[k])
        assert err <= 1.01 * abs(rk4[k] - ivp[k]) + 1e-11 * ivp[k], k


# ------------------------------------------------------------------------------------
# The limits hold at every period start; saturation_fraction counts the cut commands
# ------------------------------------------------------------------------------------
@pytest.mark.parametrize("bandwidth", [None, 8.0])
def test_limits_are_never_exceeded_at_a_period_start(soil, bandwidth):
    F_max, P_max, dt = 350.0, 45.0, 1e-3
    roads = jaxsus.generate_roads(9, jaxsus.iso_road("C", 20.0), 2, 300, dt)
    act = jaxsus.Actuator(bandwidth_hz=bandwidth, force_limit=F_max, power_limit=P_max)
    res = jaxsus.simulate(jaxsus.Model(terrain=soil, controller=jaxsus.LQR.design(),
                                       actuator=act), roads, trajectory=True)
    tr = jax.tree.map(np.asarray, res.trajectory)
    v = tr.v_s - tr.v_u
    # The limited command, written out from section 10: clip, then scale to P_max.
    u_s = np.clip(tr.u, -F_max, F_max)
    over = u_s * v > P_max
    u_s = np.where(over, np.sign(u_s) * P_max / np.where(over, np.abs(v), 1.0), u_s)
    assert np.all(np.abs(u_s) <= F_max) and np.all(u_s * v <= P_max * (1 + 1e-12))
    sat = (np.abs(tr.u) > F_max) | over
    np.testing.assert_allclose(np.asarray(res.metrics.saturation_fraction), sat.mean(axis=-1),
                               rtol=1e-14)
    assert np.all(sat.mean(axis=-1) > 0.2)  # both limits bite on these roads
    assert np.any(np.abs(tr.u) > 2 * F_max)
    # The applied force: within the force limit always (the lag averages commands that
    # are; round-off of the weights allowed), and exactly the limited command without a
    # lag, so then also within the power limit.
    assert np.all(np.abs(tr.F) <= F_max * (1 + 1e-14))
    if bandwidth is None:
        np.testing.assert_allclose(tr.F, u_s, rtol=1e-15, atol=0)
        assert np.all(tr.F * v <= P_max * (1 + 1e-12))
        assert np.all(np.asarray(res.metrics.mean_pos_power) <= P_max)
    else:  # F_a(t_{k+1}) follows the limited command of period k (the lag's solution).
        # The power limit acts on the command: the lagged force, meeting a new relative
        # velocity, can deliver more than P_max at a period start (22 % more measured here).
        e = np.exp(-2 * np.pi * bandwidth * dt)
        np.testing.assert_allclose(tr.F[:, 1:], u_s[:, :-1] + (tr.F[:, :-1] - u_s[:, :-1]) * e,
                                   rtol=0, atol=1e-11 * F_max)


# ------------------------------------------------------------------------------------
# Near-ideal actuator -> ideal at first order in dt
# ------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["skyhook", "vic"])
def test_near_ideal_actuator_approaches_the_ideal_at_first_order(name):
    # A very fast lag and far limits: the only difference left is that the applied force
    # is continuous across the period start (the previous command there, then the new one
    # within ~1/(2 pi f_bw)), an O(dt) effect. A deterministic road so that every dt
    # sees the same profile. Measured worst metric differences 2.8e-2, 1.4e-2, 7.0e-3
    # (skyhook) and 8.3e-3, 4.0e-3, 2.0e-3 (VIC): ratios 2.00-2.07.
    ctrl = {"skyhook": jaxsus.Skyhook(), "vic": jaxsus.VIC()}[name]
    fast = jaxsus.Actuator(bandwidth_hz=1e5, force_limit=1e7, power_limit=1e9)
    worst = []
    for dt in (1e-3, 5e-4, 2.5e-4):
        t = dt * np.arange(round(1.0 / dt))
        road = 0.01 * np.sin(2 * np.pi * 1.3 * t) + 0.003 * np.sin(2 * np.pi * 7.0 * t)
        a = jaxsus.simulate(jaxsus.Model(controller=ctrl, dt=dt), road).metrics.as_dict()
        b = jaxsus.simulate(jaxsus.Model(controller=ctrl, dt=dt, actuator=fast),
                            road).metrics.as_dict()
        assert float(b["saturation_fraction"]) == 0.0
        # (the range metrics are 0 for both: this road stays inside the model's range)
        assert all(float(a[k]) == float(b[k]) == 0.0 for k in RANGE_METRICS)
        worst.append(max(abs(float(b[k]) / float(a[k]) - 1) for k in jaxsus.METRIC_NAMES
                         if k != "saturation_fraction" and k not in RANGE_METRICS))
    assert worst[0] < 0.05, worst
    for coarse, fine in zip(worst, worst[1:]):
        assert coarse / fine == pytest.approx(2.0, rel=0.15), worst


# ------------------------------------------------------------------------------------
# Gradients with every limit active
# ------------------------------------------------------------------------------------
@pytest.mark.parametrize("bandwidth", [15.0, None])
def test_gradients_match_central_differences_with_limits_active(soil, bandwidth):
    # d(metrics)/d(force limit, power limit, VIC C_base, bandwidth) by jacrev against
    # central differences (relative step 1e-5; the metrics are continuous across a clip
    # switch, only their slope jumps, so a switch inside +-h costs O(h)). A third of the
    # periods are cut. Measured worst disagreement 5.7e-7 (lag: vdv_body_acc against the
    # force limit, whose derivative is 1e-6 of the others; a clip switch lies within +-h on
    # these roads, the central difference moves 10 % between h = 1e-4 and 1e-5 of theta)
    # and 5.9e-9 elsewhere, asserted at 2e-6. saturation_fraction is piecewise constant:
    # its gradient is 0.
    roads = jaxsus.generate_roads(21, jaxsus.iso_road("C", 20.0), 2, 400, 1e-3)
    base = jaxsus.Model(terrain=soil, controller=jaxsus.VIC(),
                        actuator=jaxsus.Actuator(bandwidth_hz=bandwidth, force_limit=300.0,
                                                 power_limit=50.0))
    names = [k for k in jaxsus.METRIC_NAMES if k != "saturation_fraction"]

    def metrics(th):
        where = (lambda m: (m.actuator.force_limit, m.actuator.power_limit, m.controller.C_base,
                            m.actuator.bandwidth_hz)) if bandwidth else (
            lambda m: (m.actuator.force_limit, m.actuator.power_limit, m.controller.C_base))
        m = jaxsus.simulate(eqx.tree_at(where, base, tuple(th)), roads).metrics
        return jnp.stack([jnp.mean(getattr(m, k)) for k in jaxsus.METRIC_NAMES])

    theta = jnp.array([300.0, 50.0, 2500.0] + ([bandwidth] if bandwidth else []))
    f = jax.jit(metrics)
    # the limits act: at theta (the base model's own values), from f's program (compiled
    # for the differences anyway) instead of a program of its own
    sat = f(theta)[jaxsus.METRIC_NAMES.index("saturation_fraction")]
    assert float(sat) > 0.3
    J = np.asarray(jax.jit(jax.jacrev(metrics))(theta))
    assert np.all(np.isfinite(J))
    np.testing.assert_array_equal(J[jaxsus.METRIC_NAMES.index("saturation_fraction")], 0.0)
    for i in range(theta.shape[0]):
        h = 1e-5 * float(theta[i])
        e = jnp.zeros_like(theta).at[i].set(h)
        fd = (np.asarray(f(theta + e)) - np.asarray(f(theta - e))) / (2 * h)
        for k in names:
            j = jaxsus.METRIC_NAMES.index(k)
            scale = abs(fd[j]) + 1e-6 * np.max(np.abs(fd)) + 1e-12
            assert abs(J[j, i] - fd[j]) <= 2e-6 * scale, (i, k, J[j, i], fd[j])


def test_checkpointed_segments_and_float32_carry_the_lag(soil):
    # F_a is scan state: it must cross checkpoint segments (2000 % 300 != 0) unchanged,
    # and run in float32 (measured 1.4e-6 worst relative difference from float64, the
    # same saturated periods; checkpointed 2.2e-16).
    roads = jaxsus.generate_roads(5, jaxsus.iso_road("C", 20.0), 2, 2000, 1e-3)
    model = jaxsus.Model(terrain=soil, controller=jaxsus.VIC(),
                         actuator=jaxsus.Actuator(bandwidth_hz=10.0, force_limit=600.0,
                                                  power_limit=100.0))
    a = jaxsus.simulate(model, roads)
    b = jaxsus.simulate(model, roads, remat_segment=300)
    c = jaxsus.simulate(model, roads.astype(jnp.float32))
    assert c.metrics.rms_force.dtype == jnp.float32
    for k in jaxsus.METRIC_NAMES:
        np.testing.assert_allclose(np.asarray(getattr(b.metrics, k)),
                                   np.asarray(getattr(a.metrics, k)), rtol=1e-14, err_msg=k)
        if k != "saturation_fraction":
            # The float32 Wk filter's own rounding (tests/test_dynamics.py): measured 4.1e-5.
            rtol = 3e-4 if k in ("wk_rms_body_acc", "vdv_body_acc") else 2e-5
            np.testing.assert_allclose(np.asarray(getattr(c.metrics, k)),
                                       np.asarray(getattr(a.metrics, k)), rtol=rtol, err_msg=k)
    np.testing.assert_allclose(np.asarray(c.metrics.saturation_fraction),
                               np.asarray(a.metrics.saturation_fraction), atol=3 / 2000)


# ------------------------------------------------------------------------------------
# Bad values are refused, naming the field and its range
# ------------------------------------------------------------------------------------
BAD = [
    (dict(bandwidth_hz=0.0), r"actuator\.bandwidth_hz must be in \(0, inf\) Hz, got 0"),
    (dict(bandwidth_hz=-10.0), r"actuator\.bandwidth_hz must be in \(0, inf\) Hz"),
    (dict(bandwidth_hz=math.inf), r"actuator\.bandwidth_hz must be a finite number"),
    (dict(bandwidth_hz=math.nan), r"actuator\.bandwidth_hz must be a finite number"),
    (dict(force_limit=0.0), r"actuator\.force_limit must be in \(0, inf\) N, got 0"),
    (dict(force_limit=-1500.0), r"actuator\.force_limit must be in \(0, inf\) N"),
    (dict(power_limit=0.0), r"actuator\.power_limit must be in \(0, inf\) W, got 0"),
    (dict(power_limit=-5.0), r"actuator\.power_limit must be in \(0, inf\) W"),
    (dict(force_limit="1500"), r"actuator\.force_limit must be a number in \(0, inf\) N or None"),
    (dict(power_limit=True), r"actuator\.power_limit must be a number"),
]


@pytest.mark.parametrize("kwargs,match", BAD)
def test_bad_actuator_values_are_refused(kwargs, match):
    with pytest.raises(jaxsus.JaxsusError, match=match):
        jaxsus.Actuator(**kwargs)


def test_model_refuses_a_non_actuator():
    with pytest.raises(jaxsus.JaxsusError, match="actuator must be an Actuator"):
        jaxsus.Model(actuator={"force_limit": 100.0})


# ------------------------------------------------------------------------------------
# Command line: the options, echoed in the header and the JSON
# ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def road_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("roads") / "roads.npy"
    np.save(p, np.asarray(jaxsus.generate_roads(2, jaxsus.iso_road("C", 20.0), 2, 300, 1e-3)))
    return p


def test_simulate_options_reach_the_model_and_are_echoed(capsys, road_file, tmp_path):
    flags = ["--actuator-bandwidth", "10", "--force-limit", "300", "--power-limit", "50"]
    act = jaxsus.Actuator(bandwidth_hz=10.0, force_limit=300.0, power_limit=50.0)
    lib = jaxsus.simulate(jaxsus.Model(terrain=jaxsus.get_soil(), controller=jaxsus.LQR.design(),
                                       actuator=act), np.load(road_file)).metrics.as_dict()
    assert main(["simulate", "--road", str(road_file), "--controller", "lqr", "--json",
                 *flags]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["actuator"] == {"bandwidth_hz": 10.0, "force_limit": 300.0, "power_limit": 50.0}
    for k in jaxsus.METRIC_NAMES:
        np.testing.assert_allclose(d[k], lib[k], rtol=1e-14, atol=0, err_msg=k)
    assert main(["simulate", "--road", str(road_file), "--controller", "lqr", "--no-progress",
                 "--out", str(tmp_path / "m.json"), *flags]) == 0
    out = capsys.readouterr().out
    assert "actuator: bandwidth 10 Hz, force limit 300 N, power limit 50 W" in out.splitlines()[1]
    saved = json.loads((tmp_path / "m.json").read_text())
    assert saved["actuator"] == d["actuator"] and saved["units"]["rms_force"] == "N"
    assert main(["simulate", "--road", str(road_file), "--no-progress"]) == 0
    assert capsys.readouterr().out.splitlines()[1].startswith("actuator: ideal")


@pytest.mark.parametrize("flag,value", [("--actuator-bandwidth", "0"), ("--force-limit", "-1"),
                                        ("--power-limit", "x")])
def test_simulate_refuses_bad_actuator_options(capsys, road_file, flag, value):
    with pytest.raises(SystemExit) as e:
        main(["simulate", "--road", str(road_file), flag, value])
    err = capsys.readouterr().err
    assert e.value.code == 2 and flag in err and len(err.strip().splitlines()) == 1


def test_actuator_from_args_without_the_options_is_ideal():
    import argparse

    from jaxsus.cli._args import actuator_from_args

    assert actuator_from_args(argparse.Namespace()).is_ideal


def test_compare_with_an_actuator_echoes_it(capsys, tmp_path):
    assert main(["compare", "--n-roads", "1", "--duration", "0.1", "--no-plot", "--force-limit",
                 "50", "--out-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "actuator: no lag, force limit 50 N, no power limit" in out
    assert "saturation_fraction" in out and "rms_force" in out
    d = json.loads((tmp_path / "compare.json").read_text())
    assert d["config"]["actuator"] == {"bandwidth_hz": None, "force_limit": 50.0,
                                       "power_limit": None}
    lqr = d["metrics"]["soft"]["lqr"]
    assert lqr["saturation_fraction"][0] > 0 and lqr["rms_force"][0] <= 50.0
