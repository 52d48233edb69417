"""The tuning loss's faster forms (passive and the controller in one batch; no remat on
small batches; scenarios of one shape in one batch) against the two-scan loss with remat
segments they replace (`jaxsus.tuning.optimise._loss` with `fused=False, remat=100`, the
reference) and against each scenario's loss alone."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxpr_check import scan_count

import jaxsus
from jaxsus.tuning import CONSTRAINTS, Objective, VICSpace, optimise


@pytest.fixture(scope="module")
def setup():
    model = jaxsus.Model(terrain=jaxsus.get_soil(), controller=jaxsus.VIC())
    space = VICSpace.for_vic(model.controller, float(model.vehicle.m_s))
    road = jaxsus.iso_road("C")
    # two scenarios, 3 roads each (an odd batch: padded on the suite's two devices), 350
    # periods (remat segments of 100 with a shorter last one); the default objective's
    # variants run on the first scenario alone (each variant is a program to compile),
    # the full objective on both
    road_sets = tuple(jaxsus.generate_roads(k, road, 3, 350, 1e-3) for k in (5, 6))
    u = jnp.asarray(space.from_controller(model.controller)) + 0.2
    return model, space, road_sets, u


OBJECTIVES = (
    Objective(),  # the default `jaxsus tune` loss
    Objective(w_acc=1.0, w_defl=0.3, w_tire=0.3, w_power=0.5, w_wk=0.5, rattle=0.012,
              power_budget=20.0))  # every term, the Wk filter and active constraints
REFERENCE = {"fused": False, "remat": 100}  # the two-scan loss with remat, as before issue 29
_jitted, _results = {}, {}


def _value_and_grad(setup, objective, kw, road_sets=None):
    """The loss, its terms and its gradient at the setup's vector on `road_sets` (default:
    the objective's scenarios): one program per objective and form, each result computed
    once (the module's tests share them)."""
    model, space, all_sets, u = setup
    if road_sets is None:
        road_sets = all_sets if objective is OBJECTIVES[1] else all_sets[:1]
    lam = jnp.asarray([0.3, 2.0, 0.1])[:len(CONSTRAINTS)]
    key = (OBJECTIVES.index(objective), tuple(sorted(kw.items())))
    if key not in _jitted:
        _jitted[key] = jax.jit(jax.value_and_grad(
            lambda u, sets: optimise._loss(u, sets, model, space, objective, lam, **kw),
            has_aux=True))
    run = (key, tuple(id(r) for r in road_sets))  # the fixture's arrays: alive all module
    if run not in _results:
        _results[run] = _jitted[key](u, road_sets)
    return _results[run]


@pytest.mark.parametrize("which, kw", [
    (0, {"fused": True, "remat": 100}),  # passive in the controller's batch, with remat
    (0, {}),  # what `jaxsus tune` runs on small batches (fused, no remat: every period stored)
    (1, {})])
def test_loss_and_gradient_equal_the_two_scan_loss(setup, which, kw):
    objective = OBJECTIVES[which]
    (v_ref, t_ref), g_ref = _value_and_grad(setup, objective, REFERENCE)
    (v, t), g = _value_and_grad(setup, objective, kw)
    assert float(v) == pytest.approx(float(v_ref), rel=1e-12, abs=0)
    assert set(t) == set(t_ref)
    for k in t_ref:
        np.testing.assert_allclose(np.asarray(t[k]), np.asarray(t_ref[k]), rtol=1e-12,
                                   atol=1e-15, err_msg=k)
    assert np.all(np.isfinite(np.asarray(g_ref))) and np.any(np.asarray(g_ref) != 0)
    np.testing.assert_allclose(np.asarray(g), np.asarray(g_ref), rtol=1e-12,
                               atol=1e-12 * float(jnp.max(jnp.abs(g_ref))))


def test_scenarios_of_one_shape_are_one_batch(setup):
    """Two scenarios of one shape run as one batch: the loss's program holds as many scans
    as one scenario's (a loop over the scenarios held a set per scenario), and its terms
    and gradient are the mean of each scenario's own, computed alone (to rounding: the
    gradient sums the roads' contributions in another order)."""
    model, space, road_sets, u = setup
    objective = OBJECTIVES[1]
    lam = jnp.zeros(len(CONSTRAINTS))
    scans = [scan_count(jax.make_jaxpr(lambda u, sets=sets: optimise._loss(
        u, sets, model, space, objective, lam))(u).jaxpr) for sets in (road_sets[:1], road_sets)]
    assert scans[0] >= 1 and scans[1] == scans[0], scans
    (v, t), g = _value_and_grad(setup, objective, {})
    alone = [_value_and_grad(setup, objective, {}, (r,)) for r in road_sets]
    assert float(v) == pytest.approx(np.mean([float(a[0][0]) for a in alone]), rel=1e-12)
    for k in t:
        np.testing.assert_allclose(np.asarray(t[k]), np.mean([np.asarray(a[0][1][k])
                                                              for a in alone], axis=0),
                                   rtol=1e-12, atol=1e-15, err_msg=k)
    g_mean = np.mean([np.asarray(a[1]) for a in alone], axis=0)
    np.testing.assert_allclose(np.asarray(g), g_mean, rtol=1e-11,
                               atol=1e-12 * float(np.max(np.abs(g_mean))))


def test_remat_by_batch_size():
    small = np.zeros((4, 1000))
    assert optimise.small_batch(small)
    assert optimise.remat_segment_for(small) is None
    big = np.zeros((1, optimise.SMALL_BATCH_ROAD_STEPS + 1))
    assert optimise.remat_segment_for(big) == optimise.REMAT_SEGMENT
    assert optimise.remat_segment_for(small, 50) == 50
    assert optimise.remat_segment_for(big, None) is None


def test_fused_metrics_passive_lanes_are_passive(setup):
    """The passive half of the fused batch is the passive car (simulated with `Passive`),
    and carries no gradient."""
    model, _, road_sets, _ = setup
    roads = road_sets[0]
    names = ("rms_body_acc", "rms_tire_defl", "peak_susp_defl")
    ctrl, passive = optimise.fused_metrics(model, roads, names, names, 100)
    ref_p = jaxsus.simulate(jaxsus.Model(terrain=model.terrain), roads, metrics=names).metrics
    ref_c = jaxsus.simulate(model, roads, metrics=names).metrics
    for k in names:
        np.testing.assert_allclose(np.asarray(getattr(passive, k)),
                                   np.asarray(getattr(ref_p, k)), rtol=1e-12)
        np.testing.assert_allclose(np.asarray(getattr(ctrl, k)),
                                   np.asarray(getattr(ref_c, k)), rtol=1e-12)
    g = jax.grad(lambda s: jnp.sum(optimise.fused_metrics(
        eqx.tree_at(lambda m: m.controller.C_base, model, s), roads, names, names,
        100)[1].rms_body_acc))(jnp.asarray(2000.0))
    assert float(g) == 0.0
