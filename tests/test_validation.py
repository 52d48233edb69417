"""Bad parameters raise JaxsusError (a ValueError) naming the parameter and its range."""

import json
import math

import jax
import numpy as np
import pytest

import jaxsus

BAD = [
    (lambda: jaxsus.Vehicle(m_s=0.0), r"vehicle\.m_s must be in \(0, inf\) kg"),
    (lambda: jaxsus.Vehicle(m_u=-55.0), r"vehicle\.m_u"),
    (lambda: jaxsus.Vehicle(k_s=0.0), r"vehicle\.k_s must be in \(0, inf\) N/m"),
    (lambda: jaxsus.Vehicle(c_s=-1.0), r"vehicle\.c_s"),
    (lambda: jaxsus.Vehicle(m_s=math.nan), r"vehicle\.m_s must be a finite number"),
    (lambda: jaxsus.Vehicle(k_s=math.inf), r"vehicle\.k_s must be a finite number"),
    (lambda: jaxsus.Tire(k_t=0.0), r"tire\.k_t"),
    (lambda: jaxsus.Tire(width=-0.3), r"tire\.width"),
    (lambda: jaxsus.Tire(diameter=0.0), r"tire\.diameter"),
    (lambda: jaxsus.Soil(n=3.0, k_c=1.0, k_phi=1.0), r"soil\.n must be in \(0, 3\)"),
    (lambda: jaxsus.Soil(n=0.0, k_c=1.0, k_phi=1.0), r"soil\.n must be in \(0, 3\)"),
    (lambda: jaxsus.Soil(n=-0.5, k_c=1.0, k_phi=1.0), r"soil\.n"),
    (lambda: jaxsus.Soil(n=0.7, k_c=-1.0, k_phi=1.0), r"soil\.k_c must be in \[0, inf\)"),
    (lambda: jaxsus.Soil(n=0.7, k_c=0.0, k_phi=0.0), r"cannot both be 0"),
    (lambda: jaxsus.Soil(n=math.nan, k_c=1.0, k_phi=1.0), r"soil\.n must be a finite"),
    (lambda: jaxsus.Model(dt=0.0), r"dt must be in \(0, inf\) s"),
    (lambda: jaxsus.Model(dt=-1e-3), r"dt must be in \(0, inf\) s"),
    (lambda: jaxsus.Model(dt=math.nan), r"dt must be a finite"),
    (lambda: jaxsus.Model(substeps=0), r"substeps must be an integer >= 1"),
    (lambda: jaxsus.Model(substeps=1.5), r"substeps must be an integer >= 1"),
    (lambda: jaxsus.Model(contact="magic"), r"contact must be one of"),
    (lambda: jaxsus.Model(terrain="mud"), r"terrain must be Rigid\(\), a Soil or a RutTerrain"),
    (lambda: jaxsus.Model(controller="pid"), r"controller must be an AbstractController"),
    (lambda: jaxsus.get_soil("mud"), r"unknown soil 'mud'; valid names: dry_sand"),
    (lambda: jaxsus.iso_road("Z"), r"road class must be one of A-H"),
    (lambda: jaxsus.Road(roughness=-1.0), r"road\.roughness"),
    (lambda: jaxsus.VIC(M_range=(0.0, 3000.0)), r"vic\.M_range lower bound must be > 0"),
    (lambda: jaxsus.VIC(C_range=(8000.0, 0.0)), r"vic\.C_range must be finite with lo <= hi"),
    (lambda: jaxsus.VIC(M_base=-900.0), r"vic\.M_base"),
    (lambda: jaxsus.VIC(delta_ref=-0.1), r"vic\.delta_ref"),
    (lambda: jaxsus.VIC(alpha=math.nan), r"vic\.alpha must be finite"),
    (lambda: jaxsus.VIC.from_dict({"M_bse": 900}), r"unknown key\(s\) M_bse"),
    (lambda: jaxsus.VIC.from_dict({"M_range": 5}), r"M_range must be \[lo, hi\]"),
    (lambda: jaxsus.VIC.from_dict({"alpha": "big"}), r"alpha must be a number"),
    (lambda: jaxsus.Skyhook(c_sky=-1.0), r"skyhook\.c_sky"),
    (lambda: jaxsus.LQR(K=[1.0, 2.0]), r"LQR\.K must have 4 entries"),
    (lambda: jaxsus.simulate(jaxsus.Model(), np.zeros((2, 2, 3))), r"roads must have shape"),
    (lambda: jaxsus.simulate(jaxsus.Model(), np.array([0.0, np.nan])), r"NaN or inf"),
    (lambda: jaxsus.simulate(jaxsus.Model(), np.zeros(10), remat_segment=0), r"remat_segment"),
    (lambda: jaxsus.generate_roads(0, jaxsus.iso_road(), 0, 10, 1e-3), r"n_roads must be >= 1"),
    (lambda: jaxsus.generate_roads(0, jaxsus.iso_road(), 1, 10, 0.0), r"dt must be in"),
]


@pytest.mark.parametrize("make,match", BAD)
def test_bad_input_raises_named_error(make, match):
    with pytest.raises(ValueError, match=match) as info:
        make()
    assert isinstance(info.value, jaxsus.JaxsusError)


def test_vic_json_roundtrip(tmp_path):
    v = jaxsus.VIC(C_base=1234.0, K_range=(10.0, 2e4))
    p = tmp_path / "vic.json"
    p.write_text(json.dumps(v.to_dict()))
    w = jaxsus.VIC.from_json(str(p))
    assert w.to_dict() == v.to_dict()
    assert set(v.to_dict()) == {"M_base", "C_base", "K_base", "alpha", "beta", "gamma", "lambda",
                                "epsilon", "delta_ref", "a_ref", "M_range", "C_range", "K_range",
                                "f_ref", "reference"}


def test_soil_json(tmp_path):
    p = tmp_path / "soil.json"
    p.write_text(json.dumps({"n": 0.9, "k_c": 1e4, "k_phi": 1e6, "name": "mine"}))
    s = jaxsus.load_soil(str(p))
    assert float(s.n) == 0.9 and s.name == "mine"
    p.write_text(json.dumps({"n": 0.9}))
    with pytest.raises(jaxsus.JaxsusError, match="lacks key"):
        jaxsus.load_soil(str(p))
    p.write_text("{not json")
    with pytest.raises(jaxsus.JaxsusError, match="not valid JSON"):
        jaxsus.load_soil(str(p))


def test_diverged_run_is_reported_not_silent():
    # Positive body-velocity feedback makes the car unstable: simulate raises instead of
    # returning NaN.
    model = jaxsus.Model(controller=jaxsus.LQR(K=[0.0, -3e5, 0.0, 0.0]))
    roads = jaxsus.generate_roads(0, jaxsus.iso_road("C"), 1, 20000, 1e-3)
    for devices in ("auto", None):  # sharded and single-device paths
        with pytest.raises(jaxsus.JaxsusError, match="non-finite metrics"):
            jaxsus.simulate(model, roads, devices=devices)
    with pytest.raises(Exception, match="non-finite metrics"):  # in-graph check under jit
        jax.jit(lambda r: jaxsus.simulate(model, r, devices=None).metrics.rms_body_acc)(roads)
    res = jaxsus.simulate(model, roads, throw=False)
    assert not np.isfinite(float(res.metrics.rms_body_acc[0]))


def test_vic_default_mass_range_follows_the_vehicle():
    # docs/model.md section 4: M_range defaults to [m_s, 3000]. A large deflection drives
    # M_d = M_base - gamma (d - delta_ref) = 900 - 2e4 * 0.095 < 0 down to the lower bound.
    vic = jaxsus.VIC()
    for m_s in (420.0, 600.0):
        M_d, _, _ = vic.impedance(0.1, 0.0, m_s)
        assert float(M_d) == m_s
    M_d, _, _ = vic.impedance(0.0, 1e3, 420.0)  # beta a = 6e4 -> capped at 3000
    assert float(M_d) == 3000.0
    explicit = jaxsus.VIC(M_range=(500.0, 2000.0))
    assert float(explicit.impedance(0.1, 0.0, 420.0)[0]) == 500.0


def test_large_step_warns():
    # dt = 50 ms also puts the comfort metrics' Wk band limit past Nyquist.
    with pytest.warns(RuntimeWarning, match="stability limit"), \
            pytest.warns(RuntimeWarning, match="Wk band limit"):
        jaxsus.Model(dt=0.05)
    import warnings
    # Substeps make the RK4 step small: only the comfort warning is left (dt is unchanged).
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        jaxsus.Model(dt=0.05, substeps=5)
    assert len(caught) == 1 and "Wk band limit" in str(caught[0].message), caught
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        jaxsus.Model(dt=1e-3)
        jaxsus.Model(dt=4.9e-3)  # below 5 ms: the band limit is below Nyquist


def test_coarse_dt_warns_about_the_comfort_weighting():
    with pytest.warns(RuntimeWarning, match="Wk band limit"):
        jaxsus.Model(dt=5e-3)


def test_deep_sinkage_warns():
    # snow_us sinks ~0.43 m under the default wheel (D = 0.9 m): outside eq. 18's range.
    with pytest.warns(RuntimeWarning, match="small-sinkage"):
        jaxsus.Model(terrain=jaxsus.get_soil("snow_us"))
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        jaxsus.Model(terrain=jaxsus.get_soil("sandy_loam_15"))
