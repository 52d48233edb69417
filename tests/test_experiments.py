"""The preview experiments (docs/tuning.md) in --quick mode: each script runs, writes its outputs,
and its numbers agree with an independent computation where one exists.

Each script runs in its own process (it configures JAX before JAX starts, as the CLI
does), at tiny sizes.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
pytestmark = pytest.mark.scripts  # make scripts-smoke (CI), not make test


def _run(script: str, *args: str, timeout: float = 900) -> str:
    env = {**os.environ, "PYTHONPATH": ROOT}
    r = subprocess.run([sys.executable, os.path.join(ROOT, "experiments", script), *args],
                       capture_output=True, text=True, timeout=timeout, env=env, cwd=ROOT)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    return r.stdout


@pytest.mark.parametrize("script", ["preview_worth.py", "preview_soft.py",
                                    "preview_figure.py", "preview_vs_analytic.py"])
def test_help(script):
    env = {**os.environ, "PYTHONPATH": ROOT}
    r = subprocess.run([sys.executable, os.path.join(ROOT, "experiments", script), "--help"],
                       capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0 and "--quick" in r.stdout, r.stderr


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    return str(tmp_path_factory.mktemp("experiments_out"))


def test_preview_worth_quick_matches_scipy(out):
    """Horizon 0: the closed-form cost is sigma_w^2 P[-1, -1] with P from scipy's discrete
    Riccati solver on the augmented matrices (not jaxsus's doubling solver); preview never
    raises the optimal cost; the noise-free simulated costs are finite and positive."""
    from scipy.linalg import solve_discrete_are

    import jaxsus as js
    from jaxsus.controllers.preview import preview_system

    _run("preview_worth.py", "--quick", "--weights", "comfort", "--out", out)
    with open(os.path.join(out, "preview_worth_quick.json")) as fh:
        data = json.load(fh)
    r = data["results"]["comfort"]
    q = r["weights"]
    A, B, Q, R, S = preview_system(js.Vehicle(), *q, 0, 1e-3)
    P = solve_discrete_are(A, B, Q, R, s=S)
    road = js.iso_road("C", 20.0)  # the OU step, from the road's own parameters
    a = 2 * math.pi * float(road.f_min)
    phi = math.exp(-a * 1e-3)
    var_w = float(road.sigma) ** 2 * (1 - phi**2) / (2 * a)
    assert r["closed_form"][0] == pytest.approx(var_w * P[-1, -1], rel=1e-8)
    assert np.all(np.diff(r["closed_form"]) <= 1e-12)
    assert all(np.isfinite(v) and v > 0 for v in r["simulated"]["0"])
    assert set(r["simulated"]) == {"0", "0.001"}
    for ext in ("md", "png"):
        assert os.path.getsize(os.path.join(out, f"preview_worth_quick.{ext}")) > 0


def test_preview_soft_quick(out):
    """Experiment 3 at tiny sizes: the grid, one tuned law, the table's verdict columns;
    the grid's best LQR is within both constraints on the same held-out roads."""
    _run("preview_soft.py", "--quick", "--laws", "preview", "--out", out)
    with open(os.path.join(out, "preview_soft_quick.json")) as fh:
        res = json.load(fh)
    assert len(res["lqr_grid"]) >= 1 and res["target_rel_acc"] == 0.30
    best = res["lqr_best"]
    if best is not None:
        assert best["rel_tire"] <= 1.0 and best["max_peak_m"] <= 0.075
        assert res["lqr_weights_used"] == [best["q2_over_q1"], best["q3_over_q1"]]
    run = res["runs"]["preview"]
    assert len(run["tuned_K_preview"]) == len(run["analytic_K_preview"]) == 10
    assert os.path.exists(os.path.join(out, "preview_soft_quick", "preview",
                                       "preview_tuned.json"))
    md = open(os.path.join(out, "preview_soft_quick.md")).read()
    assert "against target 30 %" in md and "linear preview law" in md


def test_preview_figure_quick(out):
    """Experiment 5 draws what the others wrote (here: the two quick runs above)."""
    from png_check import assert_drawn_png

    _run("preview_figure.py", "--quick", "--out", out)
    # drawn, with the tuned kernels in C3 (its width grows with the soft runs it finds)
    assert_drawn_png(os.path.join(out, "preview_figure_quick.png"), colours=("C3",))


def test_preview_vs_analytic_quick_stem(out):
    """The second weight set's outputs go under their own stem; the start (no preview)
    costs more than the analytic law on the same held-out roads."""
    _run("preview_vs_analytic.py", "--quick", "--budget", "2", "--weights", "road_holding",
         "--stem", "pva_rh", "--out", out)
    with open(os.path.join(out, "pva_rh_quick.json")) as fh:
        r = json.load(fh)["road_holding"]
    assert r["weights"] == [1.0, 268.0, 2.15e4]
    assert r["start_heldout"] > r["analytic_heldout"] > 0
    md = open(os.path.join(out, "pva_rh_quick.md")).read()
    assert "--stem pva_rh" in md


def test_tune_defaults_quick(out):
    """The default-run table: one row per run, its numbers those of the run's own
    heldout.json, and the tuned preview law it reports is the file the run wrote, scored
    again here with `simulate` on the same held-out roads."""
    import jaxsus as js
    from jaxsus.tuning import heldout_roads

    _run("tune_defaults.py", "--quick", "--out", out)
    with open(os.path.join(out, "tune_defaults_quick.json")) as fh:
        rows = json.load(fh)
    assert list(rows) == ["preview", "vic", "vic_penalty"]  # --quick's three runs
    assert rows["preview"]["target"] == 0.30 and rows["vic"]["target"] is None
    folder = os.path.join(out, "tune_defaults_quick", "preview")
    law = js.Preview.from_json(os.path.join(folder, "preview_tuned.json"))
    soil = js.get_soil("sandy_loam_15")
    roads = heldout_roads(0, js.iso_road("C", 20.0), 2, 200, 1e-3)
    m = js.simulate(js.Model(terrain=soil, controller=law), roads).metrics
    p = js.simulate(js.Model(terrain=soil), roads).metrics
    rel = float(np.mean(np.asarray(m.rms_body_acc) / np.asarray(p.rms_body_acc)))
    assert rows["preview"]["rms_body_acc_rel"] == pytest.approx(rel, rel=1e-9)
    md = open(os.path.join(out, "tune_defaults_quick.md")).read()
    assert md.count("| `jaxsus tune") == 2 and "| 0.2 s | 204 |" in md
    cons = open(os.path.join(out, "tune_defaults_quick_constraints.md")).read()
    assert "fixed penalty" in cons and cons.count("holds") + cons.count("violated") == 4


def test_half_car_speed_quick_nulls_are_the_closed_form(out):
    """The speed table's nulls, read off the linearised half car on a uniform grid, are the
    wheelbase filter's closed form (k + 1/2) v / L_eff (heave) and k v / L_eff (pitch),
    L_eff = round(L / (v dt)) v dt written out here, to half the grid's step."""
    from png_check import assert_drawn_png

    _run("half_car_speed.py", "--quick", "--out", out)
    with open(os.path.join(out, "half_car_speed_quick.json")) as fh:
        res = json.load(fh)
    df, f_max = res["df_hz"], res["f_max_hz"]
    assert set(res["speeds"]) == {"10", "30"}
    for v, e in res["speeds"].items():
        v = float(v)
        n_l = round(3.378 / (v * 1e-3))
        L_eff = n_l * v * 1e-3
        assert e["delay_steps"] == n_l and e["wheelbase_eff_m"] == pytest.approx(L_eff)
        for name, offset in (("heave", 0.5), ("pitch", 0.0)):
            want = [(k + offset) * v / L_eff for k in range(1 - round(2 * offset), 50)]
            want = [x for x in want if x < f_max]
            got = e[f"{name}_nulls_hz"]
            assert len(got) == len(want) >= 2, (v, name, got, want)
            np.testing.assert_allclose(got, want, atol=df / 2 + 1e-9)
    md = open(os.path.join(out, "half_car_speed_quick.md")).read()
    assert md.count("| 10 m/s | 338 | 3.380 m |") == 1 and "| 30 m/s | 113 | 3.390 m |" in md
    assert_drawn_png(os.path.join(out, "half_car_speed_quick.png"), figsize=(10, 6), dpi=110,
                     colours=("tab:blue", "tab:orange"))


def test_half_car_wheelbase_quick(out):
    """Experiment 2 at tiny sizes: every law on both grounds; each tuned law's held-out
    numbers are those `jaxsus tune` reported for it on the same roads (its own scoring);
    the no-preview LQR's, a fresh design at the chosen weights simulated here; the chosen
    weights are the grid's best that keep both constraints."""
    import jaxsus as js
    from jaxsus.tuning import heldout_roads

    _run("half_car_wheelbase.py", "--quick", "--out", out)
    with open(os.path.join(out, "half_car_wheelbase_quick.json")) as fh:
        res = json.load(fh)
    assert set(res["terrains"]) == {"rigid", "soft"}
    for terr, r in res["terrains"].items():
        laws = r["laws"]
        tuned = {("coupled" if "coupled" in k else "wheelbase"): k for k in laws
                 if k.startswith("tuned")}
        assert len(tuned) == 2 and "coupled LQR, no preview" in laws
        for ctrl, name in tuned.items():
            with open(os.path.join(out, "half_car_wheelbase_quick", terr, ctrl,
                                   "heldout.json")) as fh:
                rep = json.load(fh)["scenarios"][0]["controllers"][f"{ctrl}_tuned"]
            assert laws[name]["rms_acc_cg"] == pytest.approx(rep["rms_acc_cg"]["mean"],
                                                             rel=1e-12)
            assert laws[name]["rel_rms_tire_defl_rear"] == pytest.approx(
                rep["rms_tire_defl_rear"]["relative_to_passive"], rel=1e-12)
        fam = [g for g in r["grid"] if not g["wheelbase"]]
        ok = [g for g in fam if g["holds"]] or fam
        assert r["best_q"]["no_preview"] == min(ok, key=lambda g: g["objective"])["q"]
        for g in r["grid"]:  # holding: within both bounds (road holding with a margin)
            if g["holds"]:
                assert max(g["peak_susp_defl_front_m"], g["peak_susp_defl_rear_m"]) <= 0.075
                assert max(g["rel_rms_tire_defl_front"], g["rel_rms_tire_defl_rear"]) <= 1.0
    hc = js.HalfCar()
    q = res["terrains"]["rigid"]["best_q"]["no_preview"]
    law = js.half_car_preview_lqr(hc, *q, wheelbase=False).controller()
    held = heldout_roads(0, js.iso_road("C", 20.0), 2, 500 + hc.delay_steps, 1e-3)
    m = js.simulate(js.Model(vehicle=hc, terrain=js.Rigid(), controller=law), held).metrics
    base = res["terrains"]["rigid"]["laws"]["coupled LQR, no preview"]
    assert base["rms_acc_pitch"] == pytest.approx(float(np.mean(m.rms_acc_pitch)), rel=1e-12)
    assert base["rms_body_acc_rear"] == pytest.approx(
        float(np.mean(np.asarray(m.rms_body_acc)[:, 1])), rel=1e-12)
    md = open(os.path.join(out, "half_car_wheelbase_quick.md")).read()
    for terr, r in res["terrains"].items():
        assert md.count(f"| {terr} |") == len(r["laws"])
    from png_check import assert_drawn_png

    assert_drawn_png(os.path.join(out, "half_car_wheelbase_quick.png"), figsize=(12, 8),
                     dpi=110, colours=("tab:blue", "tab:red", "tab:orange", "tab:purple"))


def test_half_car_corners_quick_draws_front_and_rear(out):
    """The front/rear table and its figure (bars of both corners for every law and car)."""
    from png_check import assert_drawn_png

    _run("half_car_corners.py", "--quick", "--out", out)
    with open(os.path.join(out, "half_car_corners.json")) as fh:
        data = json.load(fh)
    assert len(data["means"]) == 6
    for d in data["means"].values():
        assert len(d["rms_body_acc"]) == 2 and all(np.isfinite(d["rms_body_acc"]))
    assert_drawn_png(os.path.join(out, "half_car_corners.png"), figsize=(14, 4.2), dpi=110,
                     colours=("tab:blue", "tab:orange"))


def test_rut_frf_quick(out):
    """The wheel-hop peak against speed at two speeds: the rut soil's peaks at 20 m/s are the
    linearisation's (computed here again), the memoryless and rigid rows speed-independent,
    and the table, figure and JSON written."""
    import jaxsus as js
    from jaxsus import frf

    _run("rut_frf.py", "--quick", "--out", out)
    with open(os.path.join(out, "rut_frf_quick.json")) as fh:
        res = json.load(fh)
    assert res["speeds_m_s"] == [5.0, 20.0]
    row = res["rut_4e8"][1]
    lin = frf.linearise(js.Model(terrain=js.RutTerrain(speed=20.0, dt=1e-3)))
    f = np.asarray(res["f_hz"])
    pf, pg = frf.find_peaks(f, np.asarray(lin.gain_db(f)), band=(3.0, 20.0))
    assert row["f_hz"] == pytest.approx(float(pf[-1]), abs=1e-9)
    assert row["gain_db"] == pytest.approx(float(pg[-1]), abs=1e-9)
    assert res["memoryless"]["f_hz"] < row["f_hz"] < res["rigid"]["f_hz"]
    md = open(os.path.join(out, "rut_frf_quick.md")).read()
    assert "| 20 |" in md and "rigid to memoryless" in md
    from png_check import assert_drawn_png

    # rigid, memoryless and the two unloading stiffnesses (experiments/rut_frf.py's colours)
    assert_drawn_png(os.path.join(out, "rut_frf_quick.png"), figsize=(11, 4.8), dpi=110,
                     colours=("tab:blue", "tab:orange", "tab:green", "tab:red"))
