"""The tuning search space and objective (docs/model.md section 12)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import jaxsus
from jaxsus.tuning import GAIN_KEYS, Objective, VICSpace

VIC = jaxsus.VIC()
SPACE = VICSpace.for_vic(VIC, 420.0)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-1e6, 1e6), min_size=SPACE.size, max_size=SPACE.size))
def test_any_real_vector_maps_strictly_inside_the_box(u):
    x = np.asarray(SPACE.values(jnp.asarray(u)))
    assert np.all(x > np.asarray(SPACE.lo)) and np.all(x < np.asarray(SPACE.hi)), x
    v = SPACE.to_vic(jnp.asarray(u), VIC)
    M_d, C_d, K_d = v.impedance(0.01, 2.0, 420.0)  # a valid controller: finite impedances
    assert all(np.isfinite(float(z)) for z in (M_d, C_d, K_d))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-12.0, 12.0), min_size=SPACE.size, max_size=SPACE.size))
def test_round_trip(u):
    u = np.asarray(u)
    back = SPACE.from_vic(SPACE.to_vic(jnp.asarray(u), VIC))
    # sigmoid then logit: exact up to the rounding of x (1e-16 of the box) amplified by
    # logit's slope 1 / (s (1 - s)) ~ e^|u| near the edges
    assert np.all(np.abs(back - u) <= 1e-12 * (1.0 + np.exp(np.abs(u)))), back - u


def test_defaults_are_reproduced_and_bounds_are_the_vics_own():
    v = SPACE.to_vic(jnp.asarray(SPACE.from_vic(VIC)), VIC)
    for k, f in (("M_base", "M_base"), ("C_base", "C_base"), ("K_base", "K_base"),
                 ("alpha", "alpha"), ("lambda", "lambda_"), ("epsilon", "epsilon")):
        assert float(getattr(v, f)) == pytest.approx(float(getattr(VIC, f)), rel=1e-9), k
    b = dict(zip(SPACE.keys, zip(SPACE.lo, SPACE.hi)))
    assert b["M_base"] == (420.0, 3000.0)  # default M_range [m_s, 3000]
    assert b["C_base"] == (0.0, 8000.0) and b["K_base"] == (0.0, 30000.0)


def test_fixed_impedance_tunes_the_bases_with_every_gain_zero():
    sp = VICSpace.for_vic(VIC, 420.0, fixed_impedance=True)
    assert sp.keys == ("M_base", "C_base", "K_base") and sp.fixed_impedance
    v = sp.to_vic(jnp.zeros(3), VIC)
    assert all(float(getattr(v, "lambda_" if k == "lambda" else k)) == 0.0 for k in GAIN_KEYS)
    # the impedance is then constant: M, C, K do not move with d or a
    assert [float(x) for x in v.impedance(0.0, 0.0, 420.0)] == \
        [float(x) for x in v.impedance(0.02, 7.0, 420.0)]


@pytest.fixture(scope="module")
def setup():
    # 2 roads x 300 steps: the shape of the random search's and the held-out evaluations'
    # roads below, so passive's and the VIC's programs are compiled once for all of them
    soil = jaxsus.get_soil()
    roads = jaxsus.generate_roads(11, jaxsus.iso_road("C"), 2, 300, 1e-3)
    passive = jaxsus.simulate(jaxsus.Model(terrain=soil), roads).metrics
    return soil, roads, passive


def test_passive_scores_one_on_every_relative_term(setup):
    soil, roads, passive = setup
    t = Objective(w_defl=1.0, w_tire=1.0).terms(passive, passive)
    for k in ("rel_rms_body_acc", "rel_rms_susp_defl", "rel_rms_tire_defl"):
        assert float(t[k]) == 1.0
    assert float(t["mean_abs_power_w"]) == 0.0 and float(t["penalty_road_holding"]) == 0.0
    assert float(t["max_peak_susp_defl_m"]) == float(np.max(np.asarray(passive.peak_susp_defl)))


def test_loss_terms_against_a_direct_computation(setup):
    soil, roads, passive = setup
    m = jaxsus.simulate(jaxsus.Model(terrain=soil, controller=VIC), roads).metrics
    obj = Objective(w_acc=1.0, w_defl=0.5, w_tire=0.25, w_power=2.0, rattle=0.01,
                    power_budget=10.0, penalty=7.0)
    a = {k: np.asarray(getattr(m, k)) for k in jaxsus.METRIC_NAMES}
    p = {k: np.asarray(getattr(passive, k)) for k in jaxsus.METRIC_NAMES}
    J = [np.mean(a[k] / p[k]) for k in ("rms_body_acc", "rms_susp_defl", "rms_tire_defl")]
    P = np.mean(a["mean_abs_power"])
    se = lambda x: np.std(x, ddof=1) / np.sqrt(len(x))  # noqa: E731
    # the constraint values: the rattle on the max, the means with 2 standard errors spare
    g = [np.max(a["peak_susp_defl"]) / 0.01 - 1,
         J[2] + 2.0 * se(a["rms_tire_defl"] / p["rms_tire_defl"]) - 1,
         (P + 2.0 * se(a["mean_abs_power"])) / 10.0 - 1]
    base = J[0] + 0.5 * J[1] + 0.25 * J[2] + 2.0 * P / 100.0
    # lambda = 0: the fixed quadratic penalty mu relu(g)^2
    expected = base + sum(7.0 * max(gi, 0) ** 2 for gi in g)
    assert float(obj(m, passive)) == pytest.approx(expected, rel=1e-13)
    # with multipliers: Powell-Hestenes-Rockafellar, (relu(l + 2 mu g)^2 - l^2) / (4 mu)
    lam = np.array([0.3, 5.0, 0.2])
    expected = base + sum((max(li + 14.0 * gi, 0) ** 2 - li ** 2) / 28.0
                          for gi, li in zip(g, lam))
    assert float(obj(m, passive, jnp.asarray(lam))) == pytest.approx(expected, rel=1e-13)
    t = obj.terms(m, passive)
    np.testing.assert_allclose([float(t[f"g_{c}"]) for c in ("rattle", "road_holding",
                                                             "power")], g, rtol=1e-13)
    # the multiplier update: relu(lambda + dual_step g)
    np.testing.assert_allclose(np.asarray(obj.update_multipliers(lam, t)),
                               np.maximum(lam + obj.dual_step * np.asarray(g), 0), rtol=1e-13)
    # the fixed penalty never moves its multipliers
    fixed = Objective(w_acc=1.0, rattle=0.01, constraints="penalty")
    assert np.all(np.asarray(fixed.update_multipliers(lam, t)) == lam)


def test_loss_gradient_against_central_differences(setup):
    soil, roads, passive = setup
    # Every term on, and the rattle penalty active (0.012 m is below the peaks here).
    obj = Objective(w_acc=1.0, w_defl=0.3, w_tire=0.3, w_power=0.5, rattle=0.012,
                    power_budget=20.0)
    model = jaxsus.Model(terrain=soil, controller=VIC)

    def loss(u):
        m = eqx.tree_at(lambda m: m.controller, model, SPACE.to_vic(u, VIC))
        return obj(jaxsus.simulate(m, roads).metrics, passive)

    u0 = jnp.asarray(SPACE.from_vic(VIC)) + 0.3
    g = np.asarray(jax.grad(loss)(u0))
    assert float(obj.terms(jaxsus.simulate(eqx.tree_at(
        lambda m: m.controller, model, SPACE.to_vic(u0, VIC)), roads).metrics,
        passive)["penalty_rattle"]) > 0
    h = 1e-5
    for i in range(SPACE.size):
        e = jnp.zeros(SPACE.size).at[i].set(h)
        fd = (float(loss(u0 + e)) - float(loss(u0 - e))) / (2 * h)
        assert g[i] == pytest.approx(fd, rel=1e-5, abs=1e-9 * np.max(np.abs(g))), \
            (SPACE.keys[i], g[i], fd)


@pytest.mark.parametrize("kwargs,match", [
    (dict(w_acc=-1.0), "w_acc must be a finite number >= 0"),
    (dict(w_acc=0.0), "must not all be 0"),
    (dict(rattle=0.0), "rattle space must be > 0 m"),
    (dict(power_budget=-5.0), "power budget must be > 0 W"),
    (dict(penalty=0.0), "penalty must be > 0"),
])
def test_bad_objectives_are_refused(kwargs, match):
    with pytest.raises(jaxsus.JaxsusError, match=match):
        Objective(**kwargs)


def test_empty_range_is_refused():
    with pytest.raises(jaxsus.JaxsusError, match="tuning bounds of C_base"):
        VICSpace.for_vic(jaxsus.VIC(C_range=(100.0, 100.0)), 420.0)


# --------------------------------------------------------------------------------------
# The loop
# --------------------------------------------------------------------------------------
def _vic_model():
    return jaxsus.Model(terrain=jaxsus.get_soil(), controller=jaxsus.VIC())


def _heldout_terms(model, vic, roads, obj, lam=None):
    passive = jaxsus.simulate(eqx.tree_at(lambda m: m.controller, model, jaxsus.Passive()),
                              roads).metrics
    m = jaxsus.simulate(eqx.tree_at(lambda m: m.controller, model, vic), roads).metrics
    return {k: float(v) for k, v in obj.terms(m, passive, lam).items()}


def _heldout_loss(model, vic, roads, obj, lam=None):
    return _heldout_terms(model, vic, roads, obj, lam)["loss"]


def _multiplier_update(lam, g, dual_step=20.0):
    """The documented multiplier update, written out: lambda <- max(0, lambda + step g),
    g the (rattle, road holding, power) constraint values; power inactive without a budget."""
    new = np.maximum(np.asarray(lam) + dual_step * np.asarray(g), 0.0)
    new[2] = 0.0
    return new


def test_a_short_run_lowers_the_heldout_loss():
    from jaxsus.tuning import heldout_roads, tune

    model, road = _vic_model(), jaxsus.iso_road("C", 20.0)
    # No constraint margin: on 8 roads of 1 s the untuned VIC's tire deflection is 99.7 %
    # of passive with a standard error of 2.6 %, so the default 2-standard-error margin
    # binds and the first steps rightly buy road holding with comfort; this test is about
    # the comfort gradient with the constraints inactive.
    obj = Objective(margin_se=0.0)
    res = tune(model, road, objective=obj, n_roads=8, n_steps=1000, steps=10, lr=0.05, seed=0,
               progress=False)
    held = heldout_roads(0, road, 16, 1000, 1e-3)
    before = _heldout_loss(model, model.controller, held, obj)
    after = _heldout_loss(model, res.vic, held, obj)
    # Measured 0.649 -> 0.584. That the drop is learnt, not luck of the roads: on each of
    # the 16 held-out roads the RMS body acceleration relative to passive falls (measured
    # by 0.045 to 0.09, mean 0.067), a paired t of 17 (mean over its standard error).
    assert after < before - 0.03, (before, after)
    sim = {name: jaxsus.simulate(eqx.tree_at(lambda m: m.controller, model, c), held).metrics
           for name, c in (("passive", jaxsus.Passive()), ("before", model.controller),
                           ("after", res.vic))}
    rel = {k: np.asarray(sim[k].rms_body_acc) / np.asarray(sim["passive"].rms_body_acc)
           for k in ("before", "after")}
    d = rel["before"] - rel["after"]
    assert np.all(d > 0.02), d
    assert d.mean() / (d.std(ddof=1) / np.sqrt(d.size)) > 8, d
    assert len(res.history) == 10 and all(np.isfinite(h["loss"]) for h in res.history)
    # every iterate is an admissible VIC
    x = dict(zip(SPACE.keys, SPACE.values(jnp.asarray(res.u))))
    assert 420.0 < float(x["M_base"]) < 3000.0


def test_heldout_roads_never_meet_training_roads():
    from jaxsus.tuning import heldout_roads, train_roads

    road = jaxsus.iso_road("C")
    held = np.asarray(heldout_roads(3, road, 4, 50, 1e-3))
    for k in range(5):
        train = np.asarray(train_roads(3, k, road, 4, 50, 1e-3))
        assert not np.any(np.isin(held[:, 1:], train[:, 1:]))


def _optax_reference(model, road, *, n_roads, n_steps, steps, lr, seed, progress=False):
    """`tune`'s documented loop, written out: at step k the training roads of step k, the
    loss of `Objective()` (VIC over passive on those roads) through `simulate`, its
    gradient by `jax.grad`, and one update of optax's Adam on a cosine decay to 0.1 lr
    after global-norm clipping to 1. Returns (u, [loss at each step])."""
    import optax

    from jaxsus.tuning import train_roads

    obj = Objective()
    opt = optax.chain(optax.clip_by_global_norm(1.0),
                      optax.adam(optax.cosine_decay_schedule(lr, steps, alpha=0.1)))
    u = jnp.asarray(SPACE.from_vic(model.controller))
    state, losses = opt.init(u), []

    @jax.jit  # one compile for every step (the roads are arguments)
    def value_and_grad(u, roads, passive, lam):
        def loss(u):
            m = eqx.tree_at(lambda m: m.controller, model, SPACE.to_vic(u, model.controller))
            t = obj.terms(jaxsus.simulate(m, roads).metrics, passive, lam)
            return t["loss"], jnp.stack([t["g_rattle"], t["g_road_holding"], t["g_power"]])
        return jax.value_and_grad(loss, has_aux=True)(u)

    lam = np.zeros(3)

    for k in range(steps):
        roads = train_roads(seed, k, road, n_roads, n_steps, float(model.dt))
        passive = jaxsus.simulate(eqx.tree_at(lambda m: m.controller, model, jaxsus.Passive()),
                                  roads).metrics
        # u through numpy: every call's inputs placed alike (one compile)
        (val, cons), g = value_and_grad(jnp.asarray(np.asarray(u)), roads, passive,
                                        jnp.asarray(lam))
        upd, state = opt.update(g, state, u)
        u = optax.apply_updates(u, upd)
        lam = _multiplier_update(lam, np.asarray(cons))
        losses.append(float(val))
    return np.asarray(u), losses


def test_kill_and_resume_gives_the_uninterrupted_parameters(tmp_path):
    from jaxsus.tuning import tune

    model, road = _vic_model(), jaxsus.iso_road("C")
    kw = dict(n_roads=2, n_steps=300, steps=5, lr=0.05, seed=4, progress=False)
    whole = tune(model, road, **kw)
    # The uninterrupted run is the documented optimiser written out here with optax on
    # `simulate` and the loss of docs/model.md section 12 (measured: the same iterates to
    # ~1e-15, the same losses to ~1e-16).
    u_ref, losses_ref = _optax_reference(model, road, **kw)
    np.testing.assert_allclose(whole.u, u_ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose([h["loss"] for h in whole.history], losses_ref, rtol=1e-10)
    assert not np.allclose(whole.u, SPACE.from_vic(model.controller), rtol=1e-3)  # it moved
    ck = tmp_path / "run" / "tune.npz"
    first = tune(model, road, checkpoint=str(ck), checkpoint_every=1, stop_after=2, **kw)
    assert len(first.history) == 2 and ck.exists()
    resumed = tune(model, road, checkpoint=str(ck), checkpoint_every=1, **kw)
    np.testing.assert_array_equal(resumed.u, whole.u)
    assert [h["loss"] for h in resumed.history] == [h["loss"] for h in whole.history]
    # a checkpoint of other settings is refused
    with pytest.raises(jaxsus.JaxsusError, match="other settings"):
        tune(model, road, checkpoint=str(ck), **{**kw, "lr": 0.1})


def test_heldout_monitoring_matches_a_direct_evaluation():
    from jaxsus.tuning import heldout_roads, tune

    model, road = _vic_model(), jaxsus.iso_road("C")
    # training and held-out roads of 2 x 300 steps: the shapes of the random search's
    # below, so the monitor's batched program and the direct evaluation's are compiled
    # once for both
    res = tune(model, road, n_roads=2, n_steps=300, steps=4, seed=1, heldout=(2, 300),
               heldout_every=2, progress=False)
    rows = [h for h in res.history if "heldout_loss" in h]
    assert [h["step"] for h in rows] == [1, 3]  # every 2 steps, the last included
    assert [h["road_s"] for h in res.history] == pytest.approx([0.6, 1.2, 1.8, 2.4])
    held = heldout_roads(1, road, 2, 300, 1e-3)  # the keys the CLI's final report uses
    direct = _heldout_terms(model, res.vic, held, Objective())
    assert rows[-1]["heldout_loss"] == pytest.approx(direct["loss"], rel=1e-12)
    # the result's held-out constraint report: each constraint as stated, from a direct
    # evaluation (peak against 75 mm, mean tire ratio against 1; no power budget)
    assert set(res.constraints) == {"rattle", "road_holding"}
    for name, value, bound in (("rattle", direct["max_peak_susp_defl_m"], 0.075),
                               ("road_holding", direct["rel_rms_tire_defl"], 1.0)):
        c = res.constraints[name]
        assert c["value"] == pytest.approx(value, rel=1e-12) and c["bound"] == bound
        assert c["holds"] == (value <= bound)
        assert c["margin"] == pytest.approx(1 - value / bound, rel=1e-12)


def test_from_values_inverts_values():
    x = np.array([0.5 * (lo + hi) for lo, hi in zip(SPACE.lo, SPACE.hi)])
    np.testing.assert_allclose(np.asarray(SPACE.values(jnp.asarray(SPACE.from_values(x)))), x,
                               rtol=1e-12)


def test_random_search_keeps_the_best_candidate_in_the_box():
    from jaxsus.tuning import random_search, train_roads

    model, road = _vic_model(), jaxsus.iso_road("C")
    res = random_search(model, road, n_roads=2, n_steps=300, evaluations=9, batch=4, seed=2,
                        progress=False)
    assert [h["evaluations"] for h in res.history] == [4, 8, 9]
    assert res.history[-1]["road_s"] == pytest.approx(9 * 2 * 0.3)
    losses = [h["loss"] for h in res.history]
    assert all(b <= a for a, b in zip(losses, losses[1:]))  # an incumbent never gets worse
    # its score is the returned VIC's loss on the fixed training set, recomputed directly,
    # and no worse than the untuned start (which is candidate 0)
    roads = train_roads(2, 0, road, 2, 300, 1e-3)
    assert losses[-1] == pytest.approx(_heldout_loss(model, res.vic, roads, Objective()),
                                       rel=1e-12)
    assert losses[-1] <= _heldout_loss(model, model.controller, roads, Objective()) + 1e-12
    x = np.asarray(SPACE.values(jnp.asarray(res.u)))
    assert np.all(x > np.asarray(SPACE.lo)) and np.all(x < np.asarray(SPACE.hi))


def test_cma_es_is_the_cma_package_on_the_simulated_loss():
    import cma  # a declared test dependency: a broken install fails here

    from jaxsus.tuning import cma_es, train_roads

    model, road = _vic_model(), jaxsus.iso_road("C")
    # popsize 4 on 2 roads x 300 steps: the random search's batch above (one program)
    kw = dict(n_roads=2, n_steps=300, generations=3, popsize=4, seed=5, progress=False)
    a, b = cma_es(model, road, **kw), cma_es(model, road, **kw)
    np.testing.assert_array_equal(a.u, b.u)
    assert [h["road_s"] for h in a.history] == pytest.approx([2.4, 4.8, 7.2])
    # The reference: the cma package itself (seed + 1: cma reads seed 0 as "the clock"),
    # told each candidate's loss computed here by `simulate` on that generation's training
    # roads. CMA-ES ranks candidates, so equal losses to round-off give the same means.
    # The multipliers are updated after each generation from its mean constraint values.
    es = cma.CMAEvolutionStrategy(SPACE.from_vic(model.controller), 1.0,
                                  {"seed": 6, "verbose": -9, "maxiter": 3, "popsize": 4})
    lam = np.zeros(3)
    for g in range(3):
        U = np.asarray(es.ask())
        roads = train_roads(5, g, road, 2, 300, 1e-3)
        terms = [_heldout_terms(model, SPACE.to_vic(jnp.asarray(u), VIC), roads, Objective(),
                                jnp.asarray(lam)) for u in U]
        losses = [t["loss"] for t in terms]
        es.tell(list(U), losses)
        assert a.history[g]["lambda_road_holding"] == pytest.approx(lam[1], rel=1e-10, abs=1e-12)
        lam = _multiplier_update(lam, [np.mean([t[f"g_{c}"] for t in terms])
                                       for c in ("rattle", "road_holding", "power")])
        # a history row scores the generation: its population's mean loss
        assert a.history[g]["loss"] == pytest.approx(np.mean(losses), rel=1e-10), g
    np.testing.assert_allclose(a.u, np.asarray(es.mean), rtol=1e-10, atol=1e-12)
    assert not np.allclose(a.u, SPACE.from_vic(model.controller), rtol=1e-3)  # it moved
    with pytest.raises(jaxsus.JaxsusError, match="sigma0 must be > 0"):
        cma_es(model, road, sigma0=0.0)
    with pytest.raises(jaxsus.JaxsusError, match="popsize must be an integer >= 2"):
        cma_es(model, road, popsize=1)


def test_tune_refuses_bad_input():
    from jaxsus.tuning import tune

    road = jaxsus.iso_road("C")
    with pytest.raises(jaxsus.JaxsusError, match="controller is a VIC"):
        tune(jaxsus.Model(), road)
    with pytest.raises(jaxsus.JaxsusError, match="lr must be > 0"):
        tune(_vic_model(), road, lr=-1.0)
    with pytest.raises(jaxsus.JaxsusError, match="steps must be an integer >= 1"):
        tune(_vic_model(), road, steps=0)


def test_cli_tune_writes_its_files_and_the_tuned_file_simulates(tmp_path, capsys):
    import json

    from jaxsus.cli import main

    out = tmp_path / "t"
    # 2 roads x 0.3 s for training and held out: the library tests' shapes above
    argv = ["tune", "--n-roads", "2", "--duration", "0.3", "--steps", "2", "--n-heldout", "2",
            "--heldout-duration", "0.3", "--out", str(out), "--no-progress"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    for name in ("vic_tuned.json", "history.csv", "loss.png", "heldout.json", "checkpoint.npz"):
        assert (out / name).exists(), name
    tuned = jaxsus.VIC.from_json(str(out / "vic_tuned.json"))
    assert set(json.loads((out / "vic_tuned.json").read_text())) == set(VIC.to_dict())
    held = json.loads((out / "heldout.json").read_text())
    ctrl = held["scenarios"][0]["controllers"]
    assert set(ctrl) == {"passive", "lqr_paper", "vic_untuned", "vic_tuned"}
    assert ctrl["passive"]["rms_body_acc"]["relative_to_passive"] == 1.0
    # The printed tuned row is the file's controller simulated on the held-out roads.
    from jaxsus.tuning import heldout_roads

    roads = heldout_roads(0, jaxsus.iso_road("C", 20.0), 2, 300, 1e-3)
    m = jaxsus.simulate(jaxsus.Model(terrain=jaxsus.get_soil(), controller=tuned), roads)
    assert float(np.mean(m.metrics.rms_body_acc)) == pytest.approx(
        ctrl["vic_tuned"]["rms_body_acc"]["mean"], rel=1e-10)
    assert "vic_tuned" in printed
    # The same command again without --resume is refused (the checkpoint would be reused).
    assert main(argv) == 2
    assert "pass --resume" in capsys.readouterr().err
    # ... and with --resume it finishes at once from the checkpoint, with the same result:
    # the same tuned VIC, history and held-out report as the run that wrote it.
    before = {name: (out / name).read_text() for name in ("vic_tuned.json", "history.csv")}
    held_before = json.loads((out / "heldout.json").read_text())
    assert main(argv + ["--resume"]) == 0
    assert json.loads((out / "vic_tuned.json").read_text()) == json.loads(
        before["vic_tuned.json"])
    rows = [ln.split(",") for ln in (out / "history.csv").read_text().splitlines()]
    rows_before = [ln.split(",") for ln in before["history.csv"].splitlines()]
    assert rows[0] == rows_before[0] and len(rows) == len(rows_before) == 3  # header + 2 steps
    wall = rows[0].index("wall_s") if "wall_s" in rows[0] else None
    for a, b in zip(rows[1:], rows_before[1:]):  # everything but the wall time
        assert [x for i, x in enumerate(a) if i != wall] == \
            [x for i, x in enumerate(b) if i != wall]
    held_after = json.loads((out / "heldout.json").read_text())
    assert held_after["scenarios"] == held_before["scenarios"]


@pytest.mark.parametrize("extra,match", [
    (["--weights", "-1", "0", "0", "0"], "--weights must be >= 0"),
    (["--weights", "0", "0", "0", "0"], "must not all be 0"),
    (["--weights", "1", "0", "0"], "--weights takes 4 or 5 numbers"),
    (["--classes", "Q"], "road class must be one of A-H"),
    (["--rattle", "0"], "--rattle must be > 0"),
    (["--power-budget", "-3"], "--power-budget must be > 0"),
])
def test_cli_tune_refuses_bad_input(tmp_path, capsys, extra, match):
    from jaxsus.cli import main

    try:
        code = main(["tune", "--out", str(tmp_path / "x"), "--steps", "1"] + extra)
    except SystemExit as e:  # argparse's own checks
        code = e.code
    err = capsys.readouterr().err
    assert code == 2 and match in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize("method", ["cma-es", "random"])
def test_cli_tune_baseline_methods_write_the_same_files(tmp_path, capsys, method):
    import json

    from jaxsus.cli import main

    out = tmp_path / method
    # popsize 4 on 2 roads x 0.3 s: the library CMA-ES and random search tests' batch (one
    # compiled program)
    argv = ["tune", "--method", method, "--popsize", "4", "--n-roads", "2", "--duration", "0.3",
            "--steps", "2", "--n-heldout", "2", "--heldout-duration", "0.3", "--heldout-every",
            "1", "--out", str(out), "--no-progress"]
    assert main(argv) == 0
    assert "training road-seconds" in capsys.readouterr().out
    held = json.loads((out / "heldout.json").read_text())
    assert held["settings"]["method"] == method
    assert held["settings"]["train_road_seconds"] == pytest.approx(2 * 4 * 2 * 0.3)
    jaxsus.VIC.from_json(str(out / "vic_tuned.json"))
    header = (out / "history.csv").read_text().splitlines()[0]
    assert "road_s" in header and "heldout_loss" in header
    assert not (out / "checkpoint.npz").exists()  # baselines are not checkpointed ...
    assert main(argv + ["--resume"]) == 2  # ... so --resume is refused
    assert "not checkpointed" in capsys.readouterr().err


def test_cli_tune_with_a_real_actuator_echoes_it_and_tunes_on_it(tmp_path, capsys):
    import json

    from jaxsus.cli import main
    from jaxsus.tuning import heldout_roads

    out = tmp_path / "act"
    # no monitoring during the step (--heldout-every 0: one compiled program fewer); the
    # final held-out report is what is checked
    assert main(["tune", "--actuator-bandwidth", "10", "--force-limit", "1500", "--n-roads", "2",
                 "--duration", "0.2", "--steps", "1", "--n-heldout", "2", "--heldout-duration",
                 "0.2", "--heldout-every", "0", "--out", str(out), "--no-progress"]) == 0
    assert "bandwidth 10 Hz, force limit 1500 N" in capsys.readouterr().out
    held = json.loads((out / "heldout.json").read_text())
    assert held["settings"]["actuator"]["bandwidth_hz"] == 10.0
    # The held-out rows are simulated with that actuator: recompute the tuned row directly.
    tuned = jaxsus.VIC.from_json(str(out / "vic_tuned.json"))
    model = jaxsus.Model(terrain=jaxsus.get_soil(), controller=tuned,
                         actuator=jaxsus.Actuator(bandwidth_hz=10.0, force_limit=1500.0))
    roads = heldout_roads(0, jaxsus.iso_road("C", 20.0), 2, 200, 1e-3)
    m = jaxsus.simulate(model, roads).metrics
    ctrl = held["scenarios"][0]["controllers"]["vic_tuned"]
    assert float(np.mean(m.rms_force)) == pytest.approx(ctrl["rms_force"]["mean"], rel=1e-10)


def _history_rows(path):
    """history.csv without its wall-time column (the one thing a rerun may change)."""
    rows = [ln.split(",") for ln in path.read_text().splitlines()]
    wall = rows[0].index("wall_s")
    return [[x for i, x in enumerate(r) if i != wall] for r in rows]


def test_cli_tune_interrupted_then_resumed_is_the_uninterrupted_run(tmp_path, capsys,
                                                                    monkeypatch):
    """Ctrl-C in the middle of `jaxsus tune` (a KeyboardInterrupt from inside step 2, with a
    checkpoint every step), then `--resume`: the files of the uninterrupted run, bit for bit
    (wall times aside). Exit 130 with the message naming the checkpoint; a changed setting
    or a torn checkpoint with --resume is one error line and writes nothing."""
    import functools
    import json

    import jaxsus.tuning as tuning
    import jaxsus.tuning.optimise as optimise
    from cli_check import assert_usage_error
    from jaxsus.cli import main

    monkeypatch.setattr(tuning, "tune", functools.partial(tuning.tune, checkpoint_every=1))
    base = ["tune", "--n-roads", "2", "--duration", "0.3", "--steps", "3", "--n-heldout", "2",
            "--heldout-duration", "0.3", "--no-progress"]  # the shapes of the CLI test above
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    assert main(base + ["--out", str(whole)]) == 0
    real, calls = optimise._update, []

    def interrupted(*a, **k):
        if len(calls) == 2:  # Ctrl-C during the third step, after two were checkpointed
            raise KeyboardInterrupt
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(optimise, "_update", interrupted)
    capsys.readouterr()
    assert main(base + ["--out", str(cut)]) == 130
    err = capsys.readouterr().err
    ck = cut / "checkpoint.npz"
    assert "Traceback" not in err
    assert err.splitlines() == [f"jaxsus: interrupted; finished steps are in {ck}: rerun the "
                                "command with --resume"]
    with np.load(ck) as z:
        assert int(z["step"]) == 2
    assert sorted(p.name for p in cut.iterdir()) == ["checkpoint.npz"]  # no results yet
    monkeypatch.setattr(optimise, "_update", real)
    # Refused, in one line, writing nothing: another setting, a torn checkpoint.
    assert_usage_error(capsys, base + ["--out", cut, "--resume", "--lr", "0.1"], tmp_path,
                       "belongs to a tuning run with other settings")
    assert_usage_error(capsys, base + ["--out", cut, "--resume", "--seed", "1"], tmp_path,
                       "belongs to a tuning run with other settings")
    torn = tmp_path / "torn"
    torn.mkdir()
    (torn / "checkpoint.npz").write_bytes(ck.read_bytes()[: ck.stat().st_size // 2])
    assert_usage_error(capsys, base + ["--out", torn, "--resume"], tmp_path,
                       "could not be read")
    # Resumed: the one missing step runs, and every file equals the uninterrupted run's.
    calls.clear()
    monkeypatch.setattr(optimise, "_update", lambda *a, **k: calls.append(1) or real(*a, **k))
    assert main(base + ["--out", str(cut), "--resume"]) == 0
    assert len(calls) == 1
    assert (cut / "vic_tuned.json").read_text() == (whole / "vic_tuned.json").read_text()
    assert _history_rows(cut / "history.csv") == _history_rows(whole / "history.csv")
    assert len(_history_rows(cut / "history.csv")) == 4  # header + 3 steps
    held = [json.loads((d / "heldout.json").read_text()) for d in (cut, whole)]
    assert held[0]["scenarios"] == held[1]["scenarios"]
    np.testing.assert_array_equal(*(np.load(d / "checkpoint.npz")["u"] for d in (cut, whole)))


def test_shipped_tuned_gains_beat_the_untuned_vic_on_heldout_roads(iso_c_roads):
    """jaxsus/data/vic_tuned.json (`jaxsus tune`'s defaults: ISO C at 20 m/s on soft
    ground, seed 0), read with jaxsus's data loader, scores better than the untuned `VIC()`
    under that run's objective (`Objective()`, relative to passive) on roads it never saw:
    tests/conftest.py's 4 roads, `generate_roads` seed 7 (tuning draws its roads from
    fold_in keys of seed 0). Measured: loss 0.417 tuned, 0.659 untuned, no penalty active;
    per road 0.36-0.45 tuned, 0.63-0.69 untuned (0.20 apart at least). Asserted: tuned
    below untuned by 0.15 (the margin is 0.24), by 0.1 on every road, with no penalty."""
    from jaxsus._data import TUNED_VIC, data_path

    tuned = jaxsus.VIC.from_json(str(data_path(TUNED_VIC)))
    assert tuned.to_dict() != VIC.to_dict()  # really other gains
    soil = jaxsus.get_soil()  # the default soil tune trains on
    m = {name: jaxsus.simulate(jaxsus.Model(terrain=soil, controller=c), iso_c_roads).metrics
         for name, c in (("passive", jaxsus.Passive()), ("untuned", VIC), ("tuned", tuned))}
    obj = Objective()
    loss = {k: float(obj(m[k], m["passive"])) for k in ("untuned", "tuned")}
    assert loss["tuned"] < loss["untuned"] - 0.15, loss
    terms = obj.terms(m["tuned"], m["passive"])
    assert all(float(terms[k]) == 0.0 for k in terms if k.startswith("penalty_")), terms
    per_road = {k: np.asarray(m[k].rms_body_acc) / np.asarray(m["passive"].rms_body_acc)
                for k in ("untuned", "tuned")}
    assert np.all(per_road["tuned"] < per_road["untuned"] - 0.1), per_road

