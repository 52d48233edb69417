"""Metrics against an independent numpy/scipy implementation of MODEL.md (tests/reference_model.py).

The reference was written from MODEL.md alone, without reading jaxsus: brentq for
the contact, scipy's Riccati solver for the LQR, and both its own RK4 and
scipy's solve_ivp (DOP853, rtol 1e-10) per control period.
"""

import numpy as np
import pytest

import jaxsus
import reference_model as ref

TOL = {"passive": 0.01, "lqr": 0.01, "skyhook": 0.01, "vic": 0.02}  # issue 2's agreement bar


def _controller(name, vehicle):
    return {"passive": jaxsus.Passive(), "lqr": jaxsus.LQR.design(vehicle), "vic": jaxsus.VIC(),
            "skyhook": jaxsus.Skyhook(c_sky=ref.DEFAULT_SKYHOOK_C)}[name]


@pytest.fixture(scope="module")
def roads():
    # Independent roads: the reference's own ISO 8608 recursion (numpy generator).
    return ref.iso8608_roads_ref(2, 2000, 1e-3, road_class="C", v=20.0, seed=3)


@pytest.mark.parametrize("terrain", ["rigid", "soft"])
@pytest.mark.parametrize("name", ["passive", "lqr", "vic", "skyhook"])
def test_metrics_match_independent_reference(vehicle, soil, roads, terrain, name):
    model = jaxsus.Model(vehicle=vehicle, terrain=jaxsus.Rigid() if terrain == "rigid" else soil,
                         controller=_controller(name, vehicle))
    ours = jaxsus.simulate(model, roads).metrics.as_dict()
    for i, road in enumerate(roads):
        theirs = ref.simulate_ref(road, 1e-3, name, terrain, method="solve_ivp" if i == 0 else "rk4")
        for k in jaxsus.METRIC_NAMES:
            if name == "passive" and k.endswith("power"):
                assert ours[k][i] == 0 and theirs[k] == 0
                continue
            assert ours[k][i] == pytest.approx(theirs[k], rel=TOL[name]), (k, i)
            # Much tighter in practice: same spec, same RK4 at dt = 1 ms.
            assert ours[k][i] == pytest.approx(theirs[k], rel=1e-4), (k, i)


def test_lqr_gain_matches_reference(vehicle):
    K_ref, S_ref, _ = ref.lqr_ref()
    d = jaxsus.lqr_design(vehicle)
    np.testing.assert_allclose(np.asarray(d.K), K_ref, rtol=1e-9)
    np.testing.assert_allclose(np.asarray(d.S), S_ref, rtol=1e-8, atol=1e-10 * np.abs(S_ref).max())
