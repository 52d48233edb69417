"""`jaxsus montecarlo`: segment-wise roads equal `generate_roads`, rows equal `simulate`, the
linear-system scaling law, resume, JSON keys, and one-line errors."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import t as student_t

import jaxsus
import jaxsus.montecarlo as mc
from jaxsus._road import NOISE_BLOCK, road_segment, road_stream, road_stream_next
from jaxsus.cli import main
from png_check import assert_drawn_png

# One shape for every run here (4 roads in batches of 3, 500 periods in segments of 128:
# a padded batch and a short last segment), so each model compiles once for the file.
RUN = dict(n_roads=4, duration=0.5, seed=5, batch_size=3, segment=128, progress=False)
CLI_RUN = ["--n-roads", "4", "--duration", "0.5", "--seed", "5", "--batch-size", "3",
           "--segment", "128", "--no-progress"]
N_STEPS = 500
# Metrics that are positively homogeneous of degree 1 in the road for a linear car:
# scaling the road by s scales them by s (RMS, peak, Wk RMS, VDV = (sum a_w^4 dt)^(1/4)).
DEGREE_ONE = ("rms_body_acc", "rms_susp_defl", "peak_susp_defl", "rms_tire_defl",
              "wk_rms_body_acc", "vdv_body_acc")


def test_a_realisation_depends_on_neither_the_batch_nor_the_length():
    road = jaxsus.iso_road("C", 20.0)
    # The suite's usual road shapes (4 x 2000 as tests/conftest.py's iso_c_roads, 2 x 300):
    # programs the other files compile too.
    long = np.asarray(jaxsus.generate_roads(5, road, 4, 2000, 1e-3))
    short = np.asarray(jaxsus.generate_roads(5, road, 2, 300, 1e-3))
    np.testing.assert_array_equal(long[1, :300], short[1])


def test_the_noise_is_white_and_unit_across_blocks():
    """The white noise behind the OU recursion, recovered from the samples: unit variance,
    no correlation between neighbours, also across the boundary of two noise blocks."""
    road, dt = jaxsus.iso_road("C", 20.0), 1e-3
    z = np.asarray(jaxsus.generate_roads(2, road, 512, 2 * NOISE_BLOCK + 2, dt))
    a = 2 * np.pi * float(road.f_min)
    phi = np.exp(-a * dt)
    sd = float(road.sigma) * np.sqrt((1 - phi**2) / (2 * a))
    xi = (z[:, 1:] - phi * z[:, :-1]) / sd  # xi_k, k = 0 .. 2 NOISE_BLOCK
    assert abs(xi.var() - 1.0) < 0.02  # 2.6e5 draws: sd of the variance estimate 0.003
    assert abs(xi.mean()) < 0.01
    lag1 = np.mean(xi[:, :-1] * xi[:, 1:])
    assert abs(lag1) < 0.01
    # the last draw of block 0 and the first of block 1, over 512 roads: sd 1/sqrt(512)
    across = np.corrcoef(xi[:, NOISE_BLOCK - 1], xi[:, NOISE_BLOCK])[0, 1]
    assert abs(across) < 4 / np.sqrt(512)
    # block 1 is not block 0 again
    assert not np.allclose(xi[:, :NOISE_BLOCK], xi[:, NOISE_BLOCK:2 * NOISE_BLOCK])


@pytest.mark.parametrize("i,start,stop", [(0, 0, 9000), (2, 0, 1), (2, 1, 2), (1, 4095, 4097),
                                          (1, 255, 258), (3, 8200, 9000), (3, 8999, 9000)])
def test_road_segment_is_generate_roads_bit_for_bit(i, start, stop):
    road = jaxsus.iso_road("D", 17.0)
    ref = np.asarray(jaxsus.generate_roads(4, road, 4, 9000, 1e-3))
    np.testing.assert_array_equal(np.asarray(road_segment(4, road, i, start, stop, 1e-3)),
                                  ref[i, start:stop])


def test_road_stream_in_segments_is_the_whole_road():
    # A typed key, a float32 cast and uneven segments: still the same realisation.
    key, road = jax.random.key(11), jaxsus.iso_road("B", 8.0, f_min=0.05)
    ref = np.asarray(jaxsus.generate_roads(key, road, 3, 1000, 2e-3, dtype=jnp.float32))
    s, parts = road_stream(key, 2), []
    for n in (1, 999):
        s, z = road_stream_next(s, road, n, 2e-3)
        parts.append(np.asarray(z, np.float32))
    np.testing.assert_array_equal(np.concatenate(parts), ref[2])


def test_t975_against_scipy():
    for df in (1, 2, 3, 5, 9, 10, 11, 30, 100, 65535):
        assert mc.t975(df) == pytest.approx(student_t.ppf(0.975, df), abs=1e-5), df


@pytest.fixture(scope="module")
def soft_vic():
    return mc.montecarlo(["C"], [20.0], ["soft"], ["passive", "vic"], **RUN)


def test_rows_equal_simulate_on_generate_roads(soft_vic):
    roads = jaxsus.generate_roads(RUN["seed"], jaxsus.iso_road("C", 20.0), 4, N_STEPS, 1e-3)
    soil = jaxsus.get_soil()
    direct = {c: jaxsus.simulate(jaxsus.Model(terrain=soil, controller=ctrl),
                                 roads).metrics.as_dict()
              for c, ctrl in (("passive", jaxsus.Passive()), ("vic", jaxsus.VIC()))}
    for row in soft_vic.rows:
        m = direct[row["controller"]]
        per_road = soft_vic.metrics["C", 20.0, "soft", row["controller"]]
        assert row["n_roads"] == 4
        for k in jaxsus.METRIC_NAMES:
            # Measured 5e-14 relative at worst (the same operations, fused differently).
            np.testing.assert_allclose(per_road[k], m[k], rtol=1e-12, atol=1e-300)
            x = np.asarray(m[k])
            assert row["mean"][k] == pytest.approx(x.mean(), rel=1e-12, abs=1e-300)
            half = student_t.ppf(0.975, 3) * x.std(ddof=1) / 2.0
            np.testing.assert_allclose(row["ci95"][k], [x.mean() - half, x.mean() + half],
                                       rtol=1e-5, atol=1e-12)
            p = np.asarray(direct["passive"][k])
            if np.all(p != 0):  # docs/model.md 12.1: mean of per-road ratios
                assert row["relative_to_passive"][k] == pytest.approx(np.mean(x / p), rel=1e-12)
            else:  # passive does no work: no ratio
                assert row["relative_to_passive"][k] is None


def test_rigid_passive_scales_as_sqrt_of_roughness_times_speed():
    """RMS response of the passive car on a rigid road ~ sqrt(G_d v), exactly.

    Why exactly: the road is z_r' = -2 pi f_min z_r + sigma w with f_min in Hz (a temporal
    cut-off that does not move with v) and sigma = pi n0 sqrt(2 G_d v) (docs/model.md 3.2).
    With common random numbers (the same seed) every class and speed sees sigma times one
    normalised path: road(G_d, v) = sqrt(G_d v / G_d' v') road(G_d', v') to round-off. The
    passive car on rigid ground (no lift-off on these roads) is linear and starts at its
    equilibrium on z_r = 0, so every response scales by that factor. (With a spatial cut-off
    n_min, or waviness w != 2, the temporal PSD would change shape with v, and RMS ~ sqrt(v)
    would only hold approximately; with w = 2 and a temporal f_min it is exact.)
    Classes are G_d x4 apart (factor 2); 10 -> 40 m/s is also a factor 2.
    """
    res = mc.montecarlo(["A", "B", "C"], [10.0, 40.0], ["rigid"], ["passive"], **RUN)
    m = res.metrics
    keys = [k for k in DEGREE_ONE if k in jaxsus.METRIC_NAMES]
    assert "rms_body_acc" in keys
    for k in keys:
        for lo, hi in (("A", "B"), ("B", "C")):
            for v in (10.0, 40.0):
                np.testing.assert_allclose(m[hi, v, "rigid", "passive"][k],
                                           2.0 * m[lo, v, "rigid", "passive"][k], rtol=1e-9)
        for c in "ABC":
            np.testing.assert_allclose(m[c, 40.0, "rigid", "passive"][k],
                                       2.0 * m[c, 10.0, "rigid", "passive"][k], rtol=1e-9)
    # The rows follow: means in the same ratio, relative-to-passive 1.
    rows = {(r["class"], r["speed"]): r for r in res.rows}
    assert rows["C", 40.0]["mean"]["rms_body_acc"] == pytest.approx(
        8.0 * rows["A", 10.0]["mean"]["rms_body_acc"], rel=1e-9)
    assert rows["B", 10.0]["relative_to_passive"]["rms_body_acc"] == 1.0


def test_passive_is_run_when_not_asked_for():
    res = mc.montecarlo(["C"], [20.0], ["rigid"], ["lqr"], **RUN)
    assert [r["controller"] for r in res.rows] == ["lqr"]
    lqr, ref = res.metrics["C", 20.0, "rigid", "lqr"], res.metrics["C", 20.0, "rigid", "passive"]
    rel = res.rows[0]["relative_to_passive"]["rms_body_acc"]
    assert rel == pytest.approx(np.mean(lqr["rms_body_acc"] / ref["rms_body_acc"]), rel=1e-12)
    assert 0.0 < rel < 1.0


def _assert_rows_equal(a, b):
    assert len(a) == len(b)
    for ra, rb in zip(a, b):
        assert {k: ra[k] for k in ("class", "speed", "terrain", "controller", "n_roads")} == {
            k: rb[k] for k in ("class", "speed", "terrain", "controller", "n_roads")}
        for part in ("mean", "ci95", "relative_to_passive"):
            assert list(ra[part]) == list(rb[part])
            for k in ra[part]:
                x, y = (np.array(r[part][k], dtype=float) for r in (ra, rb))  # None -> nan
                np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-300, equal_nan=True)


def test_resume_from_checkpoint_gives_the_same_rows(tmp_path, monkeypatch):
    args = (["A", "C"], [20.0], ["rigid"], ["passive"])
    whole = mc.montecarlo(*args, **RUN)
    ck = tmp_path / "mc.npz"
    real, calls = mc._run_batch, []

    def interrupted(*a, **k):  # stop after two of the four batches
        if len(calls) == 2:
            raise KeyboardInterrupt
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(mc, "_run_batch", interrupted)
    with pytest.raises(KeyboardInterrupt):
        mc.montecarlo(*args, **RUN, checkpoint=str(ck))
    monkeypatch.setattr(mc, "_run_batch", real)
    with np.load(ck) as z:
        assert int(z["done"]) == 4  # the first class's 4 roads (batches of 3 and 1)
    # Resumed with another batch size: the same rows (to the few ulp a different vmap
    # width may change).
    resumed = mc.montecarlo(*args, **{**RUN, "batch_size": 2}, checkpoint=str(ck))
    _assert_rows_equal(resumed.rows, whole.rows)
    # A checkpoint of another run is refused, in one line.
    with pytest.raises(jaxsus.JaxsusError, match="belongs to another run"):
        mc.montecarlo(*args, **{**RUN, "seed": 6}, checkpoint=str(ck))


def test_json_keys_as_documented(capsys, tmp_path):
    out_dir = tmp_path / "out"
    code = main(["montecarlo", "--classes", "C", "--speeds", "20", "--terrain", "rigid",
                 "--controllers", "passive", "lqr", *CLI_RUN, "--json", "--out", str(out_dir)])
    out, err = capsys.readouterr()
    assert code == 0, err
    d = json.loads(out)  # stdout is the JSON object alone
    assert set(d) == {"rows", "config"}
    assert [(r["class"], r["speed"], r["terrain"], r["controller"]) for r in d["rows"]] == [
        ("C", 20.0, "rigid", "passive"), ("C", 20.0, "rigid", "lqr")]
    for r in d["rows"]:
        assert set(r) == {"class", "speed", "terrain", "controller", "n_roads", "mean", "ci95",
                          "relative_to_passive"}
        assert r["n_roads"] == 4
        for part in ("mean", "ci95", "relative_to_passive"):
            assert tuple(r[part]) == jaxsus.METRIC_NAMES
        assert all(len(v) == 2 and v[0] <= r["mean"][k] <= v[1] for k, v in r["ci95"].items())
    assert d["rows"][1]["relative_to_passive"]["mean_abs_power"] is None  # passive: 0 W
    # The numbers the figure draws (mean and 95 % interval per row): separate `simulate`
    # calls on `generate_roads` of the same seed, and Student's t from scipy.
    roads = jaxsus.generate_roads(5, jaxsus.iso_road("C", 20.0), 4, N_STEPS, 1e-3)
    for r, ctrl in zip(d["rows"], (jaxsus.Passive(), jaxsus.LQR.design())):
        m = jaxsus.simulate(jaxsus.Model(terrain=jaxsus.Rigid(), controller=ctrl),
                            roads).metrics.as_dict()
        for k in jaxsus.METRIC_NAMES:
            x = np.asarray(m[k])
            assert r["mean"][k] == pytest.approx(x.mean(), rel=1e-12, abs=1e-300), k
            half = student_t.ppf(0.975, 3) * x.std(ddof=1) / 2.0
            np.testing.assert_allclose(r["ci95"][k], [x.mean() - half, x.mean() + half],
                                       rtol=1e-5, atol=1e-12, err_msg=k)
    assert json.loads((out_dir / "montecarlo.json").read_text()) == d
    # One panel row per main metric and the range maps, 11 in wide at 100 dpi; both
    # controllers' lines drawn.
    n_panels = sum(k in jaxsus.METRIC_NAMES for k in mc.MAIN_METRICS) + mc.RANGE_MAP_ROWS
    assert_drawn_png(out_dir / "montecarlo_rigid.png", figsize=(11, 2.6 * n_panels + 0.6),
                     dpi=100, colours=("0.35", "tab:blue"))
    # The table: one line per row in each of the two tables.
    code = main(["montecarlo", "--classes", "C", "--speeds", "20", "--terrain", "rigid",
                 "--controllers", "passive", *CLI_RUN])
    out = capsys.readouterr().out
    assert code == 0 and "relative to passive" in out
    assert sum(ln.split()[:4] == ["C", "20", "rigid", "passive"] for ln in out.splitlines()) == 2


@pytest.mark.parametrize("kw,match", [
    (dict(classes=[]), "classes: need at least one value"),
    (dict(classes=["Z"]), "road class must be one of A-H"),
    (dict(speeds=[-1.0]), "speeds must be > 0"),
    (dict(speeds=[20.0, 20.0]), "duplicate values"),
    (dict(terrains=["mud"]), "terrain must be one of"),
    (dict(controllers=["pid"]), "controller must be one of"),
    (dict(n_roads=0), "n_roads must be an integer >= 1"),
    (dict(duration=0.001), "under two periods"),
    (dict(segment=0), "segment must be an integer >= 1"),
    (dict(vic=jaxsus.VIC()), "'vic' is not among the controllers"),
    (dict(checkpoint="run.txt"), "checkpoint must be a .npz file"),
])
def test_bad_input_refused(kw, match):
    args = dict(classes=["C"], speeds=[20.0], terrains=["rigid"], controllers=["passive"],
                **{**RUN, "duration": 0.5})
    args.update(kw)
    with pytest.raises(jaxsus.JaxsusError, match=match) as e:
        mc.montecarlo(args.pop("classes"), args.pop("speeds"), args.pop("terrains"),
                      args.pop("controllers"), **args)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("argv,match", [
    (["--classes", "Z"], "--classes: each must be one of A-H"),
    (["--speeds", "-5"], "--speeds must be > 0"),
    (["--terrain", "mud"], "invalid choice: 'mud'"),
    (["--controllers", "pid"], "invalid choice: 'pid'"),
    (["--n-roads", "0"], "--n-roads must be >= 1"),
    (["--vic-params", "{vic}", "--controllers", "passive"], "only applies when"),
    (["--checkpoint", "run.txt"], "--checkpoint must be a .npz file"),
    (["--soil", "mud"], "unknown soil 'mud'"),
])
def test_cli_errors_are_one_line(capsys, tmp_path, argv, match):
    vic = tmp_path / "vic.json"
    vic.write_text(json.dumps(jaxsus.VIC().to_dict()))
    argv = ["montecarlo", *(a.format(vic=vic) for a in argv)]
    try:
        code = main(argv)
    except SystemExit as e:  # argparse usage errors
        code = e.code
    out, err = capsys.readouterr()
    assert code != 0
    assert match in err, err
    assert len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err + out
    assert code == 2  # bad input (argparse's usage errors exit 2 as well)
    assert err.startswith("jaxsus: error: "), err


def test_cli_interrupted_then_rerun_is_the_uninterrupted_run(capsys, tmp_path, monkeypatch):
    """Ctrl-C in the middle of `jaxsus montecarlo --checkpoint` (a KeyboardInterrupt from
    inside the run, after two of its four batches were saved): exit 130 with the message
    that names the checkpoint; the same command again finishes the run, with the JSON of
    the uninterrupted one, bit for bit; a torn checkpoint is one error line."""
    import shutil

    from cli_check import assert_usage_error

    ck = tmp_path / "mc.npz"
    argv = ["montecarlo", "--classes", "A", "C", "--speeds", "20", "--terrain", "rigid",
            "--controllers", "passive", *CLI_RUN, "--json"]
    assert main(argv) == 0
    whole = json.loads(capsys.readouterr().out)
    real, calls = mc._run_batch, []

    def interrupted(*a, **k):  # Ctrl-C during the third batch
        if len(calls) == 2:
            raise KeyboardInterrupt
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(mc, "_run_batch", interrupted)
    assert main(argv + ["--checkpoint", str(ck)]) == 130
    out, err = capsys.readouterr()
    assert out == "" and "Traceback" not in err
    assert err.splitlines() == [f"jaxsus: interrupted; finished batches are in {ck}: rerun the "
                                "same command to resume"]
    with np.load(ck) as z:
        assert int(z["done"]) == 4  # class A's 4 roads (batches of 3 and 1)
    monkeypatch.setattr(mc, "_run_batch", real)
    torn = tmp_path / "torn" / "mc.npz"
    torn.parent.mkdir()
    torn.write_bytes(ck.read_bytes()[: ck.stat().st_size // 2])
    assert_usage_error(capsys, argv + ["--checkpoint", torn], tmp_path, "could not be read")
    shutil.rmtree(torn.parent)
    calls.clear()
    monkeypatch.setattr(mc, "_run_batch", lambda *a, **k: calls.append(1) or real(*a, **k))
    assert main(argv + ["--checkpoint", str(ck)]) == 0
    assert len(calls) == 2  # only class C's two batches ran again
    assert json.loads(capsys.readouterr().out) == whole


def test_all_devices_equal_one_device(soft_vic):
    """Monte Carlo over the suite's 2 CPU devices (tests/conftest.py; batches of 3 roads,
    one padded) against one device: every per-road metric equal to rounding (measured
    bitwise equal; asserted to 1e-12)."""
    assert jax.local_device_count() == 2
    one = mc.montecarlo(["C"], [20.0], ["soft"], ["passive", "vic"], **RUN,
                        devices=jax.local_devices()[:1])
    for key, per_road in soft_vic.metrics.items():
        for k in jaxsus.METRIC_NAMES:
            a, b = np.asarray(per_road[k]), np.asarray(one.metrics[key][k])
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-300, err_msg=f"{key} {k}")
    _assert_rows_equal(one.rows, soft_vic.rows)
