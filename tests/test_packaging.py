"""The built wheel works on its own: it ships its data (jaxsus/data/), and `jaxsus paper`
and `jaxsus identify` run from it, outside the repository, reading the installed copies.

The wheel goes into a fresh venv with no pip and no network use: its dependencies (jax,
numpy, ...) come from this interpreter's site-packages through a `.pth` line, which adds
that folder to `sys.path` without running its own `.pth` files, so the repository's
editable install of jaxsus is not seen.
"""

import importlib.util
import json
import os
import subprocess
import sys
import sysconfig
import zipfile

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DATA_FILES = ("jaxsus/data/plate_test_example.csv", "jaxsus/data/vic_tuned.json")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", ROOT, "-w", str(out)]
    if importlib.util.find_spec("hatchling") is not None:  # the test extra: no download
        cmd.insert(4, "--no-build-isolation")
    subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=300)
    (path,) = out.glob("jaxsus-*.whl")
    return path


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory):
    """A fresh venv holding the wheel only; returns its bin folder."""
    home = tmp_path_factory.mktemp("venv")
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(home)], check=True,
                   timeout=120)
    bin_dir = home / ("Scripts" if os.name == "nt" else "bin")
    python = bin_dir / ("python.exe" if os.name == "nt" else "python")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q",
                    "--no-deps", "--no-index", str(wheel)], check=True, capture_output=True,
                   timeout=300)
    site = subprocess.run([str(python), "-c", "import sysconfig; "
                           "print(sysconfig.get_paths()['purelib'])"], check=True,
                          capture_output=True, text=True).stdout.strip()
    deps = dict.fromkeys(sysconfig.get_paths()[k] for k in ("purelib", "platlib"))
    with open(os.path.join(site, "_jaxsus_test_deps.pth"), "w") as fh:
        fh.write("\n".join(deps) + "\n")
    return bin_dir


def _env():
    return {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}


def _run(bin_dir, name, *args, cwd, timeout=300):
    exe = bin_dir / (name + (".exe" if os.name == "nt" else ""))
    return subprocess.run([str(exe), *args], cwd=cwd, env=_env(), capture_output=True,
                          text=True, timeout=timeout)


def test_wheel_ships_the_data_files(wheel):
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        for name in DATA_FILES:
            assert name in names, sorted(n for n in names if "data" in n)
            with open(os.path.join(ROOT, name), "rb") as fh:
                assert z.read(name) == fh.read(), name
    # the generator is how the example was made, not part of the installed package
    assert "jaxsus/data/make_plate_test_example.py" not in names


def test_installed_wheel_finds_its_data_outside_the_repository(venv, tmp_path):
    probe = (
        "import jax; jax.config.update('jax_enable_x64', True)\n"
        "import json, jaxsus\n"
        "from jaxsus.paper.report import PLATE_DATA, TUNED_VIC_FILE\n"
        "vic = jaxsus.VIC.from_json(str(TUNED_VIC_FILE))\n"
        "print(json.dumps({'jaxsus': jaxsus.__file__, 'plate': str(PLATE_DATA),\n"
        "                  'example': jaxsus.identification.example_plate_test_path(),\n"
        "                  'vic': str(TUNED_VIC_FILE), 'K_base': float(vic.K_base)}))\n")
    r = _run(venv, "python", "-c", probe, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    pkg = os.path.dirname(got["jaxsus"])  # the installed package, not the repository's
    assert pkg.startswith(str(venv.parent)) and not pkg.startswith(ROOT), pkg
    assert got["plate"] == got["example"] == os.path.join(pkg, "data", "plate_test_example.csv")
    assert got["vic"] == os.path.join(pkg, "data", "vic_tuned.json")
    with open(os.path.join(ROOT, "jaxsus", "data", "vic_tuned.json")) as fh:
        assert got["K_base"] == json.load(fh)["K_base"]

    r = _run(venv, "jaxsus", "paper", "--help", cwd=tmp_path)
    assert r.returncode == 0 and "--quick" in r.stdout, r.stderr
    r = _run(venv, "jaxsus", "identify", got["example"], cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "plate_test_example.csv" in r.stdout and "k_phi" in r.stdout
