"""Metrics against an independent numpy/scipy implementation of docs/model.md
(tests/reference_model.py).

The reference was written from the model statement alone, without reading jaxsus:
brentq for the contact, scipy's Riccati solver for the LQR, and both its own RK4 and
scipy's solve_ivp (DOP853, rtol 1e-10) per control period.

Tolerances (measured on the CI machine class on 2 ISO C roads x 2 s, the first 2 of the 4
used now; re-measured on all 4, each worst RK4 figure is within 1.3x of the first 2's):
  * reference RK4 (same scheme, dt = 1 ms): worst relative difference 1.1e-13 (LQR, whose
    gain comes from a different Riccati solver; 1e-14 for the others): asserted at 2e-12
    (re-measured with the suite's compile flags, tests/conftest.py: 1.2e-12, passive on
    soft ground);
  * reference solve_ivp (near-exact per period): the difference is RK4's own truncation
    error at dt = 1 ms; worst 2.9e-7 passive, 5.7e-5 LQR (its fast closed-loop pole),
    1.7e-6 VIC, 4.7e-7 skyhook: asserted at about 10x that (SOLVE_IVP_TOL), and no
    larger than the reference RK4's own distance from solve_ivp;
  * the spec's agreement bar (1 %, VIC 2 %) is kept as the documented requirement.
"""

import numpy as np
import pytest

import jaxsus
from jaxsus._metrics import RANGE_METRICS
import reference_model as ref

SPEC_TOL = {"passive": 0.01, "lqr": 0.01, "skyhook": 0.01, "vic": 0.02}  # the required bar
RK4_TOL = 2e-12  # same RK4: 1.7x the worst with the suite's flags (1.2e-12), 18x before (1.1e-13)
SOLVE_IVP_TOL = {"passive": 3e-6, "lqr": 6e-4, "vic": 2e-5, "skyhook": 5e-6}  # ~10x measured


def _controller(name, vehicle):
    return {"passive": jaxsus.Passive(), "lqr": jaxsus.LQR.design(vehicle), "vic": jaxsus.VIC(),
            "skyhook": jaxsus.Skyhook(c_sky=ref.DEFAULT_SKYHOOK_C)}[name]


@pytest.fixture(scope="module")
def roads():
    # Independent roads: the reference's own ISO 8608 recursion (numpy generator). 4 x 2000,
    # the shape of tests/conftest.py's iso_c_roads, so the 8 models' programs are the ones
    # other files compile for it (solve_ivp runs on road 0 only; the RK4 reference is fast).
    return ref.iso8608_roads_ref(4, 2000, 1e-3, road_class="C", v=20.0, seed=3)


@pytest.mark.parametrize("terrain", ["rigid", "soft"])
@pytest.mark.parametrize("name", ["passive", "lqr", "vic", "skyhook"])
def test_metrics_match_independent_reference(vehicle, soil, roads, terrain, name):
    model = jaxsus.Model(vehicle=vehicle, terrain=jaxsus.Rigid() if terrain == "rigid" else soil,
                         controller=_controller(name, vehicle))
    ours = jaxsus.simulate(model, roads).metrics.as_dict()
    for i, road in enumerate(roads):
        rk4 = ref.simulate_ref(road, 1e-3, name, terrain, method="rk4")
        ivp = ref.simulate_ref(road, 1e-3, name, terrain, method="solve_ivp") if i == 0 else None
        for k in jaxsus.METRIC_NAMES:
            # Zero by construction: passive applies no force; the ideal actuator never saturates.
            if k in RANGE_METRICS:  # counts of periods (and 0 without end stops): equal
                assert ours[k][i] == rk4[k], (k, i)
                continue
            if (name == "passive" and (k.endswith("power") or k == "rms_force")
                    or k == "saturation_fraction"):
                assert ours[k][i] == 0 and rk4[k] == 0
                continue
            assert rk4[k] > 0, (k, i)
            # The requirement (docs/model.md; issue 2's bar).
            assert ours[k][i] == pytest.approx(rk4[k], rel=SPEC_TOL[name]), (k, i)
            # What the same scheme reaches: round-off only.
            assert ours[k][i] == pytest.approx(rk4[k], rel=RK4_TOL, abs=0), (k, i)
            if ivp is not None:
                err = abs(ours[k][i] - ivp[k])
                assert err <= SOLVE_IVP_TOL[name] * ivp[k], (k, err / ivp[k])
                # Our distance from the near-exact solution is RK4's truncation error: the
                # reference's RK4 is as far (same scheme, same dt).
                assert err <= 1.01 * abs(rk4[k] - ivp[k]) + RK4_TOL * ivp[k], (k, err, rk4[k])


def test_lqr_gain_matches_reference(vehicle):
    # Measured: K to 1.7e-14, S to 1.5e-13 (relative, elementwise) of scipy's CARE solution.
    K_ref, S_ref, E_ref = ref.lqr_ref()
    d = jaxsus.lqr_design(vehicle)
    np.testing.assert_allclose(np.asarray(d.K), K_ref, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(d.S), S_ref, rtol=1e-11,
                               atol=1e-14 * np.abs(S_ref).max())
    E = d.closed_loop_eigenvalues
    for e in E_ref:
        assert np.min(np.abs(E - e)) <= 1e-12 * abs(e)
