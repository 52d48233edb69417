"""The half car's front and rear wheels on the rut soil (experiments/rut_front_rear.py): the
rear arc's small-frequency damper against its closed form (a library test), and the
experiment's quick run against separate library calls on the same inputs (marked scripts).
"""

from __future__ import annotations

import json
import os

import jax.numpy as jnp
import numpy as np
import pytest

import jaxsus as js
from jaxsus import frf
from jaxsus.multipass import multipass
from test_experiments import _run  # the scripts' runner

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.parametrize("speed", [2.0, 20.0])
def test_rear_arc_damper_closed_form(speed):
    """Im K_soil(i w) / w of the linearised rut soil tends, as w x_r / v -> 0, to the rear
    arc's hereditary damper b (k_u - n k_w z1^(n-1)) x_r^2 / (2 v) with x_r^2 = D p0 / k_u,
    i.e. b D p0 / (2 v) (1 - n k_w z1^(n-1) / k_u), p0 = k_w z1^n at the steady first
    pass's sinkage z1 (`steady_sinkage`), k_u and k_w from the `RutSoil`. It is within 1 %
    of b D p0 / (2 v) for the default soil, and smaller at finite frequency."""
    rut, veh = js.RutSoil(), js.Vehicle()
    b, D, n = float(veh.tire.width), float(veh.tire.diameter), float(rut.soil.n)
    z1 = float(js.steady_sinkage(rut, veh.tire, veh.static_load, 0.0))  # the steady first pass
    k_w = float(rut.column_modulus(veh.tire.width))
    k_u = float(rut.unloading_stiffness(z1, veh.tire.width))
    p0 = k_w * z1 ** n
    closed = b * D * p0 / (2 * speed)
    exact = closed * (1 - n * k_w * z1 ** (n - 1) / k_u)
    K = frf.linearise(js.Model(terrain=js.RutTerrain(rut=rut, speed=speed, dt=1e-3))).soil
    x_r = np.sqrt(D * p0 / k_u)
    assert float(K.x_r) == pytest.approx(x_r, rel=1e-9)
    w = 1e-4 * speed / x_r  # w x_r / v = 1e-4: the damper's error is of that relative order
    c = float(jnp.imag(K(1j * w))) / w
    assert c == pytest.approx(exact, rel=1e-6)
    assert c == pytest.approx(closed, rel=1e-2)
    w_hi = 1.0 * speed / x_r  # w x_r / v = a = 1: the damper scales by 2 (1 - cos a) / a^2
    assert float(jnp.imag(K(1j * w_hi))) / w_hi < 0.95 * c


@pytest.mark.scripts
def test_rut_front_rear_quick(tmp_path):
    """The quick run writes its files; its rut numbers equal `simulate`'s on the same roads,
    its steady values `multipass`'s, its static sinkage the soil bin's, its c_eq the
    closed form's."""
    from png_check import assert_drawn_png

    out = str(tmp_path)
    _run("rut_front_rear.py", "--quick", "--out", out)  # the experiment tests' runner
    with open(os.path.join(out, "rut_front_rear_quick.json")) as fh:
        res = json.load(fh)
    md = open(os.path.join(out, "rut_front_rear_quick.md")).read()
    assert "rut_front_rear.py --quick" in md and "| rut_depth [mm] |" in md
    assert_drawn_png(os.path.join(out, "rut_front_rear_quick.png"), figsize=(16, 8), dpi=100,
                     colours=("tab:blue", "tab:orange", "tab:red"))

    hc = js.HalfCar()
    n = js.n_steps_for(res["duration_s"], hc.dt) + hc.delay_steps
    roads = js.generate_roads(res["seed"], js.iso_road("C", hc.speed), res["n_roads"], n,
                              hc.dt)
    model = js.Model(vehicle=hc, terrain=js.RutTerrain(js.RutSoil(), speed=20.0, dt=1e-3))
    m = js.simulate(model, roads, metrics=("rut_depth", "compaction_resistance",
                                           "mean_sink")).metrics
    run = res["runs"]["passive/rut"]
    for k in ("rut_depth", "compaction_resistance", "mean_sink"):
        np.testing.assert_allclose(run["per_road"][k], np.asarray(getattr(m, k)), rtol=1e-10)
        np.testing.assert_allclose(run[k]["mean"], np.asarray(getattr(m, k)).mean(axis=0),
                                   rtol=1e-10)
    # the rigid run is its own reference: no attitude relative to itself
    assert np.all(np.asarray(res["runs"]["passive/rigid"]["per_road"]["pitch_attitude"]) == 0)

    W = float(hc.static_load[0])
    rut = js.RutSoil()
    two = multipass(rut, hc.corner(0).tire, W, 2).passes
    st = res["steady"]
    assert st["front"]["R_c_n"][1] == pytest.approx(two[0].compaction_resistance_n, rel=1e-9)
    assert st["rear"]["R_c_n"][1] == pytest.approx(two[1].compaction_resistance_n, rel=1e-9)
    for s, k in ((-1, 0), (1, 2)):
        p = multipass(rut, hc.corner(0).tire, W * (1 + 0.1 * s), 1).passes[0]
        assert st["front"]["R_c_n"][k] == pytest.approx(p.compaction_resistance_n, rel=1e-9)
    # the simulator starts each wheel on the soil bin's steady passes
    np.testing.assert_allclose(run["static_sinkage_m"], [two[0].sinkage_m, two[1].sinkage_m],
                               rtol=1e-9)
    assert run["static_pitch_rad"] == pytest.approx(
        (two[1].sinkage_m - two[0].sinkage_m) / float(hc.l_f_eff + hc.l_r_eff), rel=1e-9)
    # the attitude's sign and size: on a flat road the simulated body pitch (nose up, from the
    # corners' body displacements) is the soil bin's sinkage difference over the wheelbase
    flat = js.simulate(model, np.zeros((1, hc.delay_steps + 20)), trajectory=True).trajectory
    z_s = np.asarray(flat.z_s)[0]
    np.testing.assert_allclose((z_s[:, 0] - z_s[:, 1]) / float(hc.l_f_eff + hc.l_r_eff),
                               run["static_pitch_rad"], rtol=1e-9)
    # the compaction rows are the runs' numbers
    c = res["compaction"]["passive"]
    assert c["front"]["dynamic_n"] == pytest.approx(
        float(np.mean(np.asarray(m.compaction_resistance)[:, 0])), rel=1e-10)
    # study 3: c_eq against b D p0 / (2 v), p0 at the first pass
    b, D = float(hc.corner(0).tire.width), float(hc.corner(0).tire.diameter)
    p0 = float(rut.column_modulus(b)) * two[0].sinkage_m ** float(rut.soil.n)
    for row in res["damping"]:
        closed = b * D * p0 / (2 * row["speed_m_s"])
        assert row["c_closed_n_s_per_m"] == pytest.approx(closed, rel=1e-9)
        assert row["c_low_n_s_per_m"] == pytest.approx(closed, rel=1e-2)
