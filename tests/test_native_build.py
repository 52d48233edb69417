"""The native kernel's build and load (jaxsus/contacts/native/): ahead of time, locked,
cached, failures recorded; the runtime only loads, and falls back to pure JAX.

Both paths run here: the kernel in this process (where it builds) and pure JAX in a
subprocess with JAXSUS_NATIVE=0, on the same simulation.
"""

import json
import os
import shutil
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsus
from jaxsus.contacts import native
from jaxsus.contacts import exact

HAS_CXX = native._compiler() is not None


def _fake_compiler(tmp_path, name="fakecxx", fail=False, version="1.0"):
    """A stand-in compiler: logs each compile (start and end), sleeps a little so that
    unlocked concurrent builds would overlap, and writes a dummy library (or fails)."""
    log = tmp_path / f"{name}.log"
    script = tmp_path / name
    script.write_text(textwrap.dedent(f"""\
        #!{sys.executable}
        import sys, time
        if "--version" in sys.argv:
            print("fake {version}"); sys.exit(0)
        with open({str(log)!r}, "a") as f:
            f.write(f"start {{time.time()}}\\n")
        time.sleep(0.3)
        with open({str(log)!r}, "a") as f:
            f.write(f"end {{time.time()}}\\n")
        if {fail}:
            print("error: fake failure", file=sys.stderr); sys.exit(1)
        open(sys.argv[sys.argv.index("-o") + 1], "wb").write(b"not a library")
        """))
    script.chmod(script.stat().st_mode | stat.S_IEXEC)
    return str(script), log


def _run(code, **env):
    """`code` in a fresh process (float64 on, as the library's scripts do); its stdout."""
    full = 'import jax\njax.config.update("jax_enable_x64", True)\n' + textwrap.dedent(code)
    res = subprocess.run([sys.executable, "-c", full], capture_output=True, text=True,
                         env={**os.environ, **env}, check=True)
    return res.stdout.strip()


_STATUS = """
import warnings, json
with warnings.catch_warnings(record=True) as w:
    warnings.simplefilter("always")
    from jaxsus.contacts import native
    st = native.status()
    st["warnings"] = len(w)
print(json.dumps(st))
"""


def test_without_a_built_library_the_runtime_falls_back_and_says_why(tmp_path):
    st = json.loads(_run(_STATUS, JAXSUS_CACHE=str(tmp_path), JAXSUS_NATIVE="1"))
    assert not st["available"] and "not built" in st["reason"]
    assert "python -m jaxsus.contacts.native build" in st["reason"]
    assert st["warnings"] == 0  # a reason in status(), not a warning in every process
    assert list(tmp_path.iterdir()) == []  # loading never builds


def test_concurrent_builds_are_locked_and_make_one_library(tmp_path):
    cxx, log = _fake_compiler(tmp_path)
    env = {**os.environ, "JAXSUS_CACHE": str(tmp_path / "cache"), "CXX": cxx}
    cmd = [sys.executable, "-m", "jaxsus.contacts.native", "build"]
    procs = [subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, text=True)
             for _ in range(2)]
    outs = [p.communicate()[0] for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    n = len(native.variants())
    events = [ln.split() for ln in log.read_text().splitlines()]
    assert len(events) == 2 * n  # each variant compiled once, by one of the two
    spans = [(float(a[1]), float(b[1])) for a, b in zip(events[::2], events[1::2])]
    assert all(s[1] <= t[0] for s, t in zip(spans, spans[1:]))  # never two at once
    libs = sorted(p.name for p in (tmp_path / "cache").iterdir() if p.suffix == ".so")
    assert len(libs) == n and all(name in out for out in outs for name in libs)
    # A third build finds them all and compiles nothing.
    subprocess.run(cmd, env=env, check=True, capture_output=True)
    assert len(log.read_text().splitlines()) == 2 * n


def test_a_failed_build_is_recorded_and_not_retried(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv("JAXSUS_CACHE", str(cache))
    cxx, log = _fake_compiler(tmp_path, fail=True)
    monkeypatch.setenv("CXX", cxx)
    got = native.build()
    n = len(native.variants())
    assert all(v.startswith("failed: RuntimeError: fakecxx failed: error: fake failure")
               for v in got.values()), got
    assert len(list(cache.glob("*.failed"))) == n
    assert len(log.read_text().splitlines()) == 2 * n
    # Not retried by a later build (another process, or `make install` again) ...
    assert native.build() == got
    assert len(log.read_text().splitlines()) == 2 * n
    # ... and the runtime says why, without trying either.
    st = json.loads(_run(_STATUS, JAXSUS_CACHE=str(cache), CXX=cxx, JAXSUS_NATIVE="1"))
    assert not st["available"] and "build failed" in st["reason"] and "fake failure" in st["reason"]
    assert st["warnings"] == 0
    # `--force`, or another compiler, tries again.
    native.build(force=True)
    assert len(log.read_text().splitlines()) == 4 * n
    cxx2, log2 = _fake_compiler(tmp_path, name="othercxx", version="2.0")
    monkeypatch.setenv("CXX", cxx2)
    assert all(not v.startswith("failed") for v in native.build().values())
    assert len(log2.read_text().splitlines()) == 2 * n and not list(cache.glob("*.failed"))


def test_no_compiler_is_a_recorded_failure(tmp_path, monkeypatch):
    monkeypatch.setenv("JAXSUS_CACHE", str(tmp_path))
    monkeypatch.setattr(native, "_compiler", lambda: None)
    got = native.build()
    assert all("no C++ compiler found" in v for v in got.values())


def test_the_kernel_is_not_consulted_off_the_cpu(monkeypatch, vehicle, soil):
    calls = []
    monkeypatch.setattr(exact._native, "available", lambda: calls.append(1) or True)
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    text = str(jax.make_jaxpr(lambda q: jaxsus.soft_contact(q, vehicle.tire, soil))(
        jnp.ones(3)))
    assert calls == [] and "ffi" not in text


def _source_digest():
    try:  # another engineer may move the checkpoint helpers into their own module
        from jaxsus import _checkpoint as mod
        mod._source_digest  # noqa: B018
    except (ImportError, AttributeError):
        from jaxsus import _batches as mod
    return mod


def test_the_checkpoint_fingerprint_covers_the_kernel_source(tmp_path, monkeypatch):
    mod = _source_digest()
    pkg = Path(jaxsus.__file__).parent
    copy = tmp_path / "jaxsus"
    shutil.copytree(pkg, copy, ignore=shutil.ignore_patterns("__pycache__", "data"))
    monkeypatch.setattr(mod, "__file__", str(copy / Path(mod.__file__).name))
    before = mod._source_digest()
    cc = copy / "contacts" / "native" / "soft_contact.cc"
    cc.write_text(cc.read_text() + "\n// a change\n")
    assert mod._source_digest() != before


_SIM = """
import json, jaxsus
roads = jaxsus.generate_roads(5, jaxsus.iso_road("D", 20.0), 3, 800, 1e-3)
out = {}
for dtype in ("float64", "float32"):
    m = jaxsus.simulate(jaxsus.Model(terrain=jaxsus.get_soil("sandy_loam_15"),
                                     controller=jaxsus.VIC()), roads.astype(dtype),
                        metrics=jaxsus.CORE_METRICS).metrics
    out[dtype] = {k: [float(x) for x in getattr(m, k)] for k in jaxsus.CORE_METRICS}
from jaxsus.contacts import native
print(json.dumps({"status": native.status(), "metrics": out}))
"""


@pytest.fixture(scope="module")
def built():
    """The kernel built into the default cache (what `make install` does; cached)."""
    if not HAS_CXX:
        pytest.skip("no C++ compiler: the kernel cannot be built here")
    return native.build()


@pytest.fixture(scope="module")
def pure_run():
    """The simulation with pure JAX (JAXSUS_NATIVE=0) in its own process, once."""
    return json.loads(_run(_SIM, JAXSUS_NATIVE="0"))


@pytest.mark.parametrize("mode", ["1", "baseline"])
def test_kernel_and_pure_jax_runs_agree(built, pure_run, mode):
    """The same simulation with the kernel (the best variant, and the portable baseline)
    and with pure JAX (JAXSUS_NATIVE=0), each in its own process."""
    if not os.path.exists(built.get("baseline", "")):
        pytest.skip(f"the baseline variant did not build: {built}")
    kern = json.loads(_run(_SIM, JAXSUS_NATIVE=mode))
    pure = pure_run
    assert kern["status"]["available"], kern["status"]
    assert mode == "1" or kern["status"]["variant"] == mode
    assert not pure["status"]["available"] and "JAXSUS_NATIVE=0" in pure["status"]["reason"]
    for dtype, rtol in (("float64", 1e-12), ("float32", 2e-6)):
        for k in jaxsus.CORE_METRICS:
            np.testing.assert_allclose(kern["metrics"][dtype][k], pure["metrics"][dtype][k],
                                       rtol=rtol, atol=1e-12, err_msg=f"{dtype} {k}")
