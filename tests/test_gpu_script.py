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
