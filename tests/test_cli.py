"""The `jaxsus` command line: outputs, and one-line errors with a non-zero exit."""

import json
import math
import pathlib
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

import jaxsus
import reference_model as ref
from jaxsus.cli import main

# docs/model.md section 7 (Wong, Table 2.3): n, k_c kN/m^(n+1), k_phi kN/m^(n+2), by the
# library's soil names.
WONG = {"dry_sand": (1.1, 0.99, 1528.43), "sandy_loam_15": (0.7, 5.27, 1515.04),
        "sandy_loam_22": (0.2, 2.56, 43.12), "sandy_loam_11": (0.9, 52.53, 1127.97),
        "sandy_loam_23": (0.4, 11.42, 808.96), "clayey_soil_38": (0.5, 13.19, 692.15),
        "clayey_soil_55": (0.7, 16.03, 1262.53), "heavy_clay_25": (0.13, 12.70, 1555.95),
        "heavy_clay_40": (0.11, 1.84, 103.27), "lean_clay_22": (0.2, 16.43, 1724.69),
        "lean_clay_32": (0.15, 1.52, 119.61), "lete_sand": (0.79, 102.0, 5301.0),
        "upland_sandy_loam_51": (1.10, 74.6, 2080.0),
        "rubicon_sandy_loam_43": (0.66, 6.9, 752.0),
        "north_gower_clayey_loam_46": (0.73, 41.6, 2471.0),
        "grenville_loam_24": (1.01, 0.06, 5880.0), "snow_us": (1.6, 4.37, 196.72),
        "snow_sweden": (1.44, 10.55, 66.08)}
W_S, WIDTH, DIAMETER = (420.0 + 55.0) * 9.81, 0.30, 0.90  # docs/model.md sections 1 and 7
PRINTED = 5e-6  # a value printed with 6 significant digits (%.6g) is within 5e-6 relative


def _sinkage(n, k_c, k_phi, W=W_S, b=WIDTH, D=DIAMETER):
    """docs/model.md section 2, eq. 18 (SI units)."""
    return (3 * W / (b * (3 - n) * (k_c / b + k_phi) * math.sqrt(D))) ** (2 / (2 * n + 1))


def _parse_metrics_table(out):
    """Rows of `jaxsus simulate`'s table: {'0': [one float per metric], ..., 'mean': [...]}."""
    lines = out.splitlines()
    head = next(i for i, line in enumerate(lines) if line.split()[:1] == ["road"])
    assert lines[head].split() == ["road", *jaxsus.METRIC_NAMES]
    assert lines[head + 1].split() == [f"[{jaxsus.METRIC_UNITS[k]}]" for k in jaxsus.METRIC_NAMES]
    rows = {}
    for line in lines[head + 2:]:
        parts = line.split()
        if len(parts) == 1 + len(jaxsus.METRIC_NAMES) and (parts[0].isdigit()
                                                            or parts[0] == "mean"):
            rows[parts[0]] = [float(x) for x in parts[1:]]
    return rows


def _assert_table_is(rows, lib, n_roads):
    assert set(rows) == {str(i) for i in range(n_roads)} | ({"mean"} if n_roads > 1 else set())
    for j, k in enumerate(jaxsus.METRIC_NAMES):
        for i in range(n_roads):
            assert rows[str(i)][j] == pytest.approx(lib[k][i], rel=PRINTED, abs=1e-300), (i, k)
        if n_roads > 1:
            assert rows["mean"][j] == pytest.approx(np.mean(lib[k]), rel=PRINTED), k


def _exe():
    """The installed `jaxsus` console script."""
    return shutil.which("jaxsus") or str(pathlib.Path(sys.executable).parent / "jaxsus")


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def _parser_exit(capsys, *argv):
    with pytest.raises(SystemExit) as e:
        main(list(argv))
    out, err = capsys.readouterr()
    return e.value.code, out, err


@pytest.fixture(scope="module")
def road_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("roads") / "roads.npy"
    assert main(["road", "--class", "C", "--speed", "20", "--duration", "0.5", "--dt", "0.001",
                 "--n-roads", "2", "--seed", "0", "--out", str(p)]) == 0
    return p


def test_road_command_writes_roads(road_file):
    arr = np.load(road_file)
    assert arr.shape == (2, 500)
    expected = jaxsus.generate_roads(0, jaxsus.iso_road("C", 20.0), 2, 500, 1e-3)
    np.testing.assert_array_equal(arr, np.asarray(expected))


@pytest.mark.parametrize("controller", ["passive", "lqr", "vic", "skyhook"])
@pytest.mark.parametrize("terrain", ["rigid", "soft"])
def test_simulate_json(capsys, road_file, controller, terrain):
    code, out, _ = run(capsys, "simulate", "--road", str(road_file), "--controller", controller,
                       "--terrain", terrain, "--json")
    assert code == 0
    d = json.loads(out)
    # the metrics, then the actuator and end-stop echo
    assert list(d) == [*jaxsus.METRIC_NAMES, "actuator", "end_stops"]
    assert d["actuator"] == {"bandwidth_hz": None, "force_limit": None, "power_limit": None}
    assert all(len(d[k]) == 2 and all(isinstance(x, float) for x in d[k])
               for k in jaxsus.METRIC_NAMES)
    # Same numbers as the library on the same roads.
    model = jaxsus.Model(terrain=jaxsus.Rigid() if terrain == "rigid" else jaxsus.get_soil(),
                         controller={"passive": jaxsus.Passive(), "lqr": jaxsus.LQR.design(),
                                     "vic": jaxsus.VIC(), "skyhook": jaxsus.Skyhook()}[controller])
    lib = jaxsus.simulate(model, np.load(road_file)).metrics.as_dict()
    for k in jaxsus.METRIC_NAMES:  # JSON floats round-trip: the same numbers (bitwise)
        np.testing.assert_allclose(d[k], lib[k], rtol=1e-14, atol=0)


@pytest.mark.parametrize("controller", ["passive", "skyhook"])
def test_simulate_table_is_the_library_metrics(capsys, road_file, controller):
    code, out, _ = run(capsys, "simulate", "--road", str(road_file), "--controller", controller,
                       "--terrain", "rigid", "--no-progress")
    assert code == 0
    assert out.splitlines()[0].startswith(f"{controller} on rigid ground: 2 road(s) x 500 periods")
    model = jaxsus.Model(terrain=jaxsus.Rigid(), controller={"passive": jaxsus.Passive(),
                                                           "skyhook": jaxsus.Skyhook()}[controller])
    lib = jaxsus.simulate(model, np.load(road_file)).metrics.as_dict()
    _assert_table_is(_parse_metrics_table(out), lib, 2)


def test_vic_params_take_effect(capsys, road_file, tmp_path):
    """--vic-params: the printed and JSON metrics are those of that VIC, not the default's."""
    mine = jaxsus.VIC(C_base=4000.0, K_base=8000.0, M_range=(500.0, 2500.0))
    p = tmp_path / "vic.json"
    p.write_text(json.dumps(mine.to_dict()))
    roads = np.load(road_file)
    soil = jaxsus.get_soil()
    lib = jaxsus.simulate(jaxsus.Model(terrain=soil, controller=mine), roads).metrics.as_dict()
    default = jaxsus.simulate(jaxsus.Model(terrain=soil, controller=jaxsus.VIC()),
                              roads).metrics.as_dict()
    for k in jaxsus.METRIC_NAMES:  # the two VICs are told apart at the printed precision
        # 0 for both: the ideal actuator never saturates, ISO C stays in the model's range
        if k in ("saturation_fraction", "liftoff_fraction", "end_stop_fraction",
                 "peak_end_stop_force"):
            continue
        assert np.all(np.abs(np.asarray(lib[k]) / np.asarray(default[k]) - 1) > 100 * PRINTED), k
    code, out, _ = run(capsys, "simulate", "--road", str(road_file), "--controller", "vic",
                       "--vic-params", str(p), "--no-progress")
    assert code == 0
    _assert_table_is(_parse_metrics_table(out), lib, 2)
    code, out, _ = run(capsys, "simulate", "--road", str(road_file), "--controller", "vic",
                       "--vic-params", str(p), "--json")
    assert code == 0
    d = json.loads(out)
    for k in jaxsus.METRIC_NAMES:
        np.testing.assert_allclose(d[k], lib[k], rtol=1e-14, atol=0, err_msg=k)


def test_simulate_batched_with_checkpoint_and_csv(capsys, road_file, tmp_path):
    ck, out_csv = tmp_path / "ck.npz", tmp_path / "m" / "metrics.csv"
    code, out, err = run(capsys, "simulate", "--road", str(road_file), "--controller", "vic",
                         "--batch-size", "1", "--checkpoint", str(ck), "--out", str(out_csv))
    assert code == 0, err
    assert "on 2 CPU devices" in out  # conftest splits the CPU in two: the sharded path
    assert "2/2 roads" in err  # the progress bar, on stderr only
    assert ck.exists() and f"wrote {out_csv}" in out
    header = out_csv.read_text().splitlines()[0]
    assert header == "road," + ",".join(f"{k} [{u}]" for k, u in jaxsus.METRIC_UNITS.items())
    table = np.loadtxt(out_csv, delimiter=",", skiprows=1)
    lib = jaxsus.simulate(jaxsus.Model(terrain=jaxsus.get_soil(), controller=jaxsus.VIC()),
                          np.load(road_file)).metrics.as_dict()
    for j, k in enumerate(jaxsus.METRIC_NAMES, start=1):  # %.17g: the same numbers
        np.testing.assert_allclose(table[:, j], lib[k], rtol=1e-14, atol=0)
    # Rerun: everything is in the checkpoint already; another model's checkpoint is refused.
    assert run(capsys, "simulate", "--road", str(road_file), "--controller", "vic",
               "--batch-size", "1", "--checkpoint", str(ck), "--json")[0] == 0
    code, _, err = run(capsys, "simulate", "--road", str(road_file), "--controller", "passive",
                       "--batch-size", "1", "--checkpoint", str(ck))
    assert code == 2 and "belongs to another run" in err


def test_cli_uses_every_core_by_default(tmp_path, road_file):
    """A fresh `jaxsus` process (no device count in XLA_FLAGS) shards over one CPU device
    per core. It keeps the suite's other compiler flags (tests/conftest.py): what is tested
    is the count jaxsus adds, and the suite's flags compile in a fraction of the time."""
    import os

    exe = _exe()
    flags = [f for f in os.environ.get("XLA_FLAGS", "").split()
             if "xla_force_host_platform_device_count" not in f]
    env = {**{k: v for k, v in os.environ.items() if k != "XLA_FLAGS"},
           **({"XLA_FLAGS": " ".join(flags)} if flags else {})}
    r = subprocess.run([exe, "simulate", "--road", str(road_file)], capture_output=True,
                       text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stderr
    n = os.cpu_count()
    assert f"on {n} CPU device{'s' if n > 1 else ''}" in r.stdout


@pytest.mark.parametrize("weights", [None, (2.0, 5e4, 10.0)])
def test_lqr_json_against_scipy(capsys, weights):
    # The independent reference builds A, B, Q, R, N from docs/model.md and solves with
    # scipy; measured agreement 1.7e-14 (K), asserted 1e-11 (test_lqr.py's bar).
    argv = ["lqr", "--json"] + ([] if weights is None else
                                ["--weights", *(str(w) for w in weights)])
    code, out, _ = run(capsys, *argv)
    assert code == 0
    d = json.loads(out)
    K_ref, S_ref, E_ref = ref.lqr_ref(ref.DEFAULT_VEHICLE, *(weights or (0.8, 1000.0, 1000.0)))
    np.testing.assert_allclose(d["K"], K_ref, rtol=1e-11)
    np.testing.assert_allclose(d["S"], S_ref, rtol=2e-11, atol=1e-14 * np.abs(S_ref).max())
    E = np.array([complex(re_, im) for re_, im in d["E"]])
    assert len(E) == 4 and np.all(E.real < 0)
    for e in E_ref:
        assert np.min(np.abs(E - e)) <= 1e-11 * abs(e)


def test_lqr_text_gain(capsys):
    code, out, _ = run(capsys, "lqr")
    assert code == 0
    line = next(line for line in out.splitlines() if line.startswith("K = ["))
    K = [float(x) for x in re.findall(r"(-?[\d.]+(?:e[-+]?\d+)?) N", line)]
    np.testing.assert_allclose(K, ref.lqr_ref()[0], rtol=PRINTED)


def test_soils_json_static_sinkage_is_the_closed_form(capsys):
    code, out, _ = run(capsys, "soils", "--json")
    assert code == 0
    d = json.loads(out)
    assert set(d) == set(WONG) == set(jaxsus.soil_names())
    for name, (n, k_c, k_phi) in WONG.items():
        row = d[name]
        assert (row["n"], row["k_c"], row["k_phi"]) == pytest.approx((n, k_c * 1e3, k_phi * 1e3),
                                                                      rel=1e-15), name
        z = _sinkage(n, k_c * 1e3, k_phi * 1e3)
        assert row["static_sinkage_m"] == pytest.approx(z, rel=4e-15), name  # measured 1 ulp
        # k_soil = dW/dz_0 = (2n+1)/2 W_s / z_0 (docs/model.md section 2)
        assert row["static_soil_stiffness_N_m"] == pytest.approx((2 * n + 1) / 2 * W_S / z,
                                                                 rel=4e-15), name
    # docs/model.md's published figures for the default soil: 28.4 mm, 197 kN/m.
    assert d["sandy_loam_15"]["static_sinkage_m"] == pytest.approx(0.0284, abs=5e-5)
    assert d["sandy_loam_15"]["static_soil_stiffness_N_m"] == pytest.approx(197e3, abs=500)


def test_soils_table(capsys):
    code, out, _ = run(capsys, "soils")
    assert code == 0
    rows = {line.split()[0]: line.split() for line in out.splitlines()[3:]}
    assert set(rows) == set(jaxsus.soil_names())
    for name, (n, k_c, k_phi) in WONG.items():
        z = _sinkage(n, k_c * 1e3, k_phi * 1e3)
        got_n, got_kc, got_kphi, got_z, got_k = (float(x) for x in rows[name][1:6])
        assert got_n == pytest.approx(n, abs=0.005) and got_kc == pytest.approx(k_c, abs=0.005)
        assert got_kphi == pytest.approx(k_phi, abs=0.05)
        assert got_z == pytest.approx(z * 1e3, abs=0.005), name  # mm, 2 decimals
        assert got_k == pytest.approx((2 * n + 1) / 2 * W_S / z / 1e3, abs=0.05), name  # kN/m


@pytest.mark.parametrize("gain,psd_factor", [("iso", 1.0), ("paper", 2.0)])
def test_road_file_statistics(capsys, tmp_path, gain, psd_factor):
    """The file holds docs/model.md section 3's exact recursion: the innovations
    (z_{k+1} - phi z_k) / (sigma sqrt((1 - phi^2) / (2a))) are N(0, psd_factor) white
    noise, with sigma = pi n0 sqrt(2 G_d(n0) v) and G_d = 1024e-6 m^3 (class D)."""
    p = tmp_path / "roads.csv"
    code, out, _ = run(capsys, "road", "--class", "D", "--speed", "15", "--duration", "2",
                       "--dt", "0.002", "--n-roads", "8", "--seed", "3", "--f-min", "0.05",
                       "--gain", gain, "--out", str(p))
    assert code == 0
    z = np.loadtxt(p, delimiter=",")  # read independently of jaxsus.load_roads
    assert z.shape == (8, 1000) and np.all(z[:, 0] == 0)
    a, dt = 2 * math.pi * 0.05, 0.002
    phi = math.exp(-a * dt)
    sigma = math.pi * 0.1 * math.sqrt(2 * 1024e-6 * 15.0)
    xi = (z[:, 1:] - phi * z[:, :-1]) / (sigma * math.sqrt((1 - phi**2) / (2 * a)))
    xi = xi / math.sqrt(psd_factor)
    n = xi.size  # 7992: 5 standard errors of the mean, variance, lag-1 correlation
    assert abs(xi.mean()) < 5 / math.sqrt(n)
    assert abs(xi.var() - 1) < 5 * math.sqrt(2 / n)
    assert abs(np.mean(xi[:, 1:] * xi[:, :-1])) < 5 / math.sqrt(n)
    # Different roads are different draws.
    assert abs(np.corrcoef(xi[0], xi[1])[0, 1]) < 5 / math.sqrt(xi.shape[1])
    rms_mm = float(re.search(r"RMS ([\d.]+) mm", out).group(1))
    assert rms_mm == pytest.approx(np.sqrt(np.mean(z**2)) * 1e3, abs=0.05)  # printed to 0.1 mm
    assert f"wrote {p}: 8 ISO 8608 class D road(s), 1000 samples each" in out


def test_soils_lists_library(capsys):
    code, out, _ = run(capsys, "soils")
    assert code == 0 and all(name in out for name in jaxsus.soil_names())


def _bad_file(tmp_path, kind):
    p = tmp_path / f"{kind}.npy"
    if kind == "nan":
        np.save(p, np.array([0.0, np.nan, 1.0]))
    elif kind == "3d":
        np.save(p, np.zeros((1, 2, 3)))
    elif kind == "malformed":
        p = tmp_path / "bad.csv"
        p.write_text("0.1,zz\n")
    return p


@pytest.mark.parametrize("argv,match", [
    (["simulate", "--road", "{road}", "--soil", "mud"], "unknown soil 'mud'"),
    (["simulate", "--road", "{road}", "--controller", "pid"], "invalid choice: 'pid'"),
    (["simulate", "--road", "{missing}"], "road file not found"),
    (["simulate", "--road", "{nan}"], "non-finite value"),
    (["simulate", "--road", "{3d}"], "expected shape"),
    (["simulate", "--road", "{malformed}"], "could not be read"),
    (["simulate", "--road", "{road}", "--dt", "0"], "--dt must be > 0"),
    (["simulate", "--road", "{road}", "--batch-size", "0"], "--batch-size must be >= 1"),
    (["simulate", "--road", "{road}", "--out", "m.txt"], "--out must end in .csv or .json"),
    (["simulate", "--road", "{road}", "--dt", "-0.001"], "--dt must be > 0"),
    (["simulate", "--road", "{road}", "--controller", "vic", "--vic-params", "{missing}"],
     "not found"),
    (["simulate", "--road", "{road}", "--vic-params", "{missing}"], "only applies to"),
    (["road", "--class", "Q", "--out", "{out}"], "road class must be one of A-H"),
    (["road", "--speed", "0", "--out", "{out}"], "--speed must be > 0"),
    (["road", "--speed", "-5", "--out", "{out}"], "--speed must be > 0"),
    (["road", "--duration", "0", "--out", "{out}"], "--duration must be > 0"),
    (["road", "--dt", "0", "--out", "{out}"], "--dt must be > 0"),
    (["road", "--out", "{badext}"], "--out must end in .npy or .csv or .txt"),
    (["lqr", "--weights", "0.8", "0", "0"], "no stabilising solution"),
    (["simulate", "--road", "{road}", "--controller", "skyhook", "--skyhook-c", "1e7"],
     "non-finite metrics"),
    (["simulate", "--road", "{road}", "--controller", "skyhook", "--skyhook-c", "-1"],
     "--skyhook-c must be >= 0"),
    (["frobnicate"], "invalid choice"),
])
def test_cli_errors_are_one_line(capsys, tmp_path, road_file, argv, match):
    files = {"road": str(road_file), "missing": str(tmp_path / "none.npy"),
             "out": str(tmp_path / "o.npy"), "badext": str(tmp_path / "o.dat")}
    for kind in ("nan", "3d", "malformed"):
        files[kind] = str(_bad_file(tmp_path, kind))
    argv = [a.format(**files) for a in argv]
    try:
        code = main(argv)
        out, err = capsys.readouterr()
    except SystemExit as e:  # argparse usage errors
        code = e.code
        out, err = capsys.readouterr()
    assert code != 0
    assert match in err, err
    assert len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err + out


def test_console_script_installed():
    exe = _exe()
    r = subprocess.run([exe, "lqr", "--json"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert len(json.loads(r.stdout)["K"]) == 4
    r = subprocess.run([exe, "simulate", "--road", "/nonexistent.npy"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.startswith("jaxsus: error: road file not found")


def test_closed_pipe_is_not_an_error():
    exe = _exe()
    r = subprocess.run(f"'{exe}' soils | head -n 1", shell=True, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0 and r.stderr == "" and r.stdout.startswith("Built-in soils")
