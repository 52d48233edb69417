"""The XLA option set on import (`jaxsus/_xla_flags.py`): when it is set, when it is not,
and that it changes the compiled loop (fewer copies) but not one bit of the results."""

import json
import os
import subprocess
import sys

import pytest

from jaxsus._xla_flags import FLAGS, OPT_OUT, _jaxlib_knows

FLAG = next(iter(FLAGS))

pytestmark = pytest.mark.skipif(not _jaxlib_knows(FLAG),
                                reason=f"this jaxlib has no {FLAG}: jaxsus leaves it unset")

# One small simulation: its metrics as exact hex strings, and the loop body's copy count.
PROBE = """
import json, os, re
import jaxsus, jax
from jaxsus import _simulate as S
roads = jaxsus.generate_roads(3, jaxsus.iso_road("D", 15.0), 4, 500, 1e-3)
model = jaxsus.Model(terrain=jaxsus.get_soil("sandy_loam_15"), controller=jaxsus.VIC())
m = jaxsus.simulate(model, roads, devices=None).metrics
hlo = jax.jit(lambda mm, r: S._scan_batch(mm, r, False, None)).lower(
    S._cast(model, roads.dtype), roads).compile().as_text()
body = hlo[hlo.index("%wide.region_0"):]
body = body[:body.index("\\n}\\n")]
print(json.dumps({"flags": os.environ.get("XLA_FLAGS", ""), "copies": body.count(" copy("),
                  "metrics": {k: [float(x).hex() for x in getattr(m, k)] for k in m.names}}))
"""


def _run(code, **env):
    base = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", OPT_OUT)}
    out = subprocess.run([sys.executable, "-c", code], env={**base, **env}, capture_output=True,
                         text=True, timeout=600, check=True)
    return out.stdout.strip().splitlines()[-1]


def test_importing_jaxsus_adds_the_flag():
    assert _run("import os, jaxsus; print(os.environ['XLA_FLAGS'])") == f"--{FLAG}=true"


def test_the_users_own_setting_and_the_opt_out_are_respected():
    mine = f"--xla_force_host_platform_device_count=2 --{FLAG}=false"
    assert _run("import os, jaxsus; print(os.environ['XLA_FLAGS'])", XLA_FLAGS=mine) == mine
    assert _run("import os, jaxsus; print(os.environ.get('XLA_FLAGS', 'unset'))",
                **{OPT_OUT: "1"}) == "unset"
    # the user's other flags are kept, the option appended
    assert _run("import os, jaxsus; print(os.environ['XLA_FLAGS'])",
                XLA_FLAGS="--xla_force_host_platform_device_count=2") == (
        f"--xla_force_host_platform_device_count=2 --{FLAG}=true")


def test_nothing_is_added_once_the_backend_has_started():
    code = ("import os, jax; jax.numpy.ones(1); import jaxsus; "
            "print(os.environ.get('XLA_FLAGS', 'unset'), jaxsus._xla_flags.ADDED)")
    assert _run(code) == "unset []"


def test_unknown_names_are_not_found_in_jaxlib():
    assert not _jaxlib_knows("xla_" + "jaxsus_no_such_flag")  # built here: not in this file's text


def test_the_flag_removes_loop_copies_and_changes_no_result():
    on = json.loads(_run(PROBE))
    off = json.loads(_run(PROBE, **{OPT_OUT: "1"}))
    assert FLAG in on["flags"] and FLAG not in off["flags"]
    assert on["copies"] < off["copies"]  # measured: 9 against 21 per period
    assert on["metrics"] == off["metrics"]  # every metric of every road, bit for bit
