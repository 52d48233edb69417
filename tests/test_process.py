"""Process-wide settings (`jaxsus/_process.py`): importing jaxsus changes none of them;
`configure()` (what the CLI calls) sets them only as documented; the XLA option changes the
compiled loop (fewer copies) but not one bit of the results; float32 runs say so."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import jaxsus
from jaxsus._process import XLA_OPTIONS, _jaxlib_knows

FLAG = next(iter(XLA_OPTIONS))
KNOWN = _jaxlib_knows(FLAG)

# One small simulation: its metrics as exact hex strings, and the program's copy count
# (the loop bodies' copies are what the option removes). Its roads are COMPILER_PROBE's, so
# the run without the option (XLA's defaults) also serves that probe: one program, one
# process.
PROBE = """
import json, os
import jax
import jaxsus
from jaxsus import _simulate as S
added = jaxsus.configure(host_devices=None, xla_options=os.environ.get("ADD") == "1")
roads = jaxsus.generate_roads(3, jaxsus.iso_road("D", 15.0), 2, 300, 1e-3)
model = jaxsus.Model(terrain=jaxsus.get_soil("sandy_loam_15"), controller=jaxsus.VIC())
m = jaxsus.simulate(model, roads, devices=None).metrics
# the program simulate ran (lowered again, its compiled form comes from jax's cache)
hlo = S._simulate.lower(S.cast_model(model, roads.dtype), roads, False, None,
                        None).lowered.compile().as_text()
probe = {"flags": os.environ.get("XLA_FLAGS", ""), "copies": hlo.count(" copy("),
         "metrics": {k: [float(x).hex() for x in getattr(m, k)] for k in m.names}}
"""


def _run(code, **env):
    base = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run([sys.executable, "-c", code], env={**base, **env}, capture_output=True,
                         text=True, timeout=600, check=True)
    return out.stdout.strip().splitlines()[-1], out.stderr


# One fresh process for the checks of a process where jaxsus was imported and nothing
# configured (a subprocess is about 2 s of imports): the global state after `import jaxsus`,
# then a float64 road simulated without float64, then a CLI command.
_UNCONFIGURED = """
import json, os, warnings
import jax, jax.numpy as jnp, numpy as np
before = (jax.config.jax_enable_x64, os.environ.get('XLA_FLAGS'))
import jaxsus
after = (jax.config.jax_enable_x64, os.environ.get('XLA_FLAGS'))
# a user's float32 work stays float32 (it became float64 when jaxsus turned x64 on)
x = jnp.asarray(np.ones(3)) * 2.0
state = f"{before == after} {after} {x.dtype}"
roads = np.asarray(jaxsus.generate_roads(1, jaxsus.iso_road('C'), 2, 300, 1e-3),
                   dtype=np.float64)
with warnings.catch_warnings(record=True) as w:
    warnings.simplefilter('always')
    m = jaxsus.simulate(jaxsus.Model(), roads, devices=None).metrics
said = [str(m.rms_body_acc.dtype), sum('run in float32' in str(x.message) for x in w),
        all(x.filename == '<string>' for x in w if 'float32' in str(x.message))]
# then the CLI, in this process where nothing turned float64 on (and the backend has
# started: it adds no XLA flag)
from jaxsus.cli import main
main(['soils'])
cli = f"{jax.config.jax_enable_x64} {os.environ.get('XLA_FLAGS', 'unset')}"
print(json.dumps([state, " ".join(map(str, said)), cli]))
"""


@pytest.fixture(scope="module")
def unconfigured():
    return json.loads(_run(_UNCONFIGURED)[0])


def test_importing_jaxsus_changes_no_global_state(unconfigured):
    assert unconfigured[0] == "True (False, None) float32"


def test_configure_sets_float64_devices_and_the_option():
    code = ("import os, jax, jaxsus\n"
            "r = jaxsus.configure(host_devices=3)\n"
            "print(r['float64'], r['host_devices'], jax.local_device_count(), "
            "os.environ['XLA_FLAGS'], jax.numpy.ones(1).dtype)")
    line, _ = _run(code)
    opt = f" --{FLAG}=true" if KNOWN else ""
    assert line == f"True 3 3{opt} --xla_force_host_platform_device_count=3 float64"


def test_the_users_own_xla_flags_win():
    mine = f"--xla_force_host_platform_device_count=2 --{FLAG}=false"
    line, _ = _run("import os, jaxsus; jaxsus.configure(host_devices=5); "
                   "print(os.environ['XLA_FLAGS'])", XLA_FLAGS=mine)
    assert line == mine


def test_nothing_is_added_once_the_backend_has_started():
    code = ("import os, jax; jax.numpy.ones(1); import jaxsus; r = jaxsus.configure(); "
            "print(os.environ.get('XLA_FLAGS', 'unset'), r['xla_flags_added'], "
            "r['host_devices'] == jax.local_device_count(), r['float64'])")
    line, _ = _run(code)
    assert line == "unset [] True True"


def test_the_cli_runs_in_float64(unconfigured):
    assert unconfigured[0].startswith("True (False, None)")  # float64 was off
    assert unconfigured[2] == "True unset"


def test_without_float64_a_float64_road_runs_in_float32_and_says_so(unconfigured):
    assert unconfigured[1] == "float32 1 True"


def test_available_cpus_is_the_affinity_mask_at_most():
    n = jaxsus.available_cpus()
    assert 1 <= n <= len(os.sched_getaffinity(0))


def test_bad_host_devices_is_refused():
    with pytest.raises(jaxsus.JaxsusError, match="host_devices"):
        jaxsus.configure(host_devices=0)


def test_unknown_names_are_not_found_in_jaxlib():
    assert not _jaxlib_knows("xla_" + "jaxsus_no_such_flag")  # built here: not in this file's text


@pytest.fixture(scope="module")
def without_the_option():
    """PROBE and COMPILER_PROBE in one fresh process with XLA's defaults."""
    return json.loads(_run(PROBE + COMPILER_PROBE + "import json\n"
                           "print(json.dumps({'probe': probe, 'compiler': result}))",
                           ADD="0")[0])


@pytest.mark.skipif(not KNOWN, reason=f"this jaxlib has no {FLAG}: jaxsus leaves it unset")
def test_the_option_removes_loop_copies_and_changes_no_result(without_the_option):
    on = json.loads(_run(PROBE + "print(json.dumps(probe))", ADD="1")[0])
    off = without_the_option["probe"]
    assert FLAG in on["flags"] and FLAG not in off["flags"]
    assert on["copies"] < off["copies"]  # the loop bodies lose copies
    assert on["metrics"] == off["metrics"]  # every metric of every road, bit for bit


# The suite's own compiler settings (tests/conftest.py's _FAST_COMPILE: the older fusion
# emitters, lowered LLVM optimisation, the AVX cap) against the compiler a user gets, XLA's
# defaults in a fresh process: metrics and a gradient on the paths the suite compiles most
# (VIC on soft soil, the half car, the rut soil's window and Newton loop).
COMPILER_PROBE = """
import os
import equinox as eqx, jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_enable_x64", True)
import jaxsus
roads = jaxsus.generate_roads(3, jaxsus.iso_road("D", 15.0), 2, 300, 1e-3)
soft = jaxsus.get_soil("sandy_loam_15")
rut = jaxsus.RutTerrain(jaxsus.RutSoil(), speed=15.0, dt=1e-3)
out = {}
for name, model in (("vic_soft", jaxsus.Model(terrain=soft, controller=jaxsus.VIC())),
                    ("half_vic", jaxsus.Model(vehicle=jaxsus.HalfCar(), terrain=soft,
                                              controller=jaxsus.VIC())),
                    ("rut_vic", jaxsus.Model(terrain=rut, controller=jaxsus.VIC()))):
    m = jaxsus.simulate(model, roads, devices=None).metrics
    out[name] = [x for k in jaxsus.METRIC_NAMES for x in np.ravel(getattr(m, k)).tolist()]
def loss(c):
    vic = eqx.tree_at(lambda v: v.C_base, jaxsus.VIC(), c)
    m = jaxsus.simulate(jaxsus.Model(terrain=soft, controller=vic), roads, devices=None)
    return jnp.mean(m.metrics.rms_body_acc)
out["vic_grad"] = [float(jax.grad(loss)(2500.0))]
result = {"flags": os.environ.get("XLA_FLAGS", ""), "out": out}
"""


def test_the_suites_compiler_settings_change_results_only_by_rounding(without_the_option):
    default = without_the_option["compiler"]
    assert default["flags"] == ""  # the subprocess: XLA's defaults
    namespace = {}
    exec(COMPILER_PROBE, namespace)  # this process: the suite's settings
    suite = namespace["result"]
    assert suite["flags"] == os.environ.get("XLA_FLAGS", "")
    for name, ref in default["out"].items():
        # measured: 6.1e-14 relative at most (the rut soil; 2.1e-14 the half car)
        np.testing.assert_allclose(suite["out"][name], ref, rtol=1e-12, atol=1e-300,
                                   err_msg=name)
