"""Tuning compiles once per shape: a second run with other seeds, start values, learning
rates or step counts reuses the compiled programs (as optax's tests assert for updates)."""

import contextlib

import jax
import numpy as np
import pytest

import jaxsus
from jaxsus.tuning import Objective, batched_terms, random_search, tune

# Lowering to MLIR happens on every miss of JAX's in-memory cache, whether or not the
# persistent cache (tests/conftest.py) then supplies the executable: a compile count.
_LOWER = "/jax/core/compile/jaxpr_to_mlir_module_duration"
# Shapes no other test uses, so the first tune here must compile.
N_ROADS, N_STEPS = 3, 123


@contextlib.contextmanager
def _count_compiles():
    seen = []

    def listen(event, duration, **kw):
        if event == _LOWER:
            seen.append(event)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        yield seen
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)


def _model(**vic):
    return jaxsus.Model(terrain=jaxsus.get_soil(), controller=jaxsus.VIC(**vic))


def test_a_second_tune_compiles_nothing():
    road = jaxsus.iso_road("C", 20.0)
    kw = dict(n_roads=N_ROADS, n_steps=N_STEPS, progress=False)
    with _count_compiles() as first:
        a = tune(_model(), road, steps=2, lr=0.05, seed=0, **kw)
    assert first, "the listener saw no compile: the test would prove nothing"
    with _count_compiles() as second:
        b = tune(_model(M_base=1200.0, alpha=3e4), road, steps=3, lr=0.02, seed=7, **kw)
    assert second == [], f"{len(second)} new compiles on the second run"
    assert len(b.history) == 3 and not np.array_equal(a.u, b.u)
    assert b.history[0]["lr"] == pytest.approx(0.02)


def test_the_tuned_law_simulates_on_the_hand_made_laws_program(compiled_programs):
    """`tune`'s law is built from host values: a VIC made by hand and the tuned one (same
    structure, new values) run one compiled simulation. Built from the tuner's parameters
    (replicated on the devices' mesh) it compiled a simulation of its own, keyed on where
    its arrays lay. (Casting the laws' leaves to the run's dtype is a tiny program of its
    own for each set of leaves that need it: not counted.)"""
    road = jaxsus.iso_road("C", 20.0)
    res = tune(_model(), road, steps=1, lr=0.05, seed=1, n_roads=N_ROADS, n_steps=N_STEPS,
               progress=False)
    roads = jaxsus.generate_roads(4, road, 2, N_STEPS + 1, 1e-3)  # a shape of its own

    def simulations(ctrl):
        model, out = jaxsus.Model(terrain=jaxsus.get_soil(), controller=ctrl), {}

        def run():
            out["metrics"] = jaxsus.simulate(model, roads).metrics
            return out["metrics"]

        names = compiled_programs(run)
        return out["metrics"], [n for n in names if "_run_sharded" in n or "_simulate" in n]

    assert simulations(jaxsus.VIC(C_base=1500.0))[1]  # the first: compiled here
    tuned, compiled = simulations(res.vic)
    assert compiled == [], f"the tuned law compiled {compiled}"
    # the same law as its parameter file's (the numbers a user gets)
    again = jaxsus.VIC.from_dict(res.vic.to_dict())
    assert again.C_base != jaxsus.VIC().C_base  # the step moved it
    np.testing.assert_array_equal(np.asarray(tuned.rms_body_acc),
                                  np.asarray(simulations(again)[0].rms_body_acc))


def test_batched_terms_share_one_program():
    road = jaxsus.iso_road("C", 20.0)
    # No first compile is asserted here, so the suite's standard 2 roads x 300 steps in
    # batches of 4: tests/test_tuning.py's random search, whose program this may reuse
    roads = (jaxsus.generate_roads(3, road, 2, 300, 1e-3),)
    kw = dict(n_roads=2, n_steps=300, evaluations=8, batch=4, progress=False)
    random_search(_model(), road, seed=0, **kw)
    with _count_compiles() as second:
        random_search(_model(C_base=3000.0), road, seed=5, **kw)
        from jaxsus.tuning import VICSpace
        space = VICSpace.for_vic(jaxsus.VIC(), 420.0)
        # A new function from batched_terms is the same compiled program.
        f = batched_terms(space, Objective(), _model(K_base=5000.0))
        f(np.zeros((4, space.size)), roads)
    assert second == [], f"{len(second)} new compiles"


def test_tuning_simulates_only_the_metrics_its_objective_reads():
    ctrl, passive = Objective().metric_names()
    assert "wk_rms_body_acc" not in ctrl + passive  # the Wk filter does not run
    assert "wk_rms_body_acc" in Objective(w_wk=1.0).metric_names()[1]
    # The terms from that selection equal those of a full run (to rounding).
    model = _model()
    roads = jaxsus.generate_roads(2, jaxsus.iso_road("C", 20.0), 2, 300, 1e-3)
    base = jaxsus.Model(terrain=model.terrain)
    full = Objective().terms(jaxsus.simulate(model, roads).metrics,
                             jaxsus.simulate(base, roads).metrics)
    sel = Objective().terms(jaxsus.simulate(model, roads, metrics=ctrl).metrics,
                            jaxsus.simulate(base, roads, metrics=passive).metrics)
    assert "rel_wk_rms_body_acc" in full and "rel_wk_rms_body_acc" not in sel
    for k, v in sel.items():
        assert float(v) == pytest.approx(float(full[k]), rel=1e-13, abs=1e-300), k
    with pytest.raises(jaxsus.JaxsusError, match="w_wk > 0 needs wk_rms_body_acc"):
        Objective(w_wk=1.0).terms(jaxsus.simulate(model, roads, metrics=ctrl).metrics,
                                  jaxsus.simulate(base, roads, metrics=passive).metrics)
