"""The quick run of experiments/rut_enveloping.py: its numbers are `simulate`'s on the same
roads, the tables and the figure written."""

import json
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from test_experiments import _run  # noqa: E402  (after the path: the scripts' runner)

pytestmark = pytest.mark.scripts  # make scripts-smoke (CI), not make test


def test_rut_enveloping_quick(tmp_path):
    import jaxsus as js
    from png_check import assert_drawn_png

    out = str(tmp_path)
    _run("rut_enveloping.py", "--quick", "--out", out)
    with open(os.path.join(out, "rut_enveloping_quick.json")) as fh:
        res = json.load(fh)
    assert res["n_roads"] == 2 and res["wavelengths_m"] == [2.0, 4.0]
    # ISO C road 1 again, on its own, through the library (the script ran it in a batch)
    road = np.asarray(js.generate_roads(0, js.iso_road("C", 20.0), 2, 800, 1e-3))[1]
    for name, env in (("point", False), ("enveloping", True)):
        m = js.simulate(js.Model(terrain=js.RutTerrain(speed=20.0, dt=1e-3, enveloping=env)),
                        road, metrics=("vertical_hysteresis_power",)).metrics
        assert res["roads"]["C"]["vertical_hysteresis_power"][name][1] == pytest.approx(
            float(m.vertical_hysteresis_power), rel=1e-10)
    for c in ("C", "D"):
        r = res["roads"][c]["vertical_hysteresis_power"]
        np.testing.assert_allclose(r["ratio"], np.divide(r["enveloping"], r["point"]))
        assert max(r["ratio"]) < 1.0  # the enveloped contact dissipates less
    rel = [abs(s["relative_difference"]) for s in res["sines"]]
    assert rel[1] < rel[0]
    md = open(os.path.join(out, "rut_enveloping_quick.md")).read()
    assert "python experiments/rut_enveloping.py --quick" in md and "| C | vertical" in md
    assert_drawn_png(os.path.join(out, "rut_enveloping_quick.png"), figsize=(11, 4.5), dpi=110,
                     colours=("tab:red", "tab:blue", "tab:orange"))
