"""`jaxsus paper --quick`: every file with its documented keys, numbers that equal separate
library calls on the same settings, and bad input refused in one line."""

import json
import os

import numpy as np
import pytest

import jaxsus
from jaxsus.cli import main
from jaxsus.paper.report import FIGURES, PLATE_DATA, PRESETS, REL_KEYS, SWEEP_RANGES
from png_check import assert_drawn_png

QUICK = PRESETS["quick"]
CONTROLLERS = ("passive", "lqr", "vic", "vic_tuned")


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """One `jaxsus paper --quick` per module (it is the slow part: about a minute)."""
    out = tmp_path_factory.mktemp("paper")
    assert main(["paper", "--quick", "--out", str(out)]) == 0
    with open(out / "results.json") as fh:
        return out, json.load(fh)


# Each figure's size (inches, dpi: where its code draws it) and colours its data lines are
# drawn in (jaxsus/paper/plots.py, report.py, jaxsus/cli/frf.py, identification/report.py).
FIGURE_LOOK = {
    "fig02_plate_identification.png": ((6.4, 4.6), 130, ("tab:blue", "tab:red")),
    "fig03_road.png": ((11, 4.5), 110, ("tab:blue", "tab:red", "tab:green")),
    "fig07_K_base.png": ((11, 4.3), 110, ("tab:red", "tab:blue")),
    "fig08_M_base.png": ((11, 4.3), 110, ("tab:red", "tab:blue")),
    "fig09_C_base.png": ((11, 4.3), 110, ("tab:red", "tab:blue")),
    "fig10_frf.png": ((9, 7.5), 110, ("tab:blue", "tab:orange")),
    "fig11_15_compare.png": ((12, 10), 110, ("tab:blue", "tab:orange", "tab:red")),
    "fig11_15_compare_tuned.png": ((12, 10), 110, ("tab:blue", "tab:orange", "tab:red")),
    "fig13_15_rattle_power.png": ((12, 5.2), 110, ("tab:red", "tab:purple", "tab:blue")),
}


def test_every_figure_is_a_drawn_png(quick_run):
    out, res = quick_run
    assert sorted(res["figures"]) == sorted(FIGURES) == sorted(FIGURE_LOOK)
    for name, (figsize, dpi, colours) in FIGURE_LOOK.items():
        assert_drawn_png(out / name, figsize=figsize, dpi=dpi, colours=colours)


def test_results_json_has_the_documented_keys(quick_run):
    _, res = quick_run
    for k in REL_KEYS:
        rel = res[f"relative_{k}"]
        assert set(rel) == set(CONTROLLERS)
        assert rel["passive"] == 1.0
        assert all(isinstance(v, float) and np.isfinite(v) for v in rel.values())
    assert set(res["mean_abs_power_w"]) == set(CONTROLLERS)
    assert res["mean_abs_power_w"]["passive"] == 0.0  # no actuator, no power
    assert res["mean_abs_power_w"]["lqr"] > 0 and res["mean_abs_power_w"]["vic"] > 0
    for key in ("resonance_hz", "resonance_db"):
        assert set(res[key]) == {"rigid", "soft"}
        for pair in res[key].values():
            assert len(pair) == 2 and all(isinstance(x, float) for x in pair)
    assert set(res["sensitivity"]) == set(SWEEP_RANGES)
    for entry in res["sensitivity"].values():
        assert len(entry["values"]) == QUICK.sweep_values
        for mode in ("fixed_impedance", "adaptive"):
            for k in ("relative_rms_body_acc", "relative_rms_susp_defl"):
                assert len(entry[mode][k]) == QUICK.sweep_values
                assert all(np.isfinite(entry[mode][k]))
    assert res["preset"] == "quick" and res["wall_s"]["total"] > 0


def test_report_holds_the_summary_table(quick_run):
    out, res = quick_run
    text = (out / "report.md").read_text()
    assert "## Summary: the paper's numbers beside ours" in text
    assert "| quantity | paper |" in text
    for row in res["summary"]:  # every row, with its reason
        assert row["why"] and f"| {row['quantity']} | {row['paper']} |" in text
    # every number of docs/model.md section 8 has a row
    for paper in ("90.1 %", "53.1 %", "111.4 %", "104.6 %", "99.7 %", "28.2", "14.5", "~1.5",
                  "~11", "~54", "~48", "within +-30"):
        assert any(r["paper"].startswith(paper) for r in res["summary"]), paper
    assert "data/vic_tuned.json" in text and "seed 0" in text


def test_numbers_equal_separate_library_calls(quick_run):
    """Recomputed here from the library with the quick settings, not from the report."""
    _, res = quick_run
    soil = jaxsus.get_soil(jaxsus.DEFAULT_SOIL)
    dt = jaxsus.DEFAULT_DT
    roads = jaxsus.generate_roads(QUICK.seed, jaxsus.iso_road("C", 20.0), QUICK.n_roads,
                                  jaxsus.n_steps_for(QUICK.duration, dt), dt)

    def metrics(controller):
        # With the trajectory, as the report's comparison runs each model (the same
        # metrics): its compiled programs serve here too.
        return jaxsus.simulate(jaxsus.Model(terrain=soil, controller=controller), roads,
                               trajectory=True).metrics.as_dict()

    passive = metrics(jaxsus.Passive())
    lqr = metrics(jaxsus.LQR.design(jaxsus.Vehicle()))
    tuned = metrics(jaxsus.VIC.from_json(os.path.join(os.path.dirname(PLATE_DATA),
                                                      "vic_tuned.json")))
    for k in REL_KEYS:
        np.testing.assert_allclose(res[f"relative_{k}"]["lqr"], np.mean(lqr[k] / passive[k]),
                                   rtol=1e-10)
        np.testing.assert_allclose(res[f"relative_{k}"]["vic_tuned"],
                                   np.mean(tuned[k] / passive[k]), rtol=1e-10)
    np.testing.assert_allclose(res["mean_abs_power_w"]["lqr"], np.mean(lqr["mean_abs_power"]),
                               rtol=1e-10)
    # Resonances: the linearisation of the passive car, rigid and soft.
    frf = jaxsus.frf.run_frf({"rigid": jaxsus.Model(terrain=jaxsus.Rigid()),
                              "soft": jaxsus.Model(terrain=soil)}, simulate_estimate=False)
    for terr, entry in frf.items():
        pk = jaxsus.frf.body_and_wheel_peaks(entry)
        np.testing.assert_allclose(res["resonance_hz"][terr], [pk["body"][0], pk["wheel"][0]],
                                   rtol=1e-12)
        np.testing.assert_allclose(res["resonance_db"][terr], [pk["body"][1], pk["wheel"][1]],
                                   rtol=1e-12)
    ident = jaxsus.identify(jaxsus.read_plate_test(str(PLATE_DATA)), "wls")
    np.testing.assert_allclose(res["identification"]["n"], ident.n, rtol=1e-12)
    # The untuned VIC's row and power.
    vic = metrics(jaxsus.VIC())
    for k in REL_KEYS:
        np.testing.assert_allclose(res[f"relative_{k}"]["vic"], np.mean(vic[k] / passive[k]),
                                   rtol=1e-10)
    np.testing.assert_allclose(res["mean_abs_power_w"]["vic"], np.mean(vic["mean_abs_power"]),
                               rtol=1e-10)


def test_sensitivity_equals_separate_simulate_calls(quick_run):
    """Figs 7-9's curves: at each swept value, the mean over the sweep roads of metric /
    passive, each a separate `simulate` of the VIC with that value (adaptive), or with every
    adaptation gain 0 (fixed impedance)."""
    _, res = quick_run
    dt = jaxsus.DEFAULT_DT
    roads = jaxsus.generate_roads(QUICK.seed, jaxsus.iso_road("C", 20.0), QUICK.sweep_roads,
                                  jaxsus.n_steps_for(QUICK.sweep_duration, dt), dt)
    soil = jaxsus.get_soil(jaxsus.DEFAULT_SOIL)
    passive = jaxsus.simulate(jaxsus.Model(terrain=soil), roads).metrics.as_dict()
    gains0 = dict(alpha=0.0, beta=0.0, gamma=0.0, lambda_=0.0, epsilon=0.0)
    for param, (lo, hi) in SWEEP_RANGES.items():
        entry = res["sensitivity"][param]
        np.testing.assert_allclose(entry["values"], np.linspace(lo, hi, QUICK.sweep_values),
                                   rtol=1e-15)
        for mode, extra in (("fixed_impedance", gains0), ("adaptive", {})):
            for i, v in enumerate(entry["values"]):
                vic = jaxsus.VIC(**{param: v, **extra})
                m = jaxsus.simulate(jaxsus.Model(terrain=soil, controller=vic),
                                    roads).metrics.as_dict()
                for k in ("rms_body_acc", "rms_susp_defl"):
                    np.testing.assert_allclose(entry[mode][f"relative_{k}"][i],
                                               np.mean(m[k] / passive[k]), rtol=1e-10,
                                               err_msg=f"{param}={v} {mode} {k}")


def _one_line_error(capsys, argv, code=2) -> str:
    try:
        rc = main(argv)
    except SystemExit as e:  # argparse's usage errors
        rc = e.code
    assert rc == code
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1, err
    return err[0]


def test_quick_and_full_together_are_refused(capsys):
    msg = _one_line_error(capsys, ["paper", "--quick", "--full"])
    assert "not allowed with argument" in msg


def test_unwritable_out_is_refused_before_any_work(capsys, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    msg = _one_line_error(capsys, ["paper", "--quick", "--out", str(blocker / "sub")])
    assert msg.startswith("jaxsus: error: cannot write to --out")
