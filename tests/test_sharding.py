"""The road batch sharded over devices gives the unsharded results; no recompiles."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsus


def test_suite_runs_on_two_devices():
    assert jax.local_device_count() == 2  # conftest: jaxsus.use_host_devices(2)


@pytest.mark.parametrize("n_roads", [4, 5])  # 5: padded to a multiple of the device count
def test_sharded_equals_unsharded(soil, n_roads):
    roads = jaxsus.generate_roads(2, jaxsus.iso_road("D", 15.0), n_roads, 800, 1e-3)
    model = jaxsus.Model(terrain=soil, controller=jaxsus.VIC())
    a = jaxsus.simulate(model, roads, trajectory=True, devices="auto")
    b = jaxsus.simulate(model, roads, trajectory=True, devices=None)
    for k in jaxsus.METRIC_NAMES:  # measured: bitwise equal (each road is on one device)
        np.testing.assert_allclose(np.asarray(getattr(a.metrics, k)),
                                   np.asarray(getattr(b.metrics, k)), rtol=1e-14, atol=0)
    np.testing.assert_allclose(np.asarray(a.trajectory.a_s), np.asarray(b.trajectory.a_s),
                               rtol=1e-14, atol=1e-16)
    assert a.metrics.rms_body_acc.shape == (n_roads,)


def test_sharded_gradient_equals_unsharded(soil):
    roads = jaxsus.generate_roads(4, jaxsus.iso_road("C"), 4, 400, 1e-3)
    model = jaxsus.Model(terrain=soil, controller=jaxsus.VIC())

    def loss(c, devices):
        m = eqx.tree_at(lambda m: m.controller.C_base, model, c)
        return jnp.mean(jaxsus.simulate(m, roads, devices=devices, remat_segment=100)
                        .metrics.rms_body_acc)

    g_sharded = jax.grad(loss)(2500.0, "auto")
    g_single = jax.grad(loss)(2500.0, None)
    # measured 1.1e-15 (the mean over roads sums in another order)
    assert float(g_sharded) == pytest.approx(float(g_single), rel=1e-13, abs=0)


def test_diverged_sharded_run_raises():
    model = jaxsus.Model(controller=jaxsus.LQR(K=[0.0, -3e5, 0.0, 0.0]))
    roads = jaxsus.generate_roads(0, jaxsus.iso_road("C"), 2, 20000, 1e-3)
    with pytest.raises(jaxsus.JaxsusError, match="non-finite metrics"):
        jaxsus.simulate(model, roads, devices="auto")


@pytest.mark.parametrize("devices", ["auto", None])
def test_second_call_does_not_recompile(count_compiles, soil, devices):
    road = jaxsus.iso_road("C")
    model = jaxsus.Model(terrain=soil, controller=jaxsus.VIC())
    # A shape no other test uses, so the first call must compile here.
    first = jaxsus.generate_roads(0, road, 4, 317, 1e-3)
    other = jaxsus.generate_roads(1, road, 4, 317, 1e-3)
    assert count_compiles(lambda: jaxsus.simulate(model, first, devices=devices)
                           .metrics) > 0
    # New roads of the same shape and new gain values: same compiled program.
    model2 = eqx.tree_at(lambda m: (m.controller.C_base, m.vehicle.k_s), model, (3000.0, 35e3))
    assert count_compiles(lambda: jaxsus.simulate(model2, other, devices=devices)
                           .metrics) == 0


def test_loops_of_means_ratios_and_loss_terms_of_sharded_metrics_finish():
    """XLA's CPU runtime deadlocks once more than 32 programs over several devices are
    queued unfinished (its per-device in-flight cap; docs/performance.md, "Sharded
    runs"). The quickstart notebook's loop, `mean()` and `relative_to(...).mean()` of
    sharded metrics with one value read per round, queued one program per metric (about
    40 a round) and hung that way (measured: within the first rounds, every try). A
    tuning loss's `terms` called on sharded metrics (a test of the loss, an experiment's
    summary) queued about 60 and aborted a suite worker once. With one program per call
    (`all_finite()` and both losses' `terms` too) the rounds finish; the values are
    numpy's."""
    from jaxsus.tuning import LQObjective, Objective

    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("roads",))
    sharded = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("roads"))
    rng = np.random.default_rng(0)
    vals = {k: rng.uniform(0.5, 2.0, 4) for k in jaxsus.METRIC_NAMES}
    refs = {k: rng.uniform(0.5, 2.0, 4) for k in jaxsus.METRIC_NAMES}
    m, ref = (jaxsus.Metrics.from_values({k: jax.device_put(v, sharded) for k, v in d.items()})
              for d in (vals, refs))
    assert len(m.rms_body_acc.sharding.device_set) == 2
    obj, lq = Objective(), LQObjective()
    for _ in range(40):
        mean, rel, finite = m.mean(), m.relative_to(ref).mean(), m.all_finite()
        terms, lq_terms = obj.terms(m, ref), lq.terms(m)
        float(mean.rms_body_acc)
    assert bool(finite)
    assert float(terms["rel_rms_tire_defl"]) == pytest.approx(
        np.mean(vals["rms_tire_defl"] / refs["rms_tire_defl"]), rel=1e-15, abs=0)
    assert float(terms["max_peak_susp_defl_m"]) == np.max(vals["peak_susp_defl"])
    assert float(lq_terms["lq_acc"]) == pytest.approx(
        lq.q1 * np.mean(vals["rms_body_acc"] ** 2), rel=1e-15, abs=0)
    for k in jaxsus.METRIC_NAMES:
        assert float(getattr(mean, k)) == pytest.approx(np.mean(vals[k]), rel=1e-15, abs=0)
        assert float(getattr(rel, k)) == pytest.approx(np.mean(vals[k] / refs[k]), rel=1e-15,
                                                       abs=0)


def test_shard_roads_places_blocks_and_changes_no_result(soil):
    roads = np.asarray(jaxsus.generate_roads(3, jaxsus.iso_road("D", 15.0), 4, 500, 1e-3))
    model = jaxsus.Model(terrain=soil, controller=jaxsus.VIC())
    placed = jaxsus.shard_roads(roads)
    assert len(placed.sharding.device_set) == 2 and placed.dtype == roads.dtype
    np.testing.assert_array_equal(np.asarray(placed), roads)
    # one block of roads per device: each device holds 2 whole roads
    assert [s.data.shape for s in placed.addressable_shards] == [(2, 500), (2, 500)]
    # already placed: used in place, not copied again
    from jaxsus._sharding import place_roads, road_mesh
    assert place_roads(placed, road_mesh()) is placed
    ref = jaxsus.simulate(model, roads, devices=None).metrics
    for r in (placed, roads, jnp.asarray(roads)):  # placed; numpy; on one device
        got = jaxsus.simulate(model, r).metrics
        for k in jaxsus.METRIC_NAMES:  # measured: bitwise equal
            np.testing.assert_allclose(np.asarray(getattr(got, k)),
                                       np.asarray(getattr(ref, k)), rtol=1e-14, atol=0)
    one = jaxsus.shard_roads(roads, devices=None)
    assert len(one.sharding.device_set) == 1
    assert jaxsus.shard_roads(roads.astype(np.int64)).dtype == jnp.result_type(float)


def test_shard_roads_rejects_what_it_cannot_place():
    roads = np.zeros((3, 10))
    with pytest.raises(jaxsus.JaxsusError, match=r"n_roads \(3\) must be a multiple of the "
                                                 r"number of devices \(2\)"):
        jaxsus.shard_roads(roads)
    with pytest.raises(jaxsus.JaxsusError, match="shape"):
        jaxsus.shard_roads(np.zeros(10))
    with pytest.raises(jaxsus.JaxsusError, match="NaN or inf"):
        jaxsus.shard_roads(np.full((2, 10), np.nan))


@pytest.mark.parametrize("n_roads", [4, 5])
def test_roads_traced_in_the_callers_jit_are_sharded(soil, n_roads):
    # Inside the caller's jit the roads are tracers: the compiled run places them itself.
    roads = jaxsus.generate_roads(5, jaxsus.iso_road("C"), n_roads, 300, 1e-3)
    model = jaxsus.Model(terrain=soil, controller=jaxsus.VIC())
    f = jax.jit(lambda r: jaxsus.simulate(model, r).metrics.rms_body_acc)
    ref = jaxsus.simulate(model, roads, devices=None).metrics.rms_body_acc
    np.testing.assert_allclose(np.asarray(f(roads)), np.asarray(ref), rtol=1e-14, atol=0)
    if n_roads % 2 == 0:
        np.testing.assert_allclose(np.asarray(f(jaxsus.shard_roads(roads))), np.asarray(ref),
                                   rtol=1e-14, atol=0)
