"""Long runs in batches: same metrics as one call, one compilation, checkpoint and resume."""

import io

import numpy as np
import pytest

import jaxsus
from jaxsus import _batches
from jaxsus._progress import Progress


@pytest.fixture(scope="module")
def roads():
    return np.asarray(jaxsus.generate_roads(5, jaxsus.iso_road("C"), 7, 300, 1e-3))


@pytest.fixture(scope="module")
def model(soil):
    return jaxsus.Model(terrain=soil, controller=jaxsus.VIC())


def _assert_same(a, b, rtol=1e-14, comfort_rtol=1e-13):
    """Batches against one call: measured 1.3e-15 worst; the ISO 2631-1 comfort metrics 1.9e-14
    (the Wk filter's 0.4 Hz high pass, poles 1.8e-3 from z = 1, amplifies round-off)."""
    for k in jaxsus.METRIC_NAMES:
        tol = max(rtol, comfort_rtol) if k in ("wk_rms_body_acc", "vdv_body_acc") else rtol
        np.testing.assert_allclose(np.asarray(getattr(a, k)), np.asarray(getattr(b, k)),
                                   rtol=tol, atol=0, err_msg=k)


@pytest.mark.parametrize("batch_size", [1, 3, 7, 100])
def test_batches_equal_one_call(model, roads, batch_size):
    whole = jaxsus.simulate(model, roads).metrics
    got = jaxsus.simulate_batches(model, roads, batch_size=batch_size, progress=False)
    assert got.rms_body_acc.shape == (7,)
    _assert_same(got, whole)


def test_one_compilation_for_all_batches(count_compiles, model, roads):
    jaxsus.simulate_batches(model, roads[:3], batch_size=3, progress=False)  # warm: shape (3, 300)
    assert count_compiles(lambda: jaxsus.simulate_batches(  # 3 + 3 + 1 (padded)
        model, roads, batch_size=3, progress=False)) == 0


def test_interrupted_run_resumes_from_checkpoint(model, roads, tmp_path, monkeypatch):
    ck = tmp_path / "run.npz"
    calls = []
    real = _batches.simulate

    def flaky(*a, **k):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt  # as if the user pressed Ctrl-C in the third batch
        return real(*a, **k)

    monkeypatch.setattr(_batches, "simulate", flaky)
    with pytest.raises(KeyboardInterrupt):
        jaxsus.simulate_batches(model, roads, batch_size=2, checkpoint=str(ck), progress=False)
    with np.load(ck) as z:
        assert int(z["done"]) == 4  # two finished batches were saved
    monkeypatch.setattr(_batches, "simulate", lambda *a, **k: (calls.append(1), real(*a, **k))[1])
    calls.clear()
    got = jaxsus.simulate_batches(model, roads, batch_size=2, checkpoint=str(ck), progress=False)
    assert len(calls) == 2  # only roads 4-5 and 6 were simulated again
    _assert_same(got, jaxsus.simulate(model, roads).metrics)
    # A finished checkpoint returns its results without simulating anything.
    calls.clear()
    again = jaxsus.simulate_batches(model, roads, batch_size=2, checkpoint=str(ck),
                                    progress=False)
    assert calls == []
    _assert_same(again, got, rtol=0)


def test_resume_with_another_batch_size(model, roads, tmp_path, monkeypatch):
    """Running out of memory is the usual reason to change it: finished work is kept."""
    ck = str(tmp_path / "run.npz")
    real = _batches.simulate
    calls = []

    def flaky(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise MemoryError
        return real(*a, **k)

    monkeypatch.setattr(_batches, "simulate", flaky)
    with pytest.raises(MemoryError):
        jaxsus.simulate_batches(model, roads, batch_size=4, checkpoint=ck, progress=False)
    monkeypatch.setattr(_batches, "simulate", real)
    got = jaxsus.simulate_batches(model, roads, batch_size=2, checkpoint=ck, progress=False)
    _assert_same(got, jaxsus.simulate(model, roads).metrics)


def test_diverged_road_does_not_stop_the_others(model, roads):
    wild = roads.copy()
    wild[2] *= 1e200  # this road's sums overflow: its metrics are not finite
    with pytest.warns(RuntimeWarning, match=r"1 of 7 road\(s\) diverged.*road 2\b"):
        got = jaxsus.simulate_batches(model, wild, batch_size=3, progress=False)
    # The other 6 roads against one call on the unchanged 7 (its program is the tests'
    # above; every road is simulated on its own, so road 2 there changes none of them).
    ok = jaxsus.simulate(model, roads).metrics
    assert not all(np.isfinite(np.asarray(getattr(got, k))[2]) for k in jaxsus.METRIC_NAMES)
    for k in jaxsus.METRIC_NAMES:  # its batch-mates and the other batches are unaffected
        v = np.delete(np.asarray(getattr(got, k)), 2)
        np.testing.assert_allclose(v, np.delete(np.asarray(getattr(ok, k)), 2), rtol=1e-13)


def test_float32_roads_give_float32_metrics(model, roads):
    got = jaxsus.simulate_batches(model, roads.astype(np.float32), batch_size=4, progress=False)
    assert got.rms_body_acc.dtype == np.float32
    # float32 against float64: measured 1.5e-6 worst, asserted 2e-5; the comfort metrics
    # 4.7e-5 (the float32 Wk filter, tests/test_dynamics.py), asserted 3e-4.
    _assert_same(got, jaxsus.simulate(model, roads).metrics, rtol=2e-5, comfort_rtol=3e-4)


def test_checkpoint_of_another_run_is_refused(model, roads, tmp_path):
    ck = str(tmp_path / "run.npz")
    jaxsus.simulate_batches(model, roads[:2], batch_size=2, checkpoint=ck, progress=False)
    other = jaxsus.Model(terrain=model.terrain, controller=jaxsus.VIC(C_base=2000.0))
    with pytest.raises(jaxsus.JaxsusError, match="belongs to another run"):
        jaxsus.simulate_batches(other, roads[:2], batch_size=2, checkpoint=ck, progress=False)
    with pytest.raises(jaxsus.JaxsusError, match="belongs to another run"):
        jaxsus.simulate_batches(model, roads[:2] * 1.01, batch_size=2, checkpoint=ck,
                                progress=False)
    (tmp_path / "bad.npz").write_text("not a checkpoint")
    with pytest.raises(jaxsus.JaxsusError, match="could not be read"):
        jaxsus.simulate_batches(model, roads[:2], checkpoint=str(tmp_path / "bad.npz"),
                                progress=False)


@pytest.mark.parametrize("bad", [0, -3, 2.5, "many"])
def test_bad_batch_size(model, roads, bad):
    with pytest.raises(jaxsus.JaxsusError, match="batch_size must be an integer >= 1"):
        jaxsus.simulate_batches(model, roads, batch_size=bad, progress=False)


def test_bad_roads(model):
    with pytest.raises(jaxsus.JaxsusError, match="NaN or inf"):
        jaxsus.simulate_batches(model, np.array([[0.0, np.nan, 0.0]]), progress=False)
    with pytest.raises(jaxsus.JaxsusError, match="shape"):
        jaxsus.simulate_batches(model, np.zeros((2, 3, 4)), progress=False)


def test_progress_bar_text():
    s = io.StringIO()  # not a terminal: one line per `every_s`, and the last one always
    p = Progress(10, "simulate", "roads", stream=s, every_s=1e9, rate_scale=1000,
                 rate_unit="road-steps")
    p.update(3)
    p.update(6)  # within every_s of the first line: not printed
    p.update(10)
    p.close()
    lines = s.getvalue().splitlines()
    assert len(lines) == 2
    assert lines[0].startswith("simulate [#######.................] 3/10 roads")
    assert lines[1].startswith("simulate [########################] 10/10 roads")
    assert "M road-steps/s" in lines[1] and "left" not in lines[1]
    quiet = io.StringIO()
    Progress(10, "x", stream=quiet, enabled=False).update(10)
    assert quiet.getvalue() == ""
