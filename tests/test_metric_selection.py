"""`simulate(..., metrics=...)`: a selection computes the full run's values for the metrics
it keeps (to rounding: XLA may fuse the smaller program differently, so an FMA can round
once where the full program rounds twice), and compiles the others' work out of the scan."""

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsus
from jaxsus import _simulate
from jaxsus._comfort import wk_init

SELECTIONS = [jaxsus.CORE_METRICS, ("rms_body_acc",), ("wk_rms_body_acc", "rms_force"),
              ("vdv_body_acc",)]


@pytest.fixture(scope="module")
def model(soil):
    return jaxsus.Model(terrain=soil, controller=jaxsus.VIC())


@pytest.fixture(scope="module")
def full(model, iso_c_roads):
    return jaxsus.simulate(model, iso_c_roads).metrics


@pytest.mark.parametrize("names", SELECTIONS)
@pytest.mark.parametrize("devices", ["auto", None])  # sharded over 2 devices, and not
def test_selected_metrics_are_the_full_runs(model, iso_c_roads, full, names, devices):
    sel = jaxsus.simulate(model, iso_c_roads, metrics=names, devices=devices).metrics
    assert sel.names == tuple(k for k in jaxsus.METRIC_NAMES if k in names)
    for k in jaxsus.METRIC_NAMES:
        if k in names:
            # measured: bitwise for CORE_METRICS, 2e-16 otherwise, 8e-14 for the Wk metrics
            # (the lightly damped 0.4 Hz filter poles carry a 1-ulp change in a_s along)
            np.testing.assert_allclose(np.asarray(getattr(sel, k)),
                                       np.asarray(getattr(full, k)), rtol=1e-12, atol=0)
        else:
            assert getattr(sel, k) is None


def test_one_road_a_string_and_any_order(model, iso_c_roads):
    road = iso_c_roads[1]
    ref = jaxsus.simulate(model, road).metrics
    one = jaxsus.simulate(model, road, metrics="vdv_body_acc").metrics
    assert one.names == ("vdv_body_acc",)
    np.testing.assert_allclose(float(one.vdv_body_acc), float(ref.vdv_body_acc), rtol=1e-12)
    # order and repeats do not matter: the same canonical selection
    a = jaxsus.simulate(model, road, metrics=("peak_susp_defl", "rms_body_acc",
                                              "rms_body_acc")).metrics
    assert a.names == ("rms_body_acc", "peak_susp_defl")


def test_the_left_out_work_is_compiled_out(model, iso_c_roads):
    """Without the comfort and actuator metrics the scan no longer carries the Wk filter
    (its coefficients and delays) nor the four sums behind them."""
    m = _simulate.cast_model(model, iso_c_roads.dtype)

    def carried(names):  # the values each while loop of the lowered scan carries
        txt = jax.jit(lambda m, r: _simulate._scan_batch(m, r, False, None, names)).lower(
            m, iso_c_roads).as_text()
        return [ln.count("tensor<") for ln in txt.splitlines() if "stablehlo.while" in ln]

    n_wk = len(jax.tree.leaves(wk_init(model.dt, iso_c_roads.dtype, check_dt=False)))
    full, core = carried(None), carried(jaxsus.CORE_METRICS)
    assert len(full) == len(core) >= 1
    # The period loops (the blocks' loop and the periods' loop inside it) carry the
    # observers; the others (the exact contact's iterations) carry the same either way.
    periods = [i for i, (a, b) in enumerate(zip(full, core, strict=True)) if a != b]
    assert len(periods) >= 1
    assert all(full[i] - core[i] >= n_wk + 4 for i in periods)
    assert all(full[i] == core[i] for i in range(len(full)) if i not in periods)
    assert all(full[i] == max(full) or full[i] > min(full) for i in periods)


def test_gradient_of_a_selection_is_the_full_runs(model, iso_c_roads):
    """The gradient program differs (fusion), so agreement is to rounding, not bitwise."""
    def loss(c_base, names):
        m = eqx.tree_at(lambda m: m.controller.C_base, model, c_base)
        return jnp.mean(jaxsus.simulate(m, iso_c_roads, metrics=names,
                                        remat_segment=100).metrics.rms_body_acc)

    c0 = jnp.asarray(model.controller.C_base)
    g_full = jax.grad(loss)(c0, None)
    g_sel = jax.grad(loss)(c0, ("rms_body_acc",))
    np.testing.assert_allclose(float(g_sel), float(g_full), rtol=1e-12)
    h = 1e-5 * float(c0)  # and both are the finite difference's
    fd = (loss(c0 + h, ("rms_body_acc",)) - loss(c0 - h, ("rms_body_acc",))) / (2 * h)
    np.testing.assert_allclose(float(g_sel), float(fd), rtol=1e-5)


def test_a_selection_under_vmap_over_models(model, iso_c_roads):
    cs = jnp.asarray([1000.0, 2000.0])
    f = jax.vmap(lambda c: jaxsus.simulate(eqx.tree_at(lambda m: m.controller.C_base, model, c),
                                           iso_c_roads, metrics="rms_susp_defl",
                                           devices=None).metrics)
    out = f(cs)
    assert out.names == ("rms_susp_defl",) and out.rms_susp_defl.shape == (2, 4)
    for i, c in enumerate(cs):
        ref = jaxsus.simulate(eqx.tree_at(lambda m: m.controller.C_base, model, c), iso_c_roads,
                              devices=None).metrics.rms_susp_defl
        np.testing.assert_allclose(np.asarray(out.rms_susp_defl[i]), np.asarray(ref),
                                   rtol=1e-14)


def test_trajectory_keeps_the_weighted_signal(model, iso_c_roads):
    """The trajectory's a_w needs the Wk filter: it still runs when only a trajectory uses it."""
    a = jaxsus.simulate(model, iso_c_roads[0], metrics=jaxsus.CORE_METRICS, trajectory=True)
    b = jaxsus.simulate(model, iso_c_roads[0], trajectory=True)
    np.testing.assert_allclose(np.asarray(a.trajectory.a_w), np.asarray(b.trajectory.a_w),
                               rtol=1e-14, atol=1e-15)
    assert a.metrics.wk_rms_body_acc is None


def test_helpers_skip_the_left_out_metrics(model, iso_c_roads, full):
    sel = jaxsus.simulate(model, iso_c_roads, metrics=("rms_body_acc", "rms_force")).metrics
    assert set(sel.as_dict()) == {"rms_body_acc", "rms_force"}
    rel = sel.relative_to(full)  # present only where both have the metric
    assert rel.names == ("rms_body_acc", "rms_force")
    np.testing.assert_allclose(np.asarray(rel.rms_body_acc), np.ones(4), rtol=1e-14)
    assert full.relative_to(sel).names == rel.names
    mean = sel.mean()
    assert mean.names == sel.names and mean.rms_force.shape == ()
    assert bool(sel.all_finite())
    assert full.select(jaxsus.CORE_METRICS).names == jaxsus.CORE_METRICS


@pytest.mark.parametrize("bad, match", [(("rms_acc",), "unknown name"), ((), "empty"),
                                        (("rms_body_acc", 3), "unknown name")])
def test_bad_selection_names_the_parameter_and_the_valid_names(model, iso_c_roads, bad, match):
    with pytest.raises(jaxsus.JaxsusError, match=match) as e:
        jaxsus.simulate(model, iso_c_roads, metrics=bad)
    assert "metrics must be" in str(e.value) and "vdv_body_acc" in str(e.value)


@pytest.mark.parametrize("devices", ["auto", None])
def test_a_diverged_selection_still_raises(devices):
    model = jaxsus.Model(controller=jaxsus.LQR(K=[0.0, -3e5, 0.0, 0.0]))  # destabilising
    roads = jaxsus.generate_roads(0, jaxsus.iso_road("C"), 2, 20000, 1e-3)
    with pytest.raises(jaxsus.JaxsusError, match="non-finite metrics"):
        jaxsus.simulate(model, roads, metrics="rms_susp_defl", devices=devices)


def test_batches_with_a_selection_resume_and_refuse_another_selection(model, iso_c_roads,
                                                                       full, tmp_path):
    roads = np.asarray(iso_c_roads)
    ck = str(tmp_path / "core.npz")
    got = jaxsus.simulate_batches(model, roads, metrics=jaxsus.CORE_METRICS, batch_size=3,
                                  checkpoint=ck, progress=False)
    assert got.names == jaxsus.CORE_METRICS and got.wk_rms_body_acc is None
    for k in got.names:
        np.testing.assert_allclose(getattr(got, k), np.asarray(getattr(full, k)), rtol=1e-14)
    again = jaxsus.simulate_batches(model, roads, metrics=jaxsus.CORE_METRICS, batch_size=3,
                                    checkpoint=ck, progress=False)  # finished: read back
    np.testing.assert_array_equal(again.rms_body_acc, got.rms_body_acc)
    with pytest.raises(jaxsus.JaxsusError, match="another run"):
        jaxsus.simulate_batches(model, roads, batch_size=3, checkpoint=ck, progress=False)


def test_cli_simulate_with_core_metrics(capsys, model, iso_c_roads, full, tmp_path):
    from jaxsus.cli import main

    road = tmp_path / "roads.npy"
    np.save(road, np.asarray(iso_c_roads))
    out = tmp_path / "m.json"
    assert main(["simulate", "--road", str(road), "--controller", "vic", "--metrics", "core",
                 "--out", str(out), "--no-progress"]) == 0
    table = capsys.readouterr().out
    head = next(ln for ln in table.splitlines() if ln.split()[:1] == ["road"])
    assert head.split() == ["road", *jaxsus.CORE_METRICS]
    data = json.loads(out.read_text())
    assert set(data) == {"units", "actuator", "end_stops", *jaxsus.CORE_METRICS}
    assert set(data["units"]) == set(jaxsus.CORE_METRICS)
    for k in jaxsus.CORE_METRICS:
        np.testing.assert_allclose(data[k], np.asarray(getattr(full, k)), rtol=1e-14)
    assert main(["simulate", "--road", str(road), "--metrics", "rms_body_acc, vdv_body_acc",
                 "--json", "--no-progress"]) == 0
    assert set(json.loads(capsys.readouterr().out)) == {"rms_body_acc", "vdv_body_acc",
                                                         "actuator", "end_stops"}
    assert main(["simulate", "--road", str(road), "--metrics", "rms_acc"]) != 0
    err = capsys.readouterr().err
    assert "--metrics must be all, core or comma-separated names" in err and "rms_acc" in err
