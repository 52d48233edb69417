"""`sweep` is `simulate` transformed: its values are separate `simulate` calls, its jvp
derivatives central finite differences of them; `jaxsus sweep` writes what it documents."""

import dataclasses
import json

import numpy as np
import pytest

import jaxsus
from jaxsus.cli import main
from jaxsus.sweep import SWEEP_PARAMS, fixed_impedance, sweep
from png_check import assert_drawn_png

N_ROADS, N_STEPS = 3, 500  # 0.5 s at 1 ms: fast, yet long enough for the VIC to adapt
# K_base's values wherever it is swept here (a swept parameter and the number of values make
# a new program): the batch-splitting, the devices, the gradient at 5000 and the CLI.
K_VALUES = [1000.0, 5000.0, 20000.0]


@pytest.fixture(scope="module")
def roads():
    return np.asarray(jaxsus.generate_roads(11, jaxsus.iso_road("C", 20.0), N_ROADS, N_STEPS,
                                            1e-3))


@pytest.fixture(scope="module")
def vic_model(soil):
    return jaxsus.Model(terrain=soil, controller=jaxsus.VIC())


def _with(model, param, v):
    """The model a user would build by hand with `param` = v (no sweep code involved)."""
    if param in jaxsus.sweep.VIC_PARAMS:
        field = {"lambda": "lambda_"}.get(param, param)
        return dataclasses.replace(model, controller=dataclasses.replace(model.controller,
                                                                         **{field: v}))
    if param == "vehicle.k_t":
        veh = dataclasses.replace(model.vehicle,
                                  tire=dataclasses.replace(model.vehicle.tire, k_t=v))
        return dataclasses.replace(model, vehicle=veh)
    group, name = param.split(".")
    if group == "vehicle":
        return dataclasses.replace(model, vehicle=dataclasses.replace(model.vehicle, **{name: v}))
    return dataclasses.replace(model, terrain=dataclasses.replace(model.terrain, **{name: v}))


def _metrics(model, roads):
    return jaxsus.simulate(model, roads).metrics.as_dict()


@pytest.mark.parametrize("param, values, fixed", [
    ("C_base", [1000.0, 4000.0, 7000.0], True),
    ("vehicle.m_s", [380.0, 460.0], False),
])
def test_values_equal_separate_simulate_calls(vic_model, roads, param, values, fixed):
    res = sweep(vic_model, roads, param, values, fixed=fixed)
    base = dataclasses.replace(vic_model, controller=fixed_impedance(vic_model.controller)) \
        if fixed else vic_model
    assert set(res.metrics) == set(jaxsus.METRIC_NAMES) == set(res.gradient)
    for i, v in enumerate(values):
        ref = _metrics(_with(base, param, v), roads)
        for k in jaxsus.METRIC_NAMES:
            assert res.metrics[k].shape == res.gradient[k].shape == (len(values), N_ROADS)
            np.testing.assert_allclose(res.metrics[k][i], ref[k], rtol=1e-12, atol=1e-15,
                                       err_msg=f"{param}={v}: {k}")
    passive = _metrics(dataclasses.replace(base, controller=jaxsus.Passive()), roads)
    for k in jaxsus.METRIC_NAMES:
        np.testing.assert_allclose(res.passive[k], passive[k], rtol=1e-12, atol=1e-15)


def test_fixed_impedance_zeroes_exactly_the_adaptation_gains():
    v = fixed_impedance(jaxsus.VIC())
    assert all(float(getattr(v, f)) == 0.0
               for f in ("alpha", "beta", "gamma", "lambda_", "epsilon"))
    assert float(v.K_base) == float(jaxsus.VIC().K_base)
    assert float(v.a_ref) == float(jaxsus.VIC().a_ref)


# One parameter of each kind; relative FD step 1e-5 in float64 (truncation ~1e-10,
# rounding ~1e-11 relative), so 1e-6 relative agreement is a real check. K_base is checked
# at 5000 within K_VALUES' sweep (its program is the other K_base tests').
@pytest.mark.parametrize("param, values, i", [
    ("K_base", K_VALUES, 1), ("vehicle.k_s", [40e3], 0), ("soil.k_phi", [1.2e6], 0),
])
def test_gradient_equals_central_finite_differences(vic_model, roads, param, values, i):
    value = values[i]
    res = sweep(vic_model, roads, param, values)
    h = 1e-5 * value
    up, dn = _metrics(_with(vic_model, param, value + h), roads), \
        _metrics(_with(vic_model, param, value - h), roads)
    for k in jaxsus.METRIC_NAMES:
        fd = (up[k] - dn[k]) / (2 * h)
        scale = np.max(np.abs(res.metrics[k][i])) / value  # metric per unit param
        np.testing.assert_allclose(res.gradient[k][i], fd, rtol=1e-5, atol=1e-7 * scale,
                                   err_msg=f"d{k}/d{param}")
    assert np.any(res.gradient["rms_body_acc"][i] != 0)


def test_split_batches_equal_one_batch(vic_model, roads):
    vals = K_VALUES
    one = sweep(vic_model, roads, "K_base", vals)
    split = sweep(vic_model, roads, "K_base", vals, batch_size=2)  # 2 road x 3 value tiles
    assert split.info["compiled_calls"] == 6 and one.info["compiled_calls"] == 1
    for k in jaxsus.METRIC_NAMES:
        np.testing.assert_allclose(split.metrics[k], one.metrics[k], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(split.gradient[k], one.gradient[k], rtol=1e-10, atol=1e-18)


@pytest.mark.parametrize("param, values, match", [
    ("K_bass", [1.0], "unknown sweep parameter 'K_bass'; valid: M_base"),
    ("vehicle.m_s", [-1.0, 400.0], "vehicle.m_s must be in"),
    ("soil.n", [0.5, 3.5], "soil.n must be in"),
    ("M_base", [0.0], "vic.M_base must be in"),
    ("K_base", [np.nan], "must be finite"),
    ("K_base", [], "non-empty"),
])
def test_bad_values_are_refused(vic_model, roads, param, values, match):
    with pytest.raises(jaxsus.JaxsusError, match=match):
        sweep(vic_model, roads, param, values)


def test_param_must_fit_the_model(vic_model, roads):
    with pytest.raises(jaxsus.JaxsusError, match="needs soft soil"):
        sweep(dataclasses.replace(vic_model, terrain=jaxsus.Rigid()), roads, "soil.k_c", [1e3])
    with pytest.raises(jaxsus.JaxsusError, match="belongs to the VIC"):
        sweep(jaxsus.Model(), roads, "C_base", [1e3])
    with pytest.raises(jaxsus.JaxsusError, match="cannot be swept"):
        sweep(vic_model, roads, "lambda", [1e3], fixed=True)
    assert {"lambda", "a_ref", "vehicle.k_t", "soil.n"} <= set(SWEEP_PARAMS)


def test_cli_json_and_files(tmp_path, capsys, roads):
    out = tmp_path / "o"
    # The module's roads (ISO C at 20 m/s is the CLI's default) and K_VALUES: the library
    # calls below run the programs the tests above compiled.
    args = ["sweep", "--n-roads", str(N_ROADS), "--duration", str(N_STEPS * 1e-3), "--seed",
            "11", "--param", "K_base", "--values", *map(str, K_VALUES), "--fixed-impedance",
            "--out", str(out)]
    assert main(args + ["--json"]) == 0
    cap = capsys.readouterr()
    obj = json.loads(cap.out)
    assert {"param", "values", "metrics", "gradient", "passive"} <= set(obj)
    assert obj["param"] == "K_base" and obj["values"] == K_VALUES
    for key in ("metrics", "gradient"):
        assert set(obj[key]) == set(jaxsus.METRIC_NAMES)
        assert all(np.shape(v) == (3, N_ROADS) for v in obj[key].values())
    assert set(obj["passive"]) == set(jaxsus.METRIC_NAMES)
    assert all(np.shape(v) == (N_ROADS,) for v in obj["passive"].values())
    # The numbers: each value's metrics are a separate `simulate` of the VIC with that
    # K_base and fixed impedance on the CLI's roads (ISO C, 20 m/s: the defaults; seed 11,
    # the module's roads), the passive row the passive car's; the derivatives are `sweep`'s
    # (whose own check against finite differences is above).
    base = jaxsus.Model(terrain=jaxsus.get_soil(), controller=fixed_impedance(jaxsus.VIC()))
    for i, v in enumerate(K_VALUES):
        want = _metrics(_with(base, "K_base", v), roads)
        for k in jaxsus.METRIC_NAMES:
            np.testing.assert_allclose(obj["metrics"][k][i], want[k], rtol=1e-12, atol=1e-15,
                                       err_msg=f"K_base={v}: {k}")
    passive = _metrics(dataclasses.replace(base, controller=jaxsus.Passive()), roads)
    lib = sweep(base, roads, "K_base", K_VALUES)
    for k in jaxsus.METRIC_NAMES:
        np.testing.assert_allclose(obj["passive"][k], passive[k], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(obj["gradient"][k], lib.gradient[k], rtol=1e-12,
                                   atol=1e-300, err_msg=k)
    assert np.any(np.asarray(obj["gradient"]["rms_body_acc"]) != 0)
    # The figure: 11 x 4.3 in at 110 dpi, the mean curve (tab:red) and the passive line
    # drawn; the file beside it holds the same numbers as stdout.
    assert_drawn_png(out / "sweep_K_base.png", figsize=(11, 4.3), dpi=110,
                     colours=("tab:red",))
    assert json.loads((out / "sweep_K_base.json").read_text())["metrics"] == obj["metrics"]
    assert f"wrote {out / 'sweep_K_base.json'}" in cap.err
    assert f"wrote {out / 'sweep_K_base.png'}" in cap.err


def test_cli_road_file_and_range(tmp_path, capsys, roads):
    road = tmp_path / "r.npy"
    np.save(road, roads)  # the module's roads: no other shape to draw
    assert main(["sweep", "--road", str(road), "--param", "vehicle.c_s", "--range", "1500",
                 "3500", "--n", "3", "--controller", "passive", "--terrain", "rigid",
                 "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "vehicle.c_s [N s/m]" in out and "wrote" in out
    assert_drawn_png(tmp_path / "sweep_vehicle_c_s.png", figsize=(11, 4.3), dpi=110,
                     colours=("tab:red",))
    obj = json.loads((tmp_path / "sweep_vehicle_c_s.json").read_text())
    assert obj["values"] == [1500.0, 2500.0, 3500.0]
    # The numbers: `sweep` of the passive car on rigid ground on the file's roads.
    lib = sweep(jaxsus.Model(terrain=jaxsus.Rigid()), np.load(road), "vehicle.c_s",
                [1500.0, 2500.0, 3500.0])
    for k in jaxsus.METRIC_NAMES:
        np.testing.assert_allclose(obj["metrics"][k], lib.metrics[k], rtol=1e-12, atol=1e-300,
                                   err_msg=k)
        np.testing.assert_allclose(obj["gradient"][k], lib.gradient[k], rtol=1e-12,
                                   atol=1e-300, err_msg=k)


@pytest.mark.parametrize("extra, match", [
    (["--param", "nope", "--values", "1"], "unknown sweep parameter"),
    (["--param", "soil.n", "--values", "0.5", "--terrain", "rigid"], "needs soft soil"),
    (["--param", "vehicle.m_u", "--values", "-5"], "vehicle.m_u must be in"),
    (["--param", "K_base", "--range", "5", "1"], "LO < HI"),
    (["--param", "K_base", "--values", "1", "--road", "x.npy", "--n-roads", "2"],
     "drop --n-roads"),
    (["--param", "K_base", "--values", "1", "--controller", "passive"], "belongs to the VIC"),
    (["--param", "K_base"], "one of the arguments --values --range is required"),
])
def test_cli_bad_input_is_one_line(tmp_path, capsys, extra, match):
    # the module's road shape: a road drawn before the value is refused needs no new program
    gen = [] if "--road" in extra else ["--duration", str(N_STEPS * 1e-3), "--n-roads",
                                        str(N_ROADS)]
    try:
        code = main(["sweep", "--out", str(tmp_path)] + gen + extra)
    except SystemExit as e:  # argparse usage errors
        code = e.code
    assert code == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and match in err[0], err


def test_all_devices_equal_one_device(vic_model, roads):
    """The suite's 2 CPU devices (tests/conftest.py) split the 3 roads (one padded) against
    one device: the same values and derivatives to rounding (measured: bitwise
    equal; asserted to 1e-12)."""
    import jax

    assert jax.local_device_count() == 2
    vals = K_VALUES
    every = sweep(vic_model, roads, "K_base", vals)  # devices="auto": the sharded path
    one = sweep(vic_model, roads, "K_base", vals, devices=jax.local_devices()[:1])
    for k in jaxsus.METRIC_NAMES:
        for a, b in ((every.metrics[k], one.metrics[k]), (every.gradient[k], one.gradient[k]),
                     (every.passive[k], one.passive[k])):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-300, err_msg=k)
