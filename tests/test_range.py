"""The model's range (docs/model.md section 14): lift-off, end stops and the warning.

Against the independent reference (tests/reference_model.py, which handles W = 0 and
has its own end stop written from the formula): ISO F at 25 m/s and ISO H at 40 m/s,
where the wheel leaves the ground and the suspension reaches its stops. Measured on the
CI machine class (2 roads x 1.5 s; lift-off in 22-48 % of the periods on F, 69-90 % on
H): same RK4 scheme, so the metrics agree to 7.3e-13 at worst and the fractions exactly;
asserted at the spec's bar (2 %, fractions within 0.02) and at 1e-10.
"""

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsus
import reference_model as ref

DT = 1e-3
N_STEPS = 1500
SPEC_REL, SPEC_FRACTION = 0.02, 0.02  # the bar
SAME_SCHEME_REL = 1e-10  # same RK4: round-off (measured 7.3e-13 worst, through the kinks)
SCENARIOS = [("F", 25.0), ("H", 40.0)]
FRACTIONS = ("liftoff_fraction", "end_stop_fraction", "saturation_fraction")


def _roads(cls, v, n=2, n_steps=N_STEPS, seed=5):
    return ref.iso8608_roads_ref(n, n_steps, DT, road_class=cls, v=v, seed=seed)


def _compare(ours, want, label):
    for k in jaxsus.METRIC_NAMES:
        a, b = float(ours[k]), float(want[k])
        if k in FRACTIONS:
            assert abs(a - b) <= SPEC_FRACTION, (label, k, a, b)
            assert abs(a - b) <= 2.0 / N_STEPS, (label, k, a, b)  # at most a period or two
        elif b == 0.0:
            assert a == 0.0, (label, k, a)
        else:
            assert a == pytest.approx(b, rel=SPEC_REL), (label, k, a, b)
            assert a == pytest.approx(b, rel=SAME_SCHEME_REL), (label, k, a, b)


@pytest.mark.parametrize("stops", [False, True])
@pytest.mark.parametrize("terrain", ["rigid", "soft"])
@pytest.mark.parametrize("cls,v", SCENARIOS)
def test_range_metrics_match_reference(soil, cls, v, terrain, stops):
    roads = _roads(cls, v)
    vehicle = jaxsus.Vehicle(end_stop=jaxsus.EndStop() if stops else None)
    model = jaxsus.Model(vehicle=vehicle, terrain=jaxsus.Rigid() if terrain == "rigid" else soil)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # outside the range, by design
        ours = jaxsus.simulate(model, roads).metrics.as_dict()
    for i, road in enumerate(roads):
        want = ref.simulate_ref(road, DT, "passive", terrain,
                                end_stop={"travel": 0.075} if stops else None)
        # The scenario is outside the contact-keeping range: lift-off and the stops happen.
        assert want["liftoff_fraction"] > 0.05, want["liftoff_fraction"]
        assert want["end_stop_fraction"] > 0.05, want["end_stop_fraction"]
        assert (want["peak_end_stop_force"] > 0) == stops
        _compare({k: v[i] for k, v in ours.items()}, want, (cls, terrain, stops, i))


def test_end_stops_bound_the_travel():
    """With stops the deflection stays near the travel (k_es = 10 k_s), without it does not."""
    roads = _roads("H", 40.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        free = jaxsus.simulate(jaxsus.Model(), roads).metrics
        stop = jaxsus.simulate(jaxsus.Model(vehicle=jaxsus.Vehicle(end_stop=jaxsus.EndStop())),
                               roads).metrics
    assert float(jnp.min(free.peak_susp_defl)) > 0.2
    assert float(jnp.max(stop.peak_susp_defl)) < float(jnp.min(free.peak_susp_defl))
    # the peak stop force is k_es times the deepest excess (both at period starts)
    np.testing.assert_allclose(np.asarray(stop.peak_end_stop_force),
                               400e3 * (np.asarray(stop.peak_susp_defl) - 0.075), rtol=1e-12)
    np.testing.assert_array_equal(np.asarray(free.peak_end_stop_force), 0.0)


def _loss(vehicle, roads, terrain=None):
    terrain = jaxsus.Rigid() if terrain is None else terrain
    m = jaxsus.simulate(jaxsus.Model(vehicle=vehicle, terrain=terrain), roads,
                        metrics=("rms_body_acc", "rms_susp_defl", "rms_tire_defl",
                                 "peak_end_stop_force"), range_warning=False).metrics
    return jnp.stack([jnp.mean(m.rms_body_acc), jnp.mean(m.rms_susp_defl),
                      jnp.mean(m.rms_tire_defl)])


PARAMS = {"c_s": (lambda v: v.c_s, 2.5e3), "travel": (lambda v: v.end_stop.travel, 0.075),
          "stiffness": (lambda v: v.end_stop.stiffness, 400e3)}


@pytest.mark.parametrize("name", list(PARAMS))
def test_gradient_through_engagement(name):
    """d metrics / d parameter through lift-off and stop engagement: jax.grad against central
    differences of jaxsus and of the reference (rigid ground, ISO F at 25 m/s)."""
    roads = _roads("F", 25.0, n=1, n_steps=1000)
    where, x0 = PARAMS[name]
    base = jaxsus.Vehicle(end_stop=jaxsus.EndStop(stiffness=400e3))

    def f(x):
        return _loss(eqx.tree_at(where, base, x), roads)

    J = np.asarray(jax.jacfwd(f)(jnp.asarray(x0)))
    assert np.all(np.isfinite(J)) and np.any(J != 0)
    h = 1e-5 * x0
    fd = (np.asarray(f(jnp.asarray(x0 + h))) - np.asarray(f(jnp.asarray(x0 - h)))) / (2 * h)
    np.testing.assert_allclose(J, fd, rtol=1e-4, atol=1e-9 * np.abs(J).max())

    def ref_loss(x):
        veh = dict(ref.DEFAULT_VEHICLE)
        stop = {"travel": 0.075, "stiffness": 400e3}
        if name == "c_s":
            veh["c_s"] = x
        else:
            stop[name] = x
        r = ref.simulate_ref(roads[0], DT, "passive", "rigid", vehicle=veh, end_stop=stop)
        assert r["liftoff_fraction"] > 0.01 and r["end_stop_fraction"] > 0.01
        return np.array([r["rms_body_acc"], r["rms_susp_defl"], r["rms_tire_defl"]])

    fd_ref = (ref_loss(x0 + h) - ref_loss(x0 - h)) / (2 * h)
    np.testing.assert_allclose(J, fd_ref, rtol=1e-4, atol=1e-9 * np.abs(J).max())


def test_gradient_finite_on_soft_soil_with_stops(soil):
    roads = _roads("H", 40.0, n=1, n_steps=500)
    g = jax.grad(lambda x: _loss(eqx.tree_at(lambda v: v.end_stop.travel,
                                             jaxsus.Vehicle(end_stop=jaxsus.EndStop()), x),
                                 roads, soil)[0])(jnp.asarray(0.075))
    assert np.isfinite(float(g)) and float(g) != 0.0


def test_end_stops_never_engaged_change_nothing(iso_c_roads, soil):
    """ISO C at 20 m/s stays within the travel: the stops never act."""
    for terrain in (jaxsus.Rigid(), soil):
        a = jaxsus.simulate(jaxsus.Model(terrain=terrain), iso_c_roads).metrics.as_dict()
        b = jaxsus.simulate(jaxsus.Model(terrain=terrain,
                                         vehicle=jaxsus.Vehicle(end_stop=jaxsus.EndStop())),
                            iso_c_roads).metrics.as_dict()
        assert np.max(a["peak_susp_defl"]) < 0.075
        for k in jaxsus.METRIC_NAMES:
            np.testing.assert_allclose(b[k], a[k], rtol=1e-12, atol=0, err_msg=k)
        assert np.all(b["end_stop_fraction"] == 0) and np.all(b["peak_end_stop_force"] == 0)
        assert np.all(b["liftoff_fraction"] == 0)


def test_vector_field_unchanged_without_stops():
    """end_stop=None traces the same program as the vehicle before end stops existed."""
    y = tuple(jnp.asarray(x) for x in (0.1, 0.2, -0.05, 0.3))
    free = jax.make_jaxpr(jaxsus.Vehicle().vector_field)(y, 10.0, 5e3)
    assert "select" not in str(free)  # no stop's clip in it
    with_stops = jax.make_jaxpr(jaxsus.Vehicle(end_stop=jaxsus.EndStop()).vector_field)(
        y, 10.0, 5e3)
    assert "select" in str(with_stops)


@pytest.mark.parametrize("kwargs,match", [
    ({"travel": 0.0}, "end_stop.travel must be in"),
    ({"travel": -0.1}, "end_stop.travel must be in"),
    ({"stiffness": -1.0}, "end_stop.stiffness must be in"),
    ({"travel": float("nan")}, "end_stop.travel must be a finite"),
])
def test_end_stop_validation(kwargs, match):
    with pytest.raises(jaxsus.JaxsusError, match=match):
        jaxsus.EndStop(**kwargs)


def test_vehicle_rejects_a_non_end_stop():
    with pytest.raises(jaxsus.JaxsusError, match="vehicle.end_stop must be None or an EndStop"):
        jaxsus.Vehicle(end_stop=0.075)


def _range_warnings(caught):
    return [w for w in caught if "outside the model's range" in str(w.message)]


def test_warning_once_for_class_h_not_for_class_c():
    h = jaxsus.generate_roads(1, jaxsus.iso_road("H", 40.0), 3, 1000, 1e-3)
    c = jaxsus.generate_roads(1, jaxsus.iso_road("C", 20.0), 3, 1000, 1e-3)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        jaxsus.simulate(jaxsus.Model(), h)
    got = _range_warnings(caught)
    assert len(got) == 1, [str(w.message) for w in caught]
    msg = str(got[0].message)
    assert "\n" not in msg and msg.startswith("3 of 3 roads outside the model's range")
    assert "liftoff_fraction" in msg and "end_stop_fraction" in msg
    assert got[0].filename == __file__  # the caller's line, as the other warnings
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        jaxsus.simulate(jaxsus.Model(), c)
        jaxsus.simulate_batches(jaxsus.Model(), c, batch_size=1, progress=False)
    assert not _range_warnings(caught)
    # batches: one warning for the whole run, not one per batch
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        jaxsus.simulate_batches(jaxsus.Model(), np.asarray(h), batch_size=1, progress=False)
    got = _range_warnings(caught)
    assert len(got) == 1 and str(got[0].message).startswith("3 of 3 roads")
    # with end stops the travel is physics: only lift-off is reported
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        jaxsus.simulate(jaxsus.Model(vehicle=jaxsus.Vehicle(end_stop=jaxsus.EndStop())), h)
    got = _range_warnings(caught)
    assert len(got) == 1 and "end_stop_fraction up to" not in str(got[0].message)


def test_no_warning_under_tracing():
    # 2 x 300 steps (the suite's standard shape) outside the range: simulated outside a
    # trace, these roads lift the wheel off in 45-70 % of their periods (measured)
    h = jaxsus.generate_roads(1, jaxsus.iso_road("H", 40.0), 2, 300, 1e-3)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        jax.jit(lambda r: jaxsus.simulate(jaxsus.Model(), r).metrics.liftoff_fraction)(h)
        jax.grad(lambda k: jnp.mean(jaxsus.simulate(
            jaxsus.Model(vehicle=eqx.tree_at(lambda v: v.k_s, jaxsus.Vehicle(), k)),
            h).metrics.rms_body_acc))(jnp.asarray(40e3))
    assert not _range_warnings(caught)


def _cli(capsys, *args):
    """`jaxsus ARGS...` in this process: (exit code, stdout, stderr)."""
    from jaxsus.cli import main

    rc = main(list(args))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_cli_end_stops(tmp_path, capsys):
    import json

    road = tmp_path / "h.npy"
    # 2 x 300 steps, the suite's standard shape (the passive car's program is shared)
    np.save(road, np.asarray(jaxsus.generate_roads(2, jaxsus.iso_road("H", 40.0), 2, 300,
                                                   1e-3)))
    rc, out, err = _cli(capsys, "simulate", "--road", str(road), "--terrain", "rigid",
                        "--no-progress", "--end-stops")
    assert rc == 0, err
    assert "end stops: travel 0.075 m, stiffness 400 kN/m" in out
    warn = [ln for ln in err.splitlines() if ln.startswith("jaxsus: warning:")]
    assert len(warn) == 1 and "2 of 2 roads" in warn[0] and "liftoff_fraction" in warn[0]
    rc, out, err = _cli(capsys, "simulate", "--road", str(road), "--terrain", "rigid", "--json",
                        "--end-stops", "0.1")
    assert rc == 0, err
    d = json.loads(out)
    assert d["end_stops"] == {"travel_m": 0.1, "stiffness_n_per_m": 400e3}
    assert max(d["peak_end_stop_force"]) > 0
    rc, out, err = _cli(capsys, "simulate", "--road", str(road), "--terrain", "rigid", "--json")
    d = json.loads(out)
    assert d["end_stops"] is None and max(d["peak_end_stop_force"]) == 0
    assert max(d["end_stop_fraction"]) > 0
    warn = [ln for ln in err.splitlines() if ln.startswith("jaxsus: warning:")]
    assert len(warn) == 1 and "end_stop_fraction up to" in warn[0]
    for bad in ("-1", "0", "abc", "inf"):
        with pytest.raises(SystemExit) as e:
            main_args = ("simulate", "--road", str(road), "--end-stops", bad)
            _cli(capsys, *main_args)
        lines = capsys.readouterr().err.strip().splitlines()
        assert e.value.code == 2 and len(lines) == 1, lines
        assert "error:" in lines[0] and "--end-stops" in lines[0]


def test_montecarlo_maps_the_range(tmp_path, capsys):
    """Classes C and H x 20 and 40 m/s: one warning naming the road runs out of range, the
    map's cells the passive car's mean fractions (as simulate on the same roads gives)."""
    import jaxsus.montecarlo as mc
    from jaxsus.cli.montecarlo import format_table, shown_metrics

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = mc.montecarlo(["C", "H"], [20.0, 40.0], ["rigid"], ["passive"], n_roads=2,
                            duration=0.3, seed=4, batch_size=2, segment=200, progress=False)
    got = _range_warnings(caught)
    assert len(got) == 1 and "of 8 road runs outside" in str(got[0].message), got
    lift = mc.range_map(res, "rigid", "liftoff_fraction")
    assert lift.shape == (2, 2) and np.all(lift[0] == 0) and np.all(lift[1] > 0.1)
    roads = jaxsus.generate_roads(4, jaxsus.iso_road("H", 40.0), 2, 300, 1e-3)  # standard
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        m = jaxsus.simulate(jaxsus.Model(), roads).metrics
    assert lift[1, 1] == pytest.approx(float(jnp.mean(m.liftoff_fraction)), abs=1e-12)
    assert mc.range_map(res, "rigid", "end_stop_fraction")[1, 1] == pytest.approx(
        float(jnp.mean(m.end_stop_fraction)), abs=1e-12)
    # the table shows the fractions (non-zero here), not the zero stop force
    names = shown_metrics(res.rows)
    assert "liftoff_fraction" in names and "end_stop_fraction" in names
    assert "peak_end_stop_force" not in names
    assert "liftoff_fraction" not in shown_metrics(res.rows, relative=True)
    assert "liftoff_fraction" in format_table(res)
    paths = mc.plot_montecarlo(res, str(tmp_path))
    from png_check import assert_drawn_png
    n = sum(k in jaxsus.METRIC_NAMES for k in mc.MAIN_METRICS) + mc.RANGE_MAP_ROWS
    assert_drawn_png(paths[0], figsize=(11, 2.6 * n + 0.6), dpi=100)
    # ISO C alone: inside the range, no range columns and no warning
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = mc.montecarlo(["C"], [20.0], ["rigid"], ["passive"], n_roads=2, duration=0.3,
                            seed=4, batch_size=2, segment=200, progress=False)
    assert not _range_warnings(caught)
    assert not set(shown_metrics(res.rows)) & {"liftoff_fraction", "end_stop_fraction"}
