"""Several hosts, emulated by two processes on this machine (jax.distributed, gloo over
localhost): the mesh spans both, and metrics and gradients equal a one-process run."""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import jaxsus

WORKER = Path(__file__).with_name("multihost_worker.py")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def test_two_process_mesh_equals_one_process(tmp_path):
    port = _free_port()
    # One device per process (no host device count), the suite's other XLA flags kept (its
    # faster compilation, tests/conftest.py)
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    flags = [f for f in os.environ.get("XLA_FLAGS", "").split()
             if "xla_force_host_platform_device_count" not in f]
    if flags:
        env["XLA_FLAGS"] = " ".join(flags)
    outs = [tmp_path / f"p{i}.json" for i in range(2)]
    procs = [subprocess.Popen([sys.executable, str(WORKER), str(i), "2", str(port), str(o)],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True) for i, o in enumerate(outs)]
    try:
        logs = [p.communicate(timeout=300)[0] for p in procs]
    except subprocess.TimeoutExpired:
        for p in procs:
            p.kill()
        pytest.fail("multi-process run timed out")
    for p, log in zip(procs, logs, strict=True):
        assert p.returncode == 0, log[-3000:]
    results = [json.loads(o.read_text()) for o in outs]
    for r in results:
        assert r["n_global_devices"] == 2 and r["n_local_devices"] == 1
        for k in jaxsus.METRIC_NAMES:  # every process gets the whole answer
            assert len(r["global"][k]) == 5
            np.testing.assert_allclose(r["global"][k], r["local"][k], rtol=1e-13, atol=0)
        assert r["grad_global"] == pytest.approx(r["grad_local"], rel=1e-12)
    np.testing.assert_array_equal(results[0]["global"]["rms_body_acc"],
                                  results[1]["global"]["rms_body_acc"])
