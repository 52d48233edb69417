"""benchmarks/gpu.py runs end to end at tiny sizes on the CPU (its `--cpu-smoke` mode)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.scripts  # make scripts-smoke (CI), not make test


def test_gpu_script_cpu_smoke(tmp_path):
    out = tmp_path / "gpu.json"
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "gpu.py"), "--cpu-smoke",
                        "--out", str(out)], capture_output=True, text=True, env=env,
                       timeout=600, check=False)
    assert r.returncode == 0, r.stderr[-3000:]
    R = json.loads(out.read_text())
    n = R["n_steps"]
    for kind in ("forward", "gradient"):
        rows = R[kind]
        assert rows and not R["skipped"], (kind, R["skipped"])
        for row in rows:
            assert row["chunks"] == 2 and row["n_roads"] == 4  # the chunked path ran
            # the rate is what the timing says it is
            assert abs(row["road_steps_per_s"] * row["s"] - row["n_roads"] * n) < 1e-6 * (
                row["n_roads"] * n)
            assert row["program_memory"] is None or row["program_memory"][
                "argument_size_in_bytes"] > 0
    (step,) = R["tune_step"]
    assert step["n_roads"] == 2 and step["best_s"] > 0


def test_montecarlo_scale_script_small(tmp_path):
    """benchmarks/montecarlo_scale.py at tiny sizes: its rates are its timings, its mean is
    `simulate`'s on the same roads (stored, not streamed), and its table is written."""
    import numpy as np

    import jaxsus

    out, md = tmp_path / "mc.json", tmp_path / "mc.md"
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "montecarlo_scale.py"),
                        "--n-roads", "6", "--duration", "0.5", "--small-roads", "2",
                        "--small-duration", "0.2", "--batch-size", "4", "--json", str(out),
                        "--md", str(md)], capture_output=True, text=True, env=env,
                       timeout=600, check=False)
    assert r.returncode == 0, r.stderr[-3000:]
    R = json.loads(out.read_text())
    for key in ("small", "full"):
        run = R[key]
        steps = run["n_roads"] * run["n_steps"]
        assert run["road_steps_per_s"] * run["wall_s"] == pytest.approx(steps, rel=1e-9)
    assert R["full"]["n_roads"] == 6 and R["full"]["n_steps"] == 500
    model = jaxsus.Model(terrain=jaxsus.get_soil(R["soil"]), controller=jaxsus.Passive(),
                         dt=R["dt_s"])
    roads = jaxsus.generate_roads(0, jaxsus.iso_road("C", 20.0), 6, 500, R["dt_s"],
                                  dtype=np.float64)
    m = jaxsus.simulate(model, roads, devices=None).metrics
    assert R["mean_rms_body_acc"] == pytest.approx(float(np.mean(m.rms_body_acc)), rel=1e-9)
    assert "Monte Carlo (full) / simulate at the same batch" in md.read_text()


def test_inflight_cap_script_small(tmp_path):
    """benchmarks/xla_cpu_inflight.py at a queue far below XLA CPU's cap of 32: the pure-JAX
    child finishes, and the JSON says so for the jaxlib it ran on."""
    import jax
    import jaxlib

    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "xla_cpu_inflight.py"),
                        "--ks", "4", "--rounds", "50", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=300, check=False)
    assert r.returncode == 0, r.stderr[-3000:]
    R = json.loads((tmp_path / f"xla_cpu_inflight_jaxlib-{jaxlib.__version__}.json")
                   .read_text())
    (run,) = R["runs"]
    assert run["k"] == 4 and run["outcome"] == "finished", run
    assert run["jax"] == jax.__version__ and R["jaxlib"] == jaxlib.__version__
    assert R["devices"] == 2
