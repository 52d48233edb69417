"""The `jaxsus` command line: outputs, and one-line errors with a non-zero exit."""

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

import jaxsus
from jaxsus._cli import main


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
    assert list(d) == list(jaxsus.METRIC_NAMES)
    assert all(len(v) == 2 and all(isinstance(x, float) for x in v) for v in d.values())
    # Same numbers as the library on the same roads.
    model = jaxsus.Model(terrain=jaxsus.Rigid() if terrain == "rigid" else jaxsus.get_soil(),
                         controller={"passive": jaxsus.Passive(), "lqr": jaxsus.LQR.design(),
                                     "vic": jaxsus.VIC(), "skyhook": jaxsus.Skyhook()}[controller])
    lib = jaxsus.simulate(model, np.load(road_file)).metrics.as_dict()
    for k in d:
        np.testing.assert_allclose(d[k], lib[k], rtol=1e-12)


def test_simulate_table_and_vic_params(capsys, road_file, tmp_path):
    p = tmp_path / "vic.json"
    p.write_text(json.dumps(jaxsus.VIC(C_base=3000.0).to_dict()))
    code, out, _ = run(capsys, "simulate", "--road", str(road_file), "--controller", "vic",
                       "--vic-params", str(p))
    assert code == 0 and "rms_body_acc" in out and "[m/s^2]" in out and "mean" in out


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
    for j, k in enumerate(jaxsus.METRIC_NAMES, start=1):
        np.testing.assert_allclose(table[:, j], lib[k], rtol=1e-12)
    # Rerun: everything is in the checkpoint already; another model's checkpoint is refused.
    assert run(capsys, "simulate", "--road", str(road_file), "--controller", "vic",
               "--batch-size", "1", "--checkpoint", str(ck), "--json")[0] == 0
    code, _, err = run(capsys, "simulate", "--road", str(road_file), "--controller", "passive",
                       "--batch-size", "1", "--checkpoint", str(ck))
    assert code == 2 and "belongs to another run" in err


def test_cli_uses_every_core_by_default(tmp_path, road_file):
    """A fresh `jaxsus` process (no XLA_FLAGS) shards over one CPU device per core."""
    import os

    exe = shutil.which("jaxsus") or str(__import__("pathlib").Path(sys.executable).parent / "jaxsus")
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    r = subprocess.run([exe, "simulate", "--road", str(road_file)], capture_output=True,
                       text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stderr
    n = os.cpu_count()
    assert f"on {n} CPU device{'s' if n > 1 else ''}" in r.stdout


def test_lqr_json(capsys):
    code, out, _ = run(capsys, "lqr", "--json")
    d = json.loads(out)
    assert code == 0 and len(d["K"]) == 4 and np.shape(d["S"]) == (4, 4)
    assert np.shape(d["E"]) == (4, 2) and all(e[0] < 0 for e in d["E"])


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
    (["road", "--out", "{badext}"], "must end in .npy or .csv"),
    (["lqr", "--weights", "0.8", "0", "0"], "no stabilising solution"),
    (["simulate", "--road", "{road}", "--controller", "skyhook", "--skyhook-c", "1e7"],
     "non-finite metrics"),
    (["simulate", "--road", "{road}", "--controller", "skyhook", "--skyhook-c", "-1"],
     "--skyhook-c must be >= 0"),
    (["frobnicate"], "invalid choice"),
])
def test_cli_errors_are_one_line(capsys, tmp_path, road_file, argv, match):
    files = {"road": str(road_file), "missing": str(tmp_path / "none.npy"),
             "out": str(tmp_path / "o.npy"), "badext": str(tmp_path / "o.txt")}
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
    exe = shutil.which("jaxsus") or str(__import__("pathlib").Path(sys.executable).parent / "jaxsus")
    r = subprocess.run([exe, "lqr", "--json"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert len(json.loads(r.stdout)["K"]) == 4
    r = subprocess.run([exe, "simulate", "--road", "/nonexistent.npy"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.startswith("jaxsus: error: road file not found")


def test_closed_pipe_is_not_an_error():
    exe = shutil.which("jaxsus") or str(__import__("pathlib").Path(sys.executable).parent / "jaxsus")
    r = subprocess.run(f"'{exe}' soils | head -n 1", shell=True, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0 and r.stderr == "" and r.stdout.startswith("Built-in soils")
