"""The half car in tuning, sweeps, Monte Carlo and the comparison: each against an
independent computation (separate `simulate` runs, numpy, central finite differences).

Small and fast: one road shape (2 roads x 150 periods + the wheelbase), rigid ground,
the commands in-process.
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsus
from cli_check import assert_usage_error
from fd_check import assert_directional_derivative
from png_check import assert_drawn_png
from jaxsus import HalfCar, Model
from jaxsus.tuning import (CoupledSpace, PreviewSpace, VICSpace, default_space,
                           half_car_objective, train_roads, tune)
from jaxsus.tuning.optimise import _loss

DT = 1e-3
N_STEPS = 150  # periods
HC = HalfCar()
N_L = HC.delay_steps  # 169
RIGID = jaxsus.Rigid()


@pytest.fixture(scope="module")
def roads():
    return np.asarray(train_roads(5, 0, jaxsus.iso_road("C", HC.speed), 2, N_STEPS + N_L, DT))


def _sim(model, roads, names):
    return jaxsus.simulate(model, roads, metrics=names).metrics


# --- tuning --------------------------------------------------------------------------------

def test_half_car_loss_is_heave_plus_pitch_with_per_corner_constraints(roads):
    model = Model(vehicle=HC, terrain=RIGID, controller=jaxsus.VIC())
    obj = half_car_objective(rattle=0.01, margin_se=0.0)
    space = default_space(model)
    assert space.corners == 2 and space.size == 16
    u = jnp.asarray(space.from_controller(model.controller))
    _, terms = _loss(u, (jnp.asarray(roads),), model, space, obj)
    # independently: the two runs' metrics (all of them: the programs of the CLI's held-out
    # report below), and the loss written out in numpy
    m = jaxsus.simulate(model, roads).metrics
    p = jaxsus.simulate(Model(vehicle=HC, terrain=RIGID), roads).metrics
    rel = lambda k: np.asarray(getattr(m, k)) / np.asarray(getattr(p, k))  # noqa: E731
    want = np.mean(rel("rms_acc_cg")) + np.mean(rel("rms_acc_pitch"))
    assert float(terms["objective"]) == pytest.approx(want, rel=1e-10)
    tire = rel("rms_tire_defl").mean(axis=0)  # per corner (front, rear)
    assert float(terms["g_road_holding"]) == pytest.approx(tire.max() - 1.0, rel=1e-10)
    assert float(terms["rel_rms_tire_defl_rear"]) == pytest.approx(tire[1], rel=1e-10)
    peak = np.asarray(m.peak_susp_defl).max()
    assert float(terms["g_rattle"]) == pytest.approx(peak / 0.01 - 1.0, rel=1e-10)


def test_half_car_tuning_gradient_and_descent(roads):
    model = Model(vehicle=HC, terrain=RIGID, controller=jaxsus.VIC())
    obj = half_car_objective(constraints="penalty")
    space = default_space(model)
    r = (jnp.asarray(roads),)
    vg = jax.jit(jax.value_and_grad(lambda u: _loss(u, r, model, space, obj)[0]))
    u0 = jnp.asarray(space.from_controller(model.controller))
    f0, g = assert_directional_derivative(vg, u0, seed=0)
    # steps down the gradient lower the loss, and the corners' gains part ways
    u = u0
    for _ in range(2):
        u = u - 0.3 * g / jnp.linalg.norm(g)
        f1, g = vg(u)
    assert float(f1) < float(f0)
    vic = space.to_controller(u, model.controller)
    assert np.shape(vic.K_base) == (2,) and float(vic.K_base[0]) != float(vic.K_base[1])


def test_half_car_spaces_round_trip_and_keep_the_windows():
    # the per-corner preview law: the front previews 5 samples (its sensor), the rear N_L + 5
    hc = HalfCar(L=0.2)  # N_L = 10: small designs
    n_l = hc.delay_steps
    law = jaxsus.wheelbase_preview(hc, horizon=(n_l + 5) * DT, front_horizon=5 * DT)
    sp = PreviewSpace.for_preview(law)
    assert sp.corner_steps == (5, n_l + 5) and sp.size == 8 + n_l + 10
    u = np.random.default_rng(1).standard_normal(sp.size)
    back = sp.to_controller(jnp.asarray(u), law)
    assert np.all(np.asarray(back.K_preview)[5:, 0] == 0)  # beyond the front's sensor
    np.testing.assert_allclose(sp.from_controller(back), u, rtol=1e-12)
    coupled = jaxsus.half_car_preview_lqr(hc, front_horizon=3 * DT).controller()
    cs = CoupledSpace.for_coupled(coupled)
    assert cs.size == 16 + 2 * (n_l + 3)
    np.testing.assert_allclose(np.asarray(cs.to_controller(
        jnp.asarray(cs.from_controller(coupled)), coupled).K_road), coupled.K_road, rtol=1e-12)
    # shared VIC gains: one set, M_base at least both corners' sprung masses
    hc = HalfCar(l_f=1.633, l_r=1.745)
    sp = VICSpace.for_vic(jaxsus.VIC(), hc.m_s, corners=1)
    assert sp.size == 8 and sp.lo[0] == pytest.approx(float(np.max(hc.m_s)))
    sp2 = VICSpace.for_vic(jaxsus.VIC(), hc.m_s, corners=2)
    assert sp2.lo[:2] == pytest.approx(tuple(np.asarray(hc.m_s)))


def test_tune_cli_half_car_writes_a_law_simulate_reads(tmp_path, capsys):
    from jaxsus.cli import main

    out = tmp_path / "t"
    assert main(["tune", "--vehicle", "half", "--terrain", "rigid", "--n-roads", "1",
                 "--duration", "0.15", "--steps", "1", "--n-heldout", "2",
                 "--heldout-duration", "0.15", "--heldout-every", "0", "--out", str(out),
                 "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "heave acc/passive" in text and "vic_tuned" in text
    rep = json.loads((out / "heldout.json").read_text())
    vic = jaxsus.VIC.from_json(str(out / "vic_tuned.json"))
    assert np.shape(vic.K_base) == (2,)  # per corner, read back
    held = jaxsus.tuning.heldout_roads(0, jaxsus.iso_road("C", 20.0), 2, N_STEPS + N_L, DT)
    m = jaxsus.simulate(Model(vehicle=HC, terrain=RIGID, controller=vic), held).metrics
    got = rep["scenarios"][0]["controllers"]["vic_tuned"]
    assert got["rms_acc_cg"]["mean"] == pytest.approx(float(np.mean(m.rms_acc_cg)), rel=1e-12)
    assert got["rms_tire_defl_rear"]["mean"] == pytest.approx(
        float(np.mean(np.asarray(m.rms_tire_defl)[:, 1])), rel=1e-12)
    assert rep["settings"]["body_weights"] == [1.0, 1.0]


# --- sweep ------------------------------------------------------------------------------

def test_sweep_half_car_mass_and_wheelbase_against_simulate(roads):
    from jaxsus.sweep import sweep

    r = roads[:1]
    model = Model(vehicle=HC, terrain=RIGID)
    res = sweep(model, r, "vehicle.M", [800.0, 900.0], devices=None)
    # the reference runs on both roads with every metric (passive's program of the tests
    # above), its first road compared
    f = lambda M: jaxsus.simulate(Model(vehicle=HalfCar(M=M), terrain=RIGID),  # noqa: E731
                                  roads).metrics
    for i, M in enumerate((800.0, 900.0)):
        m = f(M)
        assert res.metrics["rms_acc_cg"][i, 0] == pytest.approx(float(m.rms_acc_cg[0]),
                                                                rel=1e-12)
        np.testing.assert_allclose(res.metrics["rms_tire_defl"][i], m.rms_tire_defl[:1],
                                   rtol=1e-12)
    h = 0.5
    fd = (float(f(800.0 + h).rms_acc_cg[0]) - float(f(800.0 - h).rms_acc_cg[0])) / (2 * h)
    assert res.gradient["rms_acc_cg"][0, 0] == pytest.approx(fd, rel=1e-5)
    # the wheelbase: static, one run per value on the same periods, no derivative
    res = sweep(model, r, "vehicle.L", [3.0], devices=None)
    n_max = N_L  # the unswept car's (3.378 m) is the longest: every run on its periods
    for i, L in enumerate((3.0,)):
        hc = HalfCar(L=L)
        m = _sim(Model(vehicle=hc, terrain=RIGID), r[:, :r.shape[1] - n_max + hc.delay_steps],
                 ("rms_acc_pitch",))
        assert res.metrics["rms_acc_pitch"][i, 0] == pytest.approx(float(m.rms_acc_pitch[0]),
                                                                   rel=1e-12)
    assert np.all(np.isnan(res.gradient["rms_acc_pitch"]))
    assert res.info["n_steps"] == r.shape[1] - n_max


# --- Monte Carlo and the comparison ----------------------------------------------------

def test_montecarlo_half_car_equals_simulate_on_the_same_roads():
    from jaxsus.montecarlo import montecarlo

    res = montecarlo(["C"], [25.0], ["rigid"], ["passive"], n_roads=2, duration=0.1, seed=3,
                     vehicle=HC, progress=False, segment=40, devices=None)
    hc = HalfCar(speed=25.0)  # the half car at the row's speed: N_L = 135
    roads = jaxsus.generate_roads(3, jaxsus.iso_road("C", 25.0), 2, 100 + hc.delay_steps, DT)
    want = jaxsus.simulate(Model(vehicle=hc, terrain=RIGID), roads).metrics
    got = res.metrics["C", 25.0, "rigid", "passive"]
    for k in ("rms_acc_cg", "rms_acc_pitch", "rms_body_acc", "peak_susp_defl"):
        np.testing.assert_allclose(got[k], np.asarray(getattr(want, k)), rtol=1e-10)
    row = res.rows[0]
    assert row["mean"]["rms_body_acc_rear"] == pytest.approx(
        float(np.mean(np.asarray(want.rms_body_acc)[:, 1])), rel=1e-10)
    assert "N_L = 135" in res.config["vehicle"]


def test_compare_half_car_equals_simulate(tmp_path, capsys):
    from jaxsus.cli import main

    assert main(["compare", "--vehicle", "half", "--n-roads", "1", "--duration", "0.1",
                 "--out-dir", str(tmp_path)]) == 0
    assert "rms_acc_pitch" in capsys.readouterr().out
    obj = json.loads((tmp_path / "compare.json").read_text())
    roads = jaxsus.generate_roads(0, jaxsus.iso_road("C", 20.0), 1, 100 + N_L, DT)
    soil = jaxsus.get_soil(jaxsus.DEFAULT_SOIL)
    m = jaxsus.simulate(Model(vehicle=HC, terrain=soil, controller=jaxsus.LQR.design(HC)),
                        roads, trajectory=True).metrics  # the comparison's program: cached
    got = obj["metrics"]["soft"]["lqr"]
    assert got["rms_acc_cg"] == pytest.approx(np.asarray(m.rms_acc_cg).tolist(), rel=1e-12)
    assert got["rms_susp_defl_front"] == pytest.approx(
        np.asarray(m.rms_susp_defl)[:, 0].tolist(), rel=1e-12)
    assert set(obj["peak_susp_defl"]["soft"]["vic"]) == {"front", "rear"}
    # the figure: heave, pitch and both corners per terrain, the three laws' colours
    from jaxsus._plots import CONTROLLER_COLORS

    assert_drawn_png(tmp_path / "compare.png", figsize=(12, 14), dpi=110,
                     colours=[CONTROLLER_COLORS[c] for c in ("passive", "lqr", "vic")])
    assert obj["config"]["arms_m"] == pytest.approx([HC.wheelbase_eff / 2] * 2, rel=1e-12)


# --- bad input ----------------------------------------------------------------------------

BAD = [
    ("tune --vehicle half --speeds 10 20 --out {out}", "tunes at one speed"),
    ("tune --vehicle half --controller mlp --out {out}", "does not run on the half car"),
    ("tune --controller coupled --out {out}", "--controller coupled needs --vehicle half"),
    ("tune --controller wheelbase --out {out}", "--controller wheelbase needs --vehicle half"),
    ("tune --body-weights 1 1 --out {out}", "--body-weights applies to --vehicle half only"),
    ("tune --shared-gains --out {out}", "--shared-gains applies to --vehicle half only"),
    ("tune --vehicle half --controller preview --shared-gains --out {out}",
     "--shared-gains applies to --controller vic only"),
    ("tune --vehicle half --body-weights 0 0 --out {out}", "must not all be 0"),
    ("tune --vehicle lorry --out {out}", "--vehicle must be quarter, half or"),
    ("sweep --vehicle half --param vehicle.m_s --values 400 --out {out}",
     "does not apply to the half car"),
    ("sweep --param vehicle.M --values 800 --out {out}", "does not apply to the quarter car"),
    ("montecarlo --controllers coupled", "needs the half car"),
    ("compare --vehicle lorry --out-dir {out}", "--vehicle must be quarter, half or"),
]


@pytest.mark.parametrize("argv,match", BAD, ids=[a for a, _ in BAD])
def test_half_car_bad_input(capsys, tmp_path, monkeypatch, argv, match):
    monkeypatch.chdir(tmp_path)
    assert_usage_error(capsys, [a.format(out=tmp_path / "out") for a in argv.split()],
                       tmp_path, match)


def test_library_refuses_a_road_at_another_speed():
    model = Model(vehicle=HC, controller=jaxsus.VIC())
    with pytest.raises(jaxsus.JaxsusError, match="every road must be at that speed"):
        tune(model, jaxsus.iso_road("C", 10.0), n_roads=1, n_steps=10, steps=1,
             progress=False)
    with pytest.raises(jaxsus.JaxsusError, match="needs a VIC, a ModalVIC, a Preview law"):
        default_space(Model(vehicle=HC, controller=jaxsus.LQR.design(HC)))
