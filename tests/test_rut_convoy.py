"""Convoys on the rut soil (`jaxsus.Convoy`): vehicles in line, each rolling in the rut of the
one ahead, in one scan. Checked against independent runs: one vehicle against the vehicle
alone, flat-road convoys against the steady soil bin's passes (`jaxsus.multipass`), a
quarter-car convoy on rough roads against the decoupled half car (whose rear wheel meets
the front's rut through its own, separately written ring), memory off against the
memoryless model on each vehicle's delayed road, the CLI against the library; refusals.

Small: 2 roads x 0.3 s, passive, one metric selection per vehicle model, so each compiled
program serves several tests: the CLI's runs (on all devices, `METRICS`, CLI_STEPS samples) are
the same programs as the library's one vehicle, its two-vehicle convoy (a wheelbase apart, as
the one that is the decoupled half car) and the forward runs of the finite difference in k_0.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from cli_check import assert_usage_error

import jaxsus
from jaxsus.cli import main

N_STEPS = 300  # 0.3 s at 1 ms
METRICS = ("rms_body_acc", "rms_susp_defl", "rms_tire_defl", "mean_sink", "rms_dyn_sink",
           "damper_power", "rut_depth", "compaction_resistance", "compaction_power",
           "vertical_hysteresis_power")
HALF_METRICS = METRICS + ("rms_acc_cg", "rms_acc_pitch")
N_L = jaxsus.HalfCar().delay_steps  # 169 at 20 m/s, 1 ms
GAP = jaxsus.HalfCar().wheelbase_eff  # 3.38 m: a convoy's vehicles N_L samples apart
CLI_STEPS = N_STEPS + N_L  # the samples of the CLI's road: the GAP's N_L and N_STEPS
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _run(model, roads, metrics=METRICS, devices=None):
    return jaxsus.simulate(model, roads, metrics=metrics, devices=devices).metrics


@pytest.fixture(scope="module")
def long_roads():
    """2 ISO C roads at 20 m/s, long enough for every convoy here (a road's first samples do
    not depend on its length)."""
    return np.asarray(jaxsus.generate_roads(11, jaxsus.iso_road("C", 20.0), 2,
                                            N_STEPS + 500, 1e-3, dtype=np.float64))


@pytest.fixture(scope="module")
def passes():
    """The steady soil bin's first four passes at the quarter car's static load."""
    car = jaxsus.Vehicle()
    return jaxsus.multipass.multipass(jaxsus.RutTerrain().rut, car.tire,
                                      float(car.static_load), 4).passes


def test_one_vehicle_is_the_vehicle_alone(long_roads):
    """On the CLI's roads and devices: the vehicle alone is the CLI's one-vehicle program."""
    roads = long_roads[:, :CLI_STEPS]
    alone = _run(jaxsus.Model(terrain=jaxsus.RutTerrain()), roads, devices="auto")
    one = _run(jaxsus.Model(vehicle=jaxsus.Convoy(jaxsus.Vehicle(), n=1),
                            terrain=jaxsus.RutTerrain()), roads, devices="auto")
    for k in METRICS:
        v = np.asarray(getattr(one, k))
        assert v.shape == (2, 1), k
        np.testing.assert_allclose(v[:, 0], getattr(alone, k), rtol=1e-12, atol=1e-300,
                                   err_msg=k)


def test_a_quarter_car_convoy_on_flat_ground_is_the_multipass(passes):
    """Vehicle k of three rolls in the steady rut of k - 1: the soil bin's pass k + 1."""
    cv = jaxsus.Convoy(jaxsus.Vehicle(), n=3, gap=1.0)
    m = _run(jaxsus.Model(vehicle=cv, terrain=jaxsus.RutTerrain()),
             np.zeros((1, N_STEPS + cv.delay_steps)))
    assert cv.delay_steps == 2 * 50  # round(1 m / 20 mm) samples between the vehicles
    for k in range(3):
        p = passes[k]
        np.testing.assert_allclose(m.mean_sink[0, k], p.sinkage_m, rtol=1e-9)
        np.testing.assert_allclose(m.compaction_resistance[0, k], p.compaction_resistance_n,
                                   rtol=1e-9)
        np.testing.assert_allclose(m.rut_depth[0, k], p.rut_depth_m, rtol=1e-9)
    assert np.all(np.asarray(m.rms_body_acc) < 1e-8)
    assert np.all(np.diff(np.asarray(m.mean_sink[0])) > 2e-3)  # each deeper than the last


def test_a_half_car_convoy_on_flat_ground_is_passes_one_to_four(passes):
    cv = jaxsus.Convoy(jaxsus.HalfCar(), n=2, gap=2.0)
    assert cv.spacing_steps == 100 + N_L and cv.delay_steps == 100 + 2 * N_L
    m = _run(jaxsus.Model(vehicle=cv, terrain=jaxsus.RutTerrain()),
             np.zeros((1, N_STEPS + cv.delay_steps)), HALF_METRICS)
    assert np.shape(m.mean_sink) == (1, 2, 2) and np.shape(m.rms_acc_cg) == (1, 2)
    want = np.asarray([[p.sinkage_m for p in passes[:2]], [p.sinkage_m for p in passes[2:]]])
    np.testing.assert_allclose(m.mean_sink[0], want, rtol=1e-9)
    want = [[p.compaction_resistance_n for p in passes[:2]],
            [p.compaction_resistance_n for p in passes[2:]]]
    np.testing.assert_allclose(m.compaction_resistance[0], want, rtol=1e-9)
    assert np.all(np.asarray(m.rms_acc_cg) < 1e-8)


def test_a_quarter_car_convoy_is_the_decoupled_half_car(long_roads):
    """On rough roads, memory on: two quarter cars a wheelbase apart are the half car of
    dynamic index 1 (its corners' body motions decouple, each corner the quarter car): the
    lead the front corner, the follower the rear corner in the front's rut. The half car
    passes the cells within one sub-step through its own ring; the convoy once a period
    through the inlets, so this checks the convoy's cell passing and road offsets."""
    car = jaxsus.HalfCar()
    car = jaxsus.HalfCar(I_y=float(car.M * car.l_f_eff * car.l_r_eff))
    roads = long_roads[:, :N_STEPS + N_L]
    half = _run(jaxsus.Model(vehicle=car, terrain=jaxsus.RutTerrain()), roads, HALF_METRICS)
    cv = jaxsus.Convoy(jaxsus.Vehicle(), n=2, gap=car.wheelbase_eff)
    assert cv.delay_steps == N_L and car.wheelbase_eff == GAP and roads.shape[1] == CLI_STEPS
    # on all devices: the CLI test's program (results do not depend on it)
    convoy = _run(jaxsus.Model(vehicle=cv, terrain=jaxsus.RutTerrain()), roads, devices="auto")
    for k in METRICS:
        np.testing.assert_allclose(getattr(convoy, k), getattr(half, k), rtol=1e-9, err_msg=k)
    # the follower meets the lead's rut: deeper, with less compaction work per metre
    assert np.all(convoy.mean_sink[:, 1] > convoy.mean_sink[:, 0] + 5e-3)


def test_memory_off_every_vehicle_is_the_memoryless_model_on_its_road(long_roads):
    cv = jaxsus.Convoy(jaxsus.HalfCar(), n=2, gap=3.0)
    roads = long_roads[:, :N_STEPS + cv.delay_steps]
    off = _run(jaxsus.Model(vehicle=cv, terrain=jaxsus.RutTerrain(memory=False)), roads,
               jaxsus.CORE_METRICS)
    memoryless = jaxsus.Model(vehicle=jaxsus.HalfCar(), terrain=jaxsus.get_soil(), substeps=4)
    for k, o in enumerate(cv.offsets):
        own = _run(memoryless, roads[:, o:o + N_STEPS + N_L], jaxsus.CORE_METRICS)
        for name in ("rms_body_acc", "rms_susp_defl", "rms_tire_defl"):
            np.testing.assert_allclose(np.asarray(getattr(off, name))[:, k],
                                       getattr(own, name), rtol=1e-12, err_msg=name)


def test_the_library_refuses_bad_convoys():
    rut = jaxsus.RutTerrain()
    for kwargs, match in [({"n": 0}, r"convoy.n must be an integer in \[1, inf\)"),
                          ({"n": 1.5}, r"convoy.n must be an integer"),
                          ({"gap": 0.0}, r"convoy.gap must be in \(0, inf\) m"),
                          ({"gap": -2.0}, r"convoy.gap must be in \(0, inf\) m")]:
        with pytest.raises(jaxsus.JaxsusError, match=match):
            jaxsus.Convoy(jaxsus.Vehicle(), **kwargs)
    with pytest.raises(jaxsus.JaxsusError, match=r"convoy.gap must be in \[0.44, inf\) m"):
        jaxsus.Model(vehicle=jaxsus.Convoy(jaxsus.Vehicle(), gap=0.4), terrain=rut)
    jaxsus.Model(vehicle=jaxsus.Convoy(jaxsus.Vehicle(), gap=0.44), terrain=rut)  # the least
    with pytest.raises(jaxsus.JaxsusError, match="a Convoy runs on the rut soil"):
        jaxsus.Model(vehicle=jaxsus.Convoy(jaxsus.Vehicle()), terrain=jaxsus.get_soil())
    with pytest.raises(jaxsus.JaxsusError, match="must be the rut terrain's"):
        jaxsus.Model(vehicle=jaxsus.Convoy(jaxsus.Vehicle(), speed=15.0), terrain=rut)
    with pytest.raises(jaxsus.JaxsusError, match="convoy.vehicle must be"):
        jaxsus.Convoy("half")


def test_the_one_vehicle_studies_refuse_a_convoy():
    """Tuning, sweeps, the FRF, Monte Carlo and the comparison run one vehicle per road: a
    convoy is refused in one line naming the function, before anything is computed."""
    from jaxsus.frf import linearise
    from jaxsus.montecarlo import montecarlo
    from jaxsus.paper.compare import run_compare
    from jaxsus.sweep import sweep
    from jaxsus.tuning import cma_es, random_search, tune

    convoy = jaxsus.Convoy(jaxsus.Vehicle())
    model = jaxsus.Model(vehicle=convoy, terrain=jaxsus.RutTerrain(),
                         controller=jaxsus.VIC())
    road = jaxsus.iso_road("C")
    calls = {"tune": lambda: tune(model, road, steps=1, progress=False),
             "cma_es": lambda: cma_es(model, road, generations=1, progress=False),
             "random_search": lambda: random_search(model, road, evaluations=1,
                                                    progress=False),
             "sweep": lambda: sweep(model, np.zeros((1, 100)), "vehicle.k_s", [2e4]),
             "frf.linearise": lambda: linearise(model),
             "montecarlo": lambda: montecarlo(
                 ["C"], [20.0], ["rut"], ["passive"], n_roads=1, duration=0.1, seed=0,
                 vehicle=convoy, progress=False),
             "run_compare": lambda: run_compare(n_roads=1, duration=0.1, vehicle=convoy,
                                                progress=False)}
    for what, call in calls.items():
        with pytest.raises(jaxsus.JaxsusError, match=f"^{what} runs one vehicle, not a Convoy"):
            call()


def _cli_json(capsys, argv):
    capsys.readouterr()
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert code == 0, err
    return json.loads(out)


def test_the_cli_convoy_is_the_library(capsys, tmp_path, long_roads):
    """`METRICS` on all devices, as the library calls of the other tests: one program each
    for the vehicle alone and the two-vehicle convoy serves the CLI and the library."""
    road = tmp_path / "road.npy"
    np.save(road, long_roads[:, :CLI_STEPS])
    base = ["simulate", "--road", road, "--terrain", "rut", "--metrics", ",".join(METRICS),
            "--json", "--no-progress"]
    d = _cli_json(capsys, base + ["--vehicles", "2", "--gap", repr(GAP)])
    assert d["convoy"]["vehicles"] == 2 and d["convoy"]["delay_steps"] == N_L
    cv = jaxsus.Convoy(jaxsus.Vehicle(), n=2, gap=GAP)
    lib = _run(jaxsus.Model(vehicle=cv, terrain=jaxsus.RutTerrain()), long_roads[:, :CLI_STEPS],
               devices="auto")
    for name in ("mean_sink", "compaction_resistance", "rms_body_acc"):
        for k in range(2):
            np.testing.assert_allclose(d[f"{name}_v{k + 1}"],
                                       np.asarray(getattr(lib, name))[:, k], rtol=1e-12)
    # the per-vehicle columns of --out, as the JSON's
    out = tmp_path / "m.csv"
    capsys.readouterr()
    assert main([str(a) for a in base[:-2]] + ["--no-progress", "--vehicles", "2", "--gap",
                                               repr(GAP), "--out", str(out)]) == 0
    header = out.read_text().splitlines()[0].split(",")
    assert header[0] == "road" and len(header) == 1 + len(METRICS) * 2
    cols = np.loadtxt(out, delimiter=",", skiprows=1)
    for name, unit in (("mean_sink", "m"), ("compaction_resistance", "N")):
        for v in ("v1", "v2"):
            i = header.index(f"{name}_{v} [{unit}]")
            np.testing.assert_array_equal(cols[:, i], d[f"{name}_{v}"])
    # one vehicle: today's run, number for number
    assert _cli_json(capsys, base + ["--vehicles", "1"]) == _cli_json(capsys, base)


@pytest.mark.parametrize("extra,match", [
    (["--vehicles", "2"], "--vehicles only applies to --terrain rut"),
    (["--terrain", "rut", "--vehicles", "0"], "--vehicles must be"),
    (["--terrain", "rut", "--vehicles", "2", "--gap", "0.1"], "--gap must be in [0.44, inf) m"),
    (["--terrain", "rut", "--gap", "3"], "--gap only applies to --vehicles"),
])
def test_the_cli_refuses_bad_convoys(capsys, tmp_path, extra, match):
    road = tmp_path / "road.npy"
    np.save(road, np.zeros((1, 400)))
    assert_usage_error(capsys, ["simulate", "--road", road, *extra], tmp_path, match)


@pytest.mark.scripts
def test_the_convoy_study_quick_run(tmp_path):
    """`experiments/rut_convoy.py --quick` writes its JSON, table and figure."""
    from png_check import assert_drawn_png

    out = tmp_path / "out"
    r = subprocess.run([sys.executable, os.path.join(ROOT, "experiments", "rut_convoy.py"),
                        "--quick", "--out", str(out)], capture_output=True, text=True,
                       timeout=600, env={**os.environ, "PYTHONPATH": ROOT})
    assert r.returncode == 0, r.stderr[-3000:]
    d = json.loads((out / "rut_convoy_quick.json").read_text())
    rows = d["vehicles"]
    assert [r["vehicle"] for r in rows] == list(range(1, len(rows) + 1))
    # the steady passes are the soil bin's, and each vehicle sinks deeper than the one ahead
    car = jaxsus.Vehicle()
    bin_ = jaxsus.multipass.multipass(jaxsus.RutTerrain().rut, car.tire,
                                      float(car.static_load), 2 * len(rows)).passes
    for k, r in enumerate(rows):
        for c, i in (("front", 2 * k), ("rear", 2 * k + 1)):
            assert r["steady"][c]["sinkage_m"] == pytest.approx(bin_[i].sinkage_m, rel=1e-12)
    sink = [r["mean_sink_m"][c] for r in rows for c in ("front", "rear")]
    assert all(b > a for a, b in zip(sink, sink[1:], strict=False))
    assert (out / "rut_convoy_quick.md").read_text().count("|") > 10
    assert_drawn_png(str(out / "rut_convoy_quick.png"), figsize=(13, 4), dpi=110,
                     colours=("tab:blue", "tab:red", "tab:orange"))


def test_the_derivative_in_k0_through_the_convoy_is_the_finite_difference(long_roads):
    """Forward mode through the convoy (the rut passed from the lead to the follower carries
    its tangent) against central differences of the forward run. A small step: the
    follower's response has kinks (a cell of the lead's rut whose past maximum the follower
    just reaches or not); at a 1 m gap one lay within 1e-5 k_0 of the default. At this gap
    (GAP) the difference agrees to 2e-8 at 1e-6 k_0. The forward runs on all devices: the
    CLI test's program."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    cv = jaxsus.Convoy(jaxsus.Vehicle(), n=2, gap=GAP)
    model = jaxsus.Model(vehicle=cv, terrain=jaxsus.RutTerrain())
    roads = long_roads[:, :N_STEPS + cv.delay_steps]
    assert roads.shape[1] == CLI_STEPS
    names = ("compaction_resistance", "mean_sink")

    def f(k_0, devices=None):
        m = _run(eqx.tree_at(lambda m: m.terrain.rut.k_0, model, k_0), roads, METRICS, devices)
        return tuple(getattr(m, k) for k in names)

    k_0 = jnp.asarray(float(model.terrain.rut.k_0))
    _, tangent = jax.jvp(f, (k_0,), (jnp.ones(()),))
    h = 1e-6 * float(k_0)
    plus, minus = f(k_0 + h, "auto"), f(k_0 - h, "auto")
    for k, t, a, b in zip(names, tangent, plus, minus, strict=True):
        fd = (np.asarray(a) - np.asarray(b)) / (2 * h)
        np.testing.assert_allclose(t, fd, rtol=1e-6, err_msg=k)
        assert np.all(np.abs(fd[:, 1]) > 0)  # the follower's too
