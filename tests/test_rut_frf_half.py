"""The half car's frequency response on the soil with memory (docs/rut-soil.md, "The frequency
response with memory"): `frf.sine_dwell` on a `HalfCar` and `jaxsus frf --terrain rut
--vehicle half`.

No linearisation exists for the rear wheel in the front's rut, so the references are
independent ones: on the memoryless soil and on the rut terrain with its memory off the dwell
is checked against `HalfCarLinearisation.response` (jax.jacfwd of the vector field, not a
simulation); with the memory on, against the quasi-static closed form at low frequency (the
body following both wheels' roads rigidly) and against itself at half the amplitude
(linearity). The CLI's JSON is checked against the library's `sine_dwell` on the same model.

Cost: the rut half-car step is two to three hundred memoryless steps; every rut dwell here
is one batch of the same shape (`F_RUT`, `DWELL_S`), so the memory-on program compiles once
for the fixture, the halved amplitude and the CLI alike.
"""

import json
import math

import numpy as np
import pytest

import jaxsus
from jaxsus import frf

V, DT = 20.0, 1e-3
# the memory-on dwells: one low frequency for the quasi-static limit, two in 4.8-12 Hz
F_RUT = frf.dwell_grid(0.3, 12.0, 5)  # Hz: 0.3, 0.754, 1.90, 4.77, 12.0
DWELL_S, SETTLE_S = 4.0, 0.6  # s: 3.4 s hold a period of 0.3 Hz
A = 5e-4  # m


def _half():
    return jaxsus.HalfCar(speed=V, dt=DT)


def _rut(memory=True):
    return jaxsus.Model(vehicle=_half(), terrain=jaxsus.RutTerrain(
        rut=jaxsus.RutSoil(), speed=V, dt=DT, memory=memory))


@pytest.fixture(scope="module")
def rut_dwell():
    """The memory-on dwell at A and at A / 2 (one compiled program)."""
    model = _rut()
    H = frf.sine_dwell(model, F_RUT, amplitude=A, duration=DWELL_S, settle=SETTLE_S)
    H2 = frf.sine_dwell(model, F_RUT, amplitude=A / 2, duration=DWELL_S, settle=SETTLE_S)
    return H, H2


def _db(x):
    return 20 * np.log10(np.abs(x))


@pytest.mark.parametrize("memoryless", ["soil", "rut_memory_off"])
def test_dwell_agrees_with_the_half_car_linearisation(memoryless):
    """The dwell (the simulator: for the rut terrain its sub-stepped contact with the memory
    off) against `HalfCarLinearisation.response` of the memoryless half car, heave and
    pitch, within 0.1 dB at 2-12 Hz; in phase the simulator lags by w dt / 2 (the road sample
    is held over each period: half a period's delay), within 0.3 degrees."""
    f = np.array([2.0, 5.0, 12.0])
    soil = jaxsus.RutSoil().soil
    model = (jaxsus.Model(vehicle=_half(), terrain=soil) if memoryless == "soil"
             else _rut(memory=False))
    lin = frf.linearise(jaxsus.Model(vehicle=_half(), terrain=soil))
    assert isinstance(lin, frf.HalfCarLinearisation)
    H = frf.sine_dwell(model, f, amplitude=A, duration=1.0, settle=0.2)
    for k in frf.HALF_CAR_OUTPUTS:
        Hl = np.asarray(lin.response(f, k))
        err_db = np.abs(_db(H[k] / Hl))
        hold_deg = -np.degrees(np.pi * f * DT)
        err_deg = np.abs(np.degrees(np.angle(H[k] / Hl)) - hold_deg)
        assert np.all(err_db < 0.1), (k, err_db)
        assert np.all(err_deg < 0.3), (k, err_deg)
    # the corners: a_f = a_cg + l_f alpha, a_r = a_cg - l_r alpha
    veh = model.vehicle
    np.testing.assert_allclose(H["front"], H["heave"] + float(veh.l_f_eff) * H["pitch"],
                               rtol=1e-9)
    np.testing.assert_allclose(H["rear"], H["heave"] - float(veh.l_r_eff) * H["pitch"],
                               rtol=1e-9)


def test_rut_dwell_is_linear_at_half_the_amplitude(rut_dwell):
    """Memory on: halving the amplitude (0.5 mm to 0.25 mm) changes |H| of heave and pitch by
    under 0.3 dB at 4.8-12 Hz (a linear response's by 0), and the body's acceleration over
    the front axle (the front wheel on virgin ground, the quarter car's linear contact) by
    under 0.1 dB: what is less linear is the rear wheel in the front's rut."""
    H, H2 = rut_dwell
    band = (F_RUT >= 4.5) & (F_RUT <= 12.0)
    assert band.sum() == 2
    for k, bound in (("heave", 0.3), ("pitch", 0.3), ("front", 0.1)):
        d = np.abs(_db(H[k][band] / H2[k][band]))
        assert np.all(d < bound), (k, d)


def test_rut_dwell_low_frequency_is_quasi_static(rut_dwell):
    """Memory on, f well below the body modes: the body follows both wheels' roads, the
    soil's sinkage steady, so a_cg / z -> -w^2 (l_r + l_f e^{-j w tau}) / L and
    alpha / z -> -w^2 (1 - e^{-j w tau}) / L (tau = N_L dt). The gap at 0.3 Hz is the body
    modes' amplification, under 1 / (1 - (f / f_1)^2) with f_1 = 1 Hz below the lowest body
    mode (1.36 Hz for the memoryless half car on this soil), in
    phase within 5 degrees."""
    H, _ = rut_dwell
    veh = _half()
    f = F_RUT[0]
    w, tau = 2 * math.pi * f, veh.delay_steps * DT
    l_f, l_r = float(veh.l_f_eff), float(veh.l_r_eff)
    L = l_f + l_r
    qs = {"heave": -w**2 * (l_r + l_f * np.exp(-1j * w * tau)) / L,
          "pitch": -w**2 * (1 - np.exp(-1j * w * tau)) / L}
    bound = -20 * math.log10(1 - (f / 1.0) ** 2)  # dB
    for k in frf.HALF_CAR_OUTPUTS:
        r = H[k][0] / qs[k]
        assert 0 <= _db(r) < bound, (k, _db(r), bound)
        assert abs(np.degrees(np.angle(r))) < 5.0, (k, np.degrees(np.angle(r)))


def test_cli_rut_half_json_is_the_library_dwell(rut_dwell, capsys, tmp_path):
    """`jaxsus frf --terrain rut --vehicle half --json` at the fixture's grid: its curves are
    `sine_dwell` on the same model (the fixture's), it says it is a simulated dwell, and its
    memoryless reference is the memoryless half car's linearisation."""
    from jaxsus.cli import main

    H, _ = rut_dwell
    out = tmp_path / "f"
    code = main(["frf", "--terrain", "rut", "--vehicle", "half", "--dwell-band", "0.3", "12",
                 "--dwell-n", "5", "--dwell-duration", str(DWELL_S), "--dwell-settle",
                 str(SETTLE_S), "--amplitude", str(A), "--json", "--out", str(out)])
    o, err = capsys.readouterr()
    assert code == 0, err
    d = json.loads(o)["rut"]
    assert d["method"] == "sine_dwell" and "not a linearisation" in d["note"]
    assert d["amplitude_m"] == A and d["duration_s"] == DWELL_S
    np.testing.assert_allclose(d["heave"]["f_hz"], F_RUT, rtol=1e-12)
    for k in ("heave", "pitch", "front", "rear"):
        np.testing.assert_allclose(d[k]["gain_db"], _db(H[k]), rtol=0, atol=1e-9)
        np.testing.assert_allclose(d[k]["phase_deg"], np.degrees(np.angle(H[k])), atol=1e-7)
    ref = d["memoryless_reference"]
    lin = frf.linearise(jaxsus.Model(vehicle=_half(), terrain=jaxsus.RutSoil().soil))
    np.testing.assert_allclose(ref["heave"]["gain_db"],
                               np.asarray(lin.gain_db(ref["heave"]["f_hz"], "heave")),
                               rtol=1e-12)
    from png_check import assert_drawn_png

    assert_drawn_png(out / "frf.png", figsize=(9, 7.5), dpi=110,
                     colours=(frf.FRF_COLORS["rut"], frf.FRF_COLORS["soft"]))


def test_refusals_that_remain(capsys, tmp_path):
    """One line each: the linearisation with memory of the half car (pointing to the dwell),
    a dwell too short for its lowest frequency, a frequency past Nyquist, and a dwell option
    where no dwell runs."""
    from jaxsus.cli import main

    code = main(["frf", "--terrain", "soft", "--dwell-n", "3", "--no-sim", "--out",
                 str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and "--dwell-n only applies to --terrain rut --vehicle half" in err
    assert err.count("\n") == 1
    with pytest.raises(jaxsus.JaxsusError, match="sine_dwell") as e:
        frf.linearise(_rut())
    assert "\n" not in str(e.value)
    with pytest.raises(jaxsus.JaxsusError, match=r"duration must be in \[settle \+ 2") as e:
        frf.sine_dwell(_rut(), [0.5, 5.0], duration=1.0, settle=0.3)
    assert "\n" not in str(e.value)
    with pytest.raises(jaxsus.JaxsusError, match="f_hz must be in"):
        frf.sine_dwell(_rut(), [600.0])
    # memory off: the memoryless half car's linearisation exactly (eq. 18 on rut.soil)
    lin = frf.linearise(_rut(memory=False))
    ref = frf.linearise(jaxsus.Model(vehicle=_half(), terrain=jaxsus.RutSoil().soil))
    np.testing.assert_allclose(np.asarray(lin.A), np.asarray(ref.A), rtol=1e-12)
