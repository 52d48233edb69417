"""Tuning any controller: the MLP policy, the skyhook space, and constraints held by the
augmented Lagrangian.

References: the MLP's force against a numpy forward pass written out from its parameter
file; its tuning gradient against central differences; the constrained skyhook optimum
against scipy's root finder (and the fixed penalty's optimum against scipy's scalar
minimiser) on the same loss.
"""

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize as so

import jaxsus
from jaxsus.cli import main
from jaxsus.tuning import MLPSpace, Objective, SkyhookSpace, default_space, heldout_roads

DT = 1e-3


def _numpy_force(d, dev, ahead, a_prev):
    """F of an MLP parameter file `d`, computed in numpy from the file alone: the inputs
    divided by `input_scale`, tanh hidden layers, a linear last layer, F_scale tanh(.)."""
    state = [dev["z_s"] - dev["z_u"], dev["v_s"], dev["z_u"] - dev["z_r"], dev["v_u"]]
    dec = d["decimation"]
    inc = list(np.asarray(ahead)[dec - 1::dec] - dev["z_r"]) if d["preview_steps"] else []
    s = np.asarray(state + inc + [a_prev]) / np.asarray(d["input_scale"])
    h = s
    for lay in d["layers"][:-1]:
        h = np.tanh(np.asarray(lay["weight"]) @ h + np.asarray(lay["bias"]))
    last = d["layers"][-1]
    out = float((np.asarray(last["weight"]) @ h)[0] + last["bias"][0])
    return d["force_scale_n"] * np.tanh(float(np.dot(d["linear"], s)) + out)


def _random_mlp(n_preview=20, decimation=5, seed=3):
    """An MLP with every weight nonzero (the start's last layer is zero: perturb it)."""
    design = jaxsus.preview_lqr(horizon=n_preview * DT, dt=DT)
    m = jaxsus.MLP.from_linear(design.K, design.K_preview, dt=DT, decimation=decimation,
                               width=6, depth=2, force_scale=3000.0, seed=seed)
    sp = MLPSpace.for_mlp(m)
    u = sp.from_controller(m) + np.random.default_rng(seed).normal(0, 5.0, sp.size)
    return sp.to_controller(jnp.asarray(u), m), sp


def test_force_is_the_parameter_files_network_computed_in_numpy():
    m, _ = _random_mlp()
    d = json.loads(json.dumps(m.to_dict()))  # through JSON text, as a user reads it
    rng = np.random.default_rng(0)
    for _ in range(5):
        dev = dict(zip(("z_s", "v_s", "z_u", "v_u", "z_r"), rng.normal(0, [0.01, 0.1, 0.005,
                                                                             0.2, 0.01])))
        ahead = dev["z_r"] + rng.normal(0, 0.01, 20)
        a_prev = float(rng.normal(0, 1.0))
        x = jaxsus.Deviation(**{k: jnp.asarray(v) for k, v in dev.items()},
                             preview=jnp.asarray(ahead))
        F = float(m.force(None, x, jnp.asarray(a_prev)))
        assert F == pytest.approx(_numpy_force(d, dev, ahead, a_prev), rel=1e-12, abs=1e-9)
        assert abs(F) < 3000.0
    # the file round-trips to the same pytree
    back = jaxsus.MLP.from_dict(d)
    assert jax.tree.all(jax.tree.map(lambda a, b: bool(np.array_equal(a, b)), m, back))


def test_a_linear_start_is_the_linear_law_smoothly_bounded(iso_c_roads):
    """From the LQR with a large force scale, the MLP is the LQR (tanh barely bends)."""
    lqr = jaxsus.LQR.design()
    m = jaxsus.MLP.from_linear(lqr.K, force_scale=1e7)
    # half the road's height: the wheel keeps contact; 2 x 300, the shape of the CLI
    # tests' held-out roads below (LQR's program compiled once for both)
    roads = 0.5 * iso_c_roads[:2, :300]
    a = jaxsus.simulate(jaxsus.Model(terrain=jaxsus.Rigid(), controller=m), roads).metrics
    b = jaxsus.simulate(jaxsus.Model(terrain=jaxsus.Rigid(), controller=lqr), roads).metrics
    np.testing.assert_allclose(np.asarray(a.rms_body_acc), np.asarray(b.rms_body_acc),
                               rtol=1e-6)
    # the preview kernel summed per block of d samples onto the block's last sample
    design = jaxsus.preview_lqr(horizon=0.02, dt=DT)
    m = jaxsus.MLP.from_linear(design.K, design.K_preview, decimation=5, force_scale=1e4)
    lin = np.asarray(m.linear) * 1e4 / 0.01  # back to N/m per previewed sample
    np.testing.assert_allclose(-lin[4:-1], design.K_preview.reshape(4, 5).sum(axis=1),
                               rtol=1e-12)


def test_mlp_tuning_gradient_matches_central_differences(iso_c_roads):
    m, sp = _random_mlp(n_preview=10, decimation=5)
    roads = iso_c_roads[:2, :300]
    model = jaxsus.Model(terrain=jaxsus.Rigid(), controller=m)

    def loss(u):
        c = sp.to_controller(u, m)
        met = jaxsus.simulate(eqx.tree_at(lambda mm: mm.controller, model, c), roads).metrics
        return jnp.mean(met.rms_body_acc ** 2) + 1e3 * jnp.mean(met.rms_tire_defl ** 2)

    u0 = jnp.asarray(sp.from_controller(m))
    g = np.asarray(jax.grad(loss)(u0))
    rng = np.random.default_rng(1)
    for _ in range(3):  # random directions through every kind of weight at once
        v = rng.normal(size=sp.size)
        v /= np.linalg.norm(v)
        h = 1e-4
        fd = (float(loss(u0 + h * v)) - float(loss(u0 - h * v))) / (2 * h)
        assert float(g @ v) == pytest.approx(fd, rel=1e-5, abs=1e-10 * np.abs(g).sum())


@pytest.mark.parametrize("kwargs,match", [
    (dict(width=0), "MLP.width must be an integer >= 1"),
    (dict(depth=0), "MLP.depth must be an integer >= 1"),
    (dict(decimation=0), "MLP.decimation must be an integer >= 1"),
    (dict(decimation=7), "MLP.decimation must divide the 20 previewed periods"),
    (dict(activation="sigmoid"), "MLP.activation must be one of"),
])
def test_bad_structures_are_refused(kwargs, match):
    with pytest.raises(jaxsus.JaxsusError, match=match):
        jaxsus.MLP.from_linear(np.ones(4), np.ones(20), **kwargs)


def test_skyhook_space_and_default_spaces():
    sp = SkyhookSpace()
    for c in (1.0, 5000.0, 19999.0):
        back = float(sp.to_controller(jnp.asarray(sp.from_controller(jaxsus.Skyhook(c))),
                                      jaxsus.Skyhook()).c_sky)
        assert back == pytest.approx(c, rel=1e-9)
    assert isinstance(default_space(jaxsus.Model(controller=jaxsus.Skyhook())), SkyhookSpace)
    m = jaxsus.MLP.from_linear(np.ones(4), width=3, depth=1)
    # 5 inputs: linear 5, hidden 3 x 5 + 3, out 3 + 1
    assert default_space(jaxsus.Model(controller=m)).size == 5 + 18 + 4
    with pytest.raises(jaxsus.JaxsusError, match="controller is a VIC, a Preview law"):
        default_space(jaxsus.Model())


def test_augmented_lagrangian_holds_a_constraint_the_fixed_penalty_breaks(tmp_path):
    """Skyhook on a rigid road, one fixed road set: minimise the RMS body acceleration
    relative to passive with the largest peak suspension deflection within 25 mm. The
    acceleration falls with c_sky and the peak grows, so the constrained optimum is the
    c_sky where the peak reaches 25 mm (scipy's brentq on the same loss). With a weak
    penalty (mu = 1) the fixed quadratic penalty's optimum (scipy's bounded minimiser)
    sits past it, violating the rattle space by lambda* / (2 mu); the augmented
    Lagrangian's tuner ends on the constraint (measured: fixed +6.1 %, tuned -0.9 %,
    c_sky 13 040 against 13 457 N s/m)."""
    from jaxsus.tuning import train_roads, tune
    from jaxsus.tuning.optimise import batched_terms

    model = jaxsus.Model(terrain=jaxsus.Rigid(), controller=jaxsus.Skyhook())
    road = jaxsus.iso_road("C", 20.0)
    sp = SkyhookSpace()
    obj = Objective(road_holding=False, rattle=0.025, penalty=1.0, margin_se=0.0,
                    dual_step=2.0)
    f = batched_terms(sp, obj, model)
    roads = (train_roads(0, 0, road, 2, 1000, DT),)

    def terms(c):
        t = f(np.asarray([sp.from_values([c])]), roads)
        return float(t["rel_rms_body_acc"][0]), float(t["max_peak_susp_defl_m"][0])

    c_star = so.brentq(lambda c: terms(c)[1] - 0.025, 3000.0, 19000.0, xtol=1.0)
    fixed = so.minimize_scalar(
        lambda c: terms(c)[0] + max(terms(c)[1] / 0.025 - 1, 0) ** 2,
        bounds=(3000.0, 19900.0), method="bounded", options={"xatol": 1.0}).x
    assert terms(fixed)[1] / 0.025 - 1 > 0.04  # the fixed penalty breaks the rattle space
    res = tune(model, road, space=sp, objective=obj, n_roads=2, n_steps=1000, steps=100,
               lr=0.05, fixed_roads=True, progress=False)
    peak = terms(float(res.vic.c_sky))[1]
    assert peak <= 0.025 and peak / 0.025 - 1 > -0.02, peak  # on the constraint
    assert float(res.vic.c_sky) == pytest.approx(c_star, rel=0.05)
    assert res.multipliers[0] > 0 and res.history[-1]["lambda_rattle"] > 0  # it was used
    # the multipliers are part of a checkpoint: killed after 60 steps (lambda > 0 by then)
    # and resumed, the run ends where the uninterrupted one did
    kw = dict(space=sp, objective=obj, n_roads=2, n_steps=1000, steps=100, lr=0.05,
              fixed_roads=True, progress=False, checkpoint=str(tmp_path / "ck.npz"))
    first = tune(model, road, stop_after=60, **kw)
    assert first.multipliers[0] > 0
    resumed = tune(model, road, **kw)
    np.testing.assert_array_equal(resumed.u, res.u)
    np.testing.assert_array_equal(resumed.multipliers, res.multipliers)


def test_cli_tunes_an_mlp_and_simulate_reads_its_file(tmp_path, capsys):
    out = tmp_path / "mlp"
    argv = ["tune", "--controller", "mlp", "--preview-horizon", "0.02", "--mlp-width", "4",
            "--mlp-depth", "1", "--mlp-decimation", "5", "--terrain", "rigid", "--n-roads",
            "2", "--duration", "0.3", "--steps", "2", "--n-heldout", "2",
            "--heldout-duration", "0.3", "--heldout-every", "0", "--out", str(out),
            "--no-progress"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    d = json.loads((out / "mlp_tuned.json").read_text())
    assert (d["width"], d["depth"], d["decimation"], d["preview_steps"]) == (4, 1, 5, 20)
    assert d["force_scale_n"] == 10000.0 and len(d["input_names"]) == 4 + 4 + 1
    held = json.loads((out / "heldout.json").read_text())
    sc = held["scenarios"][0]
    assert set(sc["controllers"]) == {"passive", "lqr", "preview_lqr", "mlp_start",
                                      "mlp_tuned"}
    # the held-out constraint report, beside the result: the tuned row's own figures
    tuned = sc["controllers"]["mlp_tuned"]
    assert sc["constraints"]["rattle"]["value"] == tuned["max_peak_susp_defl_m"]
    assert sc["constraints"]["road_holding"]["value"] == \
        tuned["rms_tire_defl"]["relative_to_passive"]
    assert sc["constraints"]["road_holding"]["holds"] == \
        (tuned["rms_tire_defl"]["relative_to_passive"] <= 1.0)
    assert "constraint road_holding" in printed and "--mlp-params" in printed
    # the file simulates through the CLI to the held-out row's numbers (every metric: the
    # held-out report's program; --metrics is tested in tests/test_metric_selection.py)
    roads = np.asarray(heldout_roads(0, jaxsus.iso_road("C", 20.0), 2, 300, DT))
    np.save(tmp_path / "held.npy", roads)
    assert main(["simulate", "--road", str(tmp_path / "held.npy"), "--controller", "mlp",
                 "--mlp-params", str(out / "mlp_tuned.json"), "--terrain", "rigid",
                 "--json"]) == 0
    sim = json.loads(capsys.readouterr().out)
    assert np.mean(sim["rms_body_acc"]) == pytest.approx(tuned["rms_body_acc"]["mean"],
                                                         rel=1e-10)


@pytest.mark.parametrize("method", ["gradient", "cma-es", "random"])
def test_cli_tunes_skyhook_by_every_method(tmp_path, capsys, method):
    out = tmp_path / method
    assert main(["tune", "--controller", "skyhook", "--method", method, "--popsize", "3",
                 "--terrain", "rigid", "--n-roads", "2", "--duration", "0.3", "--steps", "2",
                 "--n-heldout", "2", "--heldout-duration", "0.3", "--heldout-every", "0",
                 "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    c = json.loads((out / "skyhook_tuned.json").read_text())["c_sky"]
    assert 0.0 < c < 20000.0 and f"--skyhook-c {c:.6g}" in printed
    held = json.loads((out / "heldout.json").read_text())
    assert {"skyhook_start", "skyhook_tuned"} <= set(held["scenarios"][0]["controllers"])
    assert isinstance(held["constraints_hold"], bool)


def test_baselines_search_the_mlp_space():
    """CMA-ES (diagonal above 500 parameters: 1 286 here) and random search on an MLP:
    both run on the flattened weights and return an MLP of the start's structure."""
    from jaxsus.tuning import cma_es, random_search
    from jaxsus.tuning.baselines import CMA_DIAGONAL_ABOVE

    m = jaxsus.MLP.from_linear(jaxsus.LQR.design().K)  # no preview: 5 inputs, 32 x 2
    model = jaxsus.Model(terrain=jaxsus.Rigid(), controller=m)
    sp = MLPSpace.for_mlp(m)
    assert sp.size == 1286 > CMA_DIAGONAL_ABOVE
    road = jaxsus.iso_road("C", 20.0)
    kw = dict(n_roads=2, n_steps=200, seed=1, progress=False)
    res = cma_es(model, road, generations=2, popsize=4, **kw)
    assert len(res.history) == 2 and isinstance(res.controller, jaxsus.MLP)
    assert res.controller.width == 32 and not np.allclose(res.u, sp.from_controller(m))
    rs = random_search(model, road, evaluations=5, batch=5, **kw)
    assert isinstance(rs.controller, jaxsus.MLP) and len(rs.history) == 1
