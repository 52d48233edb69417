"""`--terrain rut` on the study commands (montecarlo, compare, sweep, tune): each command's numbers
against `simulate` on the same `RutTerrain` and roads, the memory switched off against the
memoryless soil, and the rut options refused without `--terrain rut`.

Small: the rut step is ~100x slower than the memoryless one and each rut program takes
seconds to compile, so every run here is of passive (or few) controllers on the suite's
standard 2 roads x 0.3 s, whose passive `simulate` on all devices is one program for the
montecarlo, sweep and tune tests; the comparison's rigid and soft runs are those of the
comparison in test_architecture.py (the same shape).
"""

import json

import numpy as np
import pytest
from cli_check import assert_usage_error

import jaxsus
from jaxsus.cli import main

N_STEPS = 300  # 0.3 s at 1 ms
DURATION = "0.3"  # s: N_STEPS at 1 ms, the CLI's --duration
K_0 = 4e7  # a softer unloading line than the default: the rut metrics differ from it


def _roads(seed, n_roads, speed=20.0, n_steps=N_STEPS, extra=0):
    return np.asarray(jaxsus.generate_roads(seed, jaxsus.iso_road("C", speed), n_roads,
                                            n_steps + extra, 1e-3, dtype=np.float64))


def test_montecarlo_rut_rows_are_simulate_on_the_rut_terrain(capsys, tmp_path):
    """The CLI's rut row (JSON) is the mean of `simulate` on RutTerrain(k_0, speed 20) over
    the same roads, the rut metrics included; the soft row has none of them."""
    code = main(["montecarlo", "--classes", "C", "--speeds", "20", "--terrain", "soft", "rut",
                 "--controllers", "passive", "--n-roads", "2", "--duration", DURATION,
                 "--seed", "3", "--unloading-stiffness", str(K_0), "--json", "--no-progress",
                 "--out", str(tmp_path)])
    out, err = capsys.readouterr()
    assert code == 0, err
    d = json.loads(out)
    soft, rut = d["rows"]
    assert (soft["terrain"], rut["terrain"]) == ("soft", "rut")
    assert set(soft["mean"]) == set(jaxsus.METRIC_NAMES)
    terrain = jaxsus.RutTerrain(jaxsus.RutSoil(k_0=K_0), speed=20.0, dt=1e-3)
    model = jaxsus.Model(terrain=terrain)
    names = jaxsus.metric_names_for(model.vehicle, terrain)
    assert tuple(rut["mean"]) == names and set(jaxsus.RUT_METRICS) <= set(names)
    # on all devices: the program of the sweep's runs and the rut tune test's held-out
    # passive run (same shapes)
    m = jaxsus.simulate(model, _roads(3, 2)).metrics.as_dict()
    for k in names:
        assert rut["mean"][k] == pytest.approx(np.mean(m[k]), rel=1e-10, abs=1e-300), k
    assert rut["relative_to_passive"]["rut_depth"] == pytest.approx(1.0)
    grid = d["config"]["rut"]
    assert grid["unloading_stiffness_pa_per_m"] == K_0
    assert grid["grids"] == [{"speed_m_s": 20.0, "n_sub": 4, "cell_size_m": 0.005}]
    assert json.loads((tmp_path / "montecarlo.json").read_text()) == d
    assert (tmp_path / "montecarlo_rut.png").stat().st_size > 0


REFUSED = [
    ("montecarlo --terrain soft --unloading-stiffness 4e7",
     "--unloading-stiffness only applies to --terrain rut"),
    ("montecarlo --terrain rigid --cell-size 0.01", "--cell-size only applies to --terrain rut"),
    ("montecarlo --terrain rut --unloading-stiffness 0", "--unloading-stiffness must be > 0"),
    ("montecarlo --terrain rut --unloading-slope=-1", "--unloading-slope must be >= 0"),
    ("montecarlo --terrain rut --n-sub 0", "--n-sub must be >= 1"),
    ("compare --unloading-stiffness 4e7", "--unloading-stiffness only applies to --terrain rut"),
    ("compare --terrain rigid", "--terrain: invalid choice"),
    ("compare --terrain rut --cell-size 0", "--cell-size must be > 0"),
    ("sweep --param vehicle.k_s --values 1e4 --unloading-slope 1e9",
     "--unloading-slope only applies to --terrain rut"),
    ("sweep --param soil.n --values 0.5 --terrain rigid", "use --terrain soft or rut"),
    ("tune --unloading-stiffness 4e7 --out o",
     "--unloading-stiffness only applies to --terrain rut"),
    ("tune --terrain rut --speeds 10 20 --out o", "--terrain rut tunes at one speed"),
]


@pytest.mark.parametrize("argv,match", REFUSED, ids=[a for a, _ in REFUSED])
def test_rut_options_are_refused_with_the_option_named(capsys, tmp_path, monkeypatch, argv,
                                                       match):
    monkeypatch.chdir(tmp_path)
    extra = [] if argv.startswith("compare") else ["--no-progress"]
    assert_usage_error(capsys, argv.split() + extra, tmp_path, match)


def test_compare_with_the_memory_off_is_the_memoryless_soil():
    """`run_compare(rut=RutTerrain(memory=False))`: its rut block is eq. 18 through the rut
    soil's 4 sub-steps, i.e. `simulate` on the memoryless soil with 4 RK4 sub-steps (to
    rounding) and the soft block to the RK4 sub-steps' difference; the table and JSON hold
    the rut block beside rigid and soft. Passive and LQR only (`controllers`): the rut
    block needs one controller beside passive, and each controller is 3 compiled programs."""
    from jaxsus.paper import compare_json, compare_table, run_compare

    off = jaxsus.RutTerrain(memory=False)
    res = run_compare(n_roads=2, duration=float(DURATION), seed=2, rut=off,
                      controllers=("lqr", "passive"), progress=False)
    assert tuple(res["metrics"]) == ("rigid", "soft", "rut")
    assert all(tuple(by_c) == ("passive", "lqr") for by_c in res["metrics"].values())
    rut, soft = res["metrics"]["rut"]["passive"], res["metrics"]["soft"]["passive"]
    memoryless = jaxsus.simulate(jaxsus.Model(terrain=jaxsus.get_soil(), substeps=4),
                                 _roads(2, 2),
                                 devices=None).metrics.as_dict()
    for k in ("rms_body_acc", "rms_susp_defl", "rms_tire_defl", "wk_rms_body_acc"):
        np.testing.assert_allclose(rut[k], memoryless[k], rtol=1e-12, err_msg=k)
        np.testing.assert_allclose(rut[k], soft[k], rtol=1e-3, err_msg=k)
    assert set(jaxsus.RUT_METRICS) <= set(rut) and not set(jaxsus.RUT_METRICS) & set(soft)
    table = compare_table(res)
    assert "RUT ground (sandy_loam_15 with memory" in table
    assert "RUT ground relative to passive beside SOFT ground" in table and "LQR rut" in table
    d = compare_json(res)
    assert set(d["metrics"]) == {"rigid", "soft", "rut"} and "rut" in d["comfort"]
    assert d["config"]["rut"]["grids"] == [{"speed_m_s": 20.0, "n_sub": 4,
                                            "cell_size_m": 0.005}]
    with pytest.raises(jaxsus.JaxsusError, match="must be the comparison's"):
        run_compare(n_roads=2, duration=float(DURATION), rut=jaxsus.RutTerrain(speed=10.0))
    for bad in (("lqr", "vic"), ("passive", "mpc")):
        with pytest.raises(jaxsus.JaxsusError, match=r"^controllers must be some of passive, "
                                                     r"lqr, vic with passive among them"):
            run_compare(n_roads=2, duration=float(DURATION), controllers=bad)


def test_sweep_on_the_rut_soil_is_simulate_and_its_derivative_the_difference(capsys,
                                                                              tmp_path):
    """`jaxsus sweep --terrain rut`: each value's metrics (the rut soil's included) are
    `simulate` on the RutTerrain with that k_s, and the derivative is the central
    difference of `simulate` there, on both roads. `simulate` on all devices, as the sweep's
    passive run: one compiled program serves both (the default controller is passive), and
    the montecarlo test's check."""
    code = main(["sweep", "--terrain", "rut", "--controller", "passive", "--param",
                 "vehicle.k_s", "--values", "15000", "25000", "--n-roads", "2", "--duration",
                 DURATION, "--seed", "4", "--json", "--no-progress", "--out", str(tmp_path)])
    out, err = capsys.readouterr()
    assert code == 0, err
    d = json.loads(out)
    roads = _roads(4, 2)

    def run(k_s):
        model = jaxsus.Model(vehicle=jaxsus.Vehicle(k_s=k_s), terrain=jaxsus.RutTerrain())
        return jaxsus.simulate(model, roads).metrics.as_dict()

    assert set(jaxsus.RUT_METRICS) <= set(d["metrics"])
    h = 1.0  # N/m
    at, plus, minus = run(15000.0), run(15000.0 + h), run(15000.0 - h)
    for k in ("rms_body_acc", "rms_tire_defl", "mean_sink", "rut_depth", "compaction_power"):
        for r in range(2):
            assert d["metrics"][k][0][r] == pytest.approx(float(at[k][r]), rel=1e-10), k
            fd = float(plus[k][r] - minus[k][r]) / (2 * h)
            assert d["gradient"][k][0][r] == pytest.approx(fd, rel=1e-5), k


def test_tune_on_the_rut_soil_reports_simulate_on_the_rut_terrain(capsys, tmp_path):
    """`jaxsus tune --terrain rut`: a gradient step through the soil with memory moves the
    VIC, and the held-out report of the tuned file is `simulate` of it on RutTerrain(k_0,
    speed 20) over the tuner's held-out roads (`heldout_roads(seed, ...)`)."""
    from jaxsus.tuning import heldout_roads

    out = tmp_path / "t"
    code = main(["tune", "--terrain", "rut", "--unloading-stiffness", str(K_0), "--n-roads",
                 "2", "--duration", DURATION, "--steps", "1", "--n-heldout", "2",
                 "--heldout-duration", DURATION, "--heldout-every", "0", "--seed", "4",
                 "--out", str(out), "--no-progress"])
    text, err = capsys.readouterr()
    assert code == 0, err
    assert "on rut ground (sandy_loam_15: the soil with memory, k_0 4e+07 Pa/m" in text
    tuned = jaxsus.VIC.from_json(out / "vic_tuned.json")
    assert tuned.C_base != jaxsus.VIC().C_base  # the step moved it
    rep = json.loads((out / "heldout.json").read_text())
    assert rep["settings"]["terrain"] == "rut"
    got = rep["scenarios"][0]["controllers"]["vic_tuned"]
    terrain = jaxsus.RutTerrain(jaxsus.RutSoil(k_0=K_0), speed=20.0, dt=1e-3)
    held = heldout_roads(4, jaxsus.iso_road("C", 20.0), 2, N_STEPS, 1e-3)
    m = jaxsus.simulate(jaxsus.Model(terrain=terrain, controller=tuned), held).metrics
    assert got["rms_body_acc"]["mean"] == pytest.approx(float(np.mean(m.rms_body_acc)),
                                                        rel=1e-10)
