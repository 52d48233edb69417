"""The native contact kernel (jaxsus/contacts/native/) against the JAX solver and the
certified root, its batching rules, its determinism and its fallback.

Independent references: the 36-digit certified root of test_contact.py, and the
pure-JAX solver (`ExactContact(solver="jax")`), a separate implementation of the same
iteration in XLA.
"""

import dataclasses
import functools
import os
import shutil
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsus
from jaxsus.contacts import native
from jaxsus.contacts.exact import _contact_solve

from test_contact import EPS, _ref_root

pytestmark = pytest.mark.skipif(
    shutil.which(os.environ.get("CXX") or "c++") is None and shutil.which("g++") is None,
    reason="no C++ compiler: the kernel cannot be built here (the JAX solver runs instead)")


@pytest.fixture(scope="module", autouse=True)
def built():
    """The kernel built ahead of the tests, as `make install` does (cached: instant when
    built). If this process had already fallen back to pure JAX, its compiled programs go."""
    # The kernel is opt-in (JAXSUS_NATIVE=1): on for this module, off again after it.
    before = os.environ.get("JAXSUS_NATIVE")
    os.environ["JAXSUS_NATIVE"] = "1"
    native._state.clear()
    was = native.available()
    out = native.build()
    if not was and native.available():
        jax.clear_caches()
    yield out
    if before is None:
        os.environ.pop("JAXSUS_NATIVE")
    else:
        os.environ["JAXSUS_NATIVE"] = before
    native._state.clear()
    jax.clear_caches()  # compiled programs holding the kernel's custom call


def test_kernel_builds_here():
    st = native.status()
    assert st["available"], st["reason"]
    assert os.path.exists(st["path"])


@functools.partial(jax.jit, static_argnames="solver")
def _contact(q, guess, tire, soil, solver):
    """One jitted contact solve; tire and soil are arguments, so it compiles once per dtype
    and solver (soils differ in their numbers only: `_both` blanks the static name)."""
    return jaxsus.soft_contact(q, tire, soil, z_guess=guess, with_slope=True, solver=solver)


def _both(q, tire, soil, guess, dtype=jnp.float64):
    out = {}
    for solver in ("auto", "jax"):
        res = _contact(jnp.asarray(q, dtype), jnp.asarray(guess, dtype), tire,
                       dataclasses.replace(soil, name="any"), solver)
        out[solver] = [np.asarray(x, np.float64) for x in jax.tree.leaves(res)]
    return out


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
@pytest.mark.parametrize("name", jaxsus.soil_names())
def test_native_and_jax_solvers_meet_the_certified_root(vehicle, name, dtype):
    soil = jaxsus.get_soil(name)
    t = vehicle.tire
    eps = float(jnp.finfo(dtype).eps)
    qs = np.geomspace(1e-6, 0.5, 8).astype(dtype).astype(np.float64)  # representable
    refs = np.array([float(_ref_root(q, t, soil)[0]) for q in qs])
    _, _, C, m = (float(x) for x in _ref_root(0.01, t, soil))
    bound = 16  # eps q of the dtype; float32's also covers k_t, C and m rounded to float32
    for factor in (1.0, 1 + 1e-7, 0.5, 1.9, 0.0, np.nan):
        out = _both(qs, t, soil, refs * factor, dtype)
        for solver, (W, z, dzdq, _) in out.items():
            # The stopping test is on an error estimate at 8 eps q. Measured worst (both
            # solvers): 8.6 eps q in float64 (a 1.9x guess), 8.0 eps q in float32.
            assert np.all(np.abs(z - refs) <= bound * eps * qs), (solver, factor)
            assert np.all(np.abs(W - float(t.k_t) * (qs - refs))
                          <= bound * eps * float(t.k_t) * qs)
            # the slope dz/dq = k_t / r'(z) is taken at the last iterate (a predictor only):
            # in float64 close to its value at the root, within what one cubic step leaves
            # (~1e-5); in float32 that step leaves ~eps^(1/3), so only its range is checked
            slope = float(t.k_t) / (m * C * refs ** (m - 1) + float(t.k_t))
            if dtype == jnp.float64:
                np.testing.assert_allclose(dzdq, slope, rtol=1e-4, err_msg=solver)
            else:
                assert np.all((dzdq > 0) & (dzdq <= 1)), solver
        # the two implementations: the same root to the tolerance
        za, zj = out["auto"][1], out["jax"][1]
        assert np.all(np.abs(za - zj) <= bound * eps * qs)


def test_lift_off_in_the_kernel(vehicle, soil):
    q = jnp.array([-0.01, 0.0, 0.02, -1e-300])
    W, z, (s1, s2) = jaxsus.soft_contact(q, vehicle.tire, soil, with_slope=True)
    assert np.all(np.asarray(W)[[0, 1, 3]] == 0) and np.all(np.asarray(z)[[0, 1, 3]] == 0)
    assert np.all(np.asarray(s1)[[0, 1, 3]] == 0) and np.all(np.asarray(s2)[[0, 1, 3]] == 0)
    assert float(W[2]) > 0


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_empty_batches(vehicle, dtype):
    """Zero lanes, with shared and with per-lane parameters: empty results, no crash."""
    soils = jaxsus.Soil(n=jnp.array([0.5, 0.8]), k_c=jnp.array([1e3, 5e3]),
                        k_phi=jnp.array([5e5, 1.5e6]), c=jnp.zeros(2), phi=jnp.zeros(2))
    q = jnp.zeros(0, dtype)
    W, z = jaxsus.soft_contact(q, vehicle.tire, jaxsus.get_soil("dry_sand"))
    assert W.shape == z.shape == (0,) and W.dtype == dtype
    per_soil = jax.vmap(lambda s: jaxsus.soft_contact(q, vehicle.tire, s)[0])(soils)
    assert per_soil.shape == (2, 0)


def _solve(q, soil, tire, guess):
    C, m = jaxsus._soil.wheel_coefficient(soil, tire.width, tire.diameter)
    zero = jnp.zeros_like(q)
    return _contact_solve(q, tire.k_t, C, m, (guess, q, zero, zero), "auto")


def test_batching_rules_equal_lane_by_lane_calls(vehicle):
    """vmap over lanes (parameters shared), over soils (parameters per lane) and both
    nested: every lane bit-identical to a call on that lane alone."""
    t = vehicle.tire
    soils = jaxsus.Soil(n=jnp.array([0.5, 0.8, 1.1]), k_c=jnp.array([1e3, 5e3, 2e4]),
                        k_phi=jnp.array([5e5, 1.5e6, 3e6]), c=jnp.zeros(3), phi=jnp.zeros(3))
    qs = jnp.array([1e-5, 0.01, 0.04, -0.01, 0.3])
    one = jax.jit(lambda q, s: _solve(q, s, t, q))
    over_q = jax.jit(jax.vmap(lambda q, s: _solve(q, s, t, q), in_axes=(0, None)))
    over_soil = jax.jit(jax.vmap(lambda q, s: _solve(q, s, t, q), in_axes=(None, 0)))
    nested = jax.jit(jax.vmap(jax.vmap(lambda q, s: _solve(q, s, t, q), in_axes=(0, None)),
                              in_axes=(None, 0)))
    got = nested(qs, soils)
    for k in range(3):
        s = jax.tree.map(lambda x, k=k: x[k], soils)
        row = over_q(qs, s)
        for i in range(len(qs)):
            ref = one(qs[i], s)
            for a, b, c in zip(jax.tree.leaves(ref), jax.tree.leaves(row),
                               jax.tree.leaves(got)):
                assert np.asarray(a) == np.asarray(b)[i] == np.asarray(c)[k, i]
        col = over_soil(qs[1], soils)
        for a, c in zip(jax.tree.leaves(col), jax.tree.leaves(got)):
            assert np.asarray(a)[k] == np.asarray(c)[k, 1]


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_a_lane_does_not_depend_on_its_batch(vehicle, soil, dtype):
    """The same problem at every position of batches of many sizes: bitwise one answer
    (the kernel pads to full vector blocks), stragglers (bad guesses) included."""
    t = vehicle.tire
    rng = np.random.default_rng(1)
    base_q = rng.uniform(1e-4, 0.1, 200).astype(dtype)
    guess = (base_q * rng.choice([1.0, 0.3, 1e-20, 2.0], 200)).astype(dtype)
    f = jax.jit(lambda q, g: _solve(q, soil, t, g))
    ref = [np.asarray(x) for x in jax.tree.leaves(f(jnp.asarray(base_q), jnp.asarray(guess)))]
    assert ref[0].dtype == dtype
    for n in (1, 7, 63, 64, 65, 129):
        idx = rng.choice(200, n, replace=False)
        out = [np.asarray(x) for x in jax.tree.leaves(f(jnp.asarray(base_q[idx]),
                                                        jnp.asarray(guess[idx])))]
        for a, b in zip(ref, out):
            np.testing.assert_array_equal(a[idx], b)


def test_simulation_native_equals_jax_solver(vehicle, soil):
    """A VIC run on soft soil: metrics and gradients (gains and soil) with either solver."""
    roads = jaxsus.generate_roads(0, jaxsus.iso_road("D", 20.0), 3, 1500, 1e-3)
    models = {s: jaxsus.Model(vehicle=vehicle, terrain=soil, controller=jaxsus.VIC(),
                              contact=jaxsus.ExactContact(solver=s)) for s in ("auto", "jax")}
    res = {s: jaxsus.simulate(m, roads).metrics for s, m in models.items()}
    for name in jaxsus.METRIC_NAMES:
        a, b = np.asarray(getattr(res["auto"], name)), np.asarray(getattr(res["jax"], name))
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14, err_msg=name)

    def loss(params, solver):
        k_phi, K_base = params
        m = models[solver]
        m = jaxsus.Model(vehicle=m.vehicle, terrain=jaxsus.Soil(n=soil.n, k_c=soil.k_c,
                                                                 k_phi=k_phi),
                         controller=jaxsus.VIC(K_base=K_base), contact=m.contact)
        return jnp.mean(jaxsus.simulate(m, roads).metrics.rms_body_acc)

    p = (jnp.asarray(soil.k_phi), jnp.asarray(3000.0))
    ga = jax.grad(loss)(p, "auto")
    gj = jax.grad(loss)(p, "jax")
    for a, b in zip(ga, gj):
        assert float(a) == pytest.approx(float(b), rel=1e-9)


def test_each_dtype_lowers_to_its_kernel_on_cpu(vehicle, soil):
    def f(q):
        return jaxsus.soft_contact(q, vehicle.tire, soil)[0]
    hlo64 = jax.jit(f).lower(jnp.zeros(4, jnp.float64)).as_text()
    hlo32 = jax.jit(f).lower(jnp.zeros(4, jnp.float32)).as_text()
    assert "jaxsus_soft_contact_f64" in hlo64 and "jaxsus_soft_contact_f32" not in hlo64
    assert "jaxsus_soft_contact_f32" in hlo32 and "jaxsus_soft_contact_f64" not in hlo32
    for dtype in (jnp.float64, jnp.float32):
        hlo_jax = jax.jit(lambda q: jaxsus.soft_contact(q, vehicle.tire, soil, solver="jax")[0]
                          ).lower(jnp.zeros(4, dtype)).as_text()
        assert "jaxsus_soft_contact" not in hlo_jax


def test_float32_simulation_native_equals_jax_solver(vehicle, soil):
    """float32 VIC runs with either solver: the same metrics to float32 rounding, and both
    close to the float64 run (what the benchmark's float32 comparison reports)."""
    roads = jaxsus.generate_roads(0, jaxsus.iso_road("D", 20.0), 3, 1500, 1e-3)
    res = {}
    for s in ("auto", "jax"):
        m = jaxsus.Model(vehicle=vehicle, terrain=soil, controller=jaxsus.VIC(),
                         contact=jaxsus.ExactContact(solver=s))
        res[s] = jaxsus.simulate(m, roads.astype(jnp.float32)).metrics
        res[s + "64"] = jaxsus.simulate(m, roads).metrics
    for name in jaxsus.METRIC_NAMES:
        a, b = np.asarray(getattr(res["auto"], name)), np.asarray(getattr(res["jax"], name))
        ref = np.asarray(getattr(res["auto64"], name))
        assert a.dtype == np.float32
        # Measured (relative): kernel vs JAX solver 3e-7, float32 vs float64 2e-6; the Wk
        # metrics, whose filter state is rounded to float32 every period, 6e-5 and 2e-4
        # (the JAX solver's float32 run is as far from float64: 1.3e-4).
        wk = name.startswith(("wk_", "vdv_"))
        np.testing.assert_allclose(a, b, rtol=2e-4 if wk else 2e-6, atol=1e-12, err_msg=name)
        np.testing.assert_allclose(a, ref, rtol=5e-4 if wk else 1e-5, atol=1e-12, err_msg=name)


def test_bad_solver_name_is_refused():
    with pytest.raises(jaxsus.JaxsusError, match="solver"):
        jaxsus.ExactContact(solver="fast")
    with pytest.raises(jaxsus.JaxsusError, match="solver"):
        jaxsus.soft_contact(0.01, jaxsus.Tire(), jaxsus.get_soil("dry_sand"), solver="c")


_CHILD = """
import sys, warnings, jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp, jaxsus
from jaxsus.contacts import native
with warnings.catch_warnings(record=True) as w:
    warnings.simplefilter("always")
    if sys.argv[1:] == ["build"]:
        native.build()
    st = native.status()
W, z = jaxsus.soft_contact(jnp.array([0.02]), jaxsus.Tire(), jaxsus.get_soil("dry_sand"))
print(st["available"], "|", st["reason"], "|", len([x for x in w if "native" in str(x.message)]),
      "|", float(z[0]))
"""


@pytest.mark.parametrize("env,build,why", [
    ({"JAXSUS_NATIVE": "0"}, False, "disabled"),
    ({"JAXSUS_NATIVE": "1", "JAXSUS_CACHE": "__tmp__"}, False, "not built"),
    ({"JAXSUS_NATIVE": "1", "CXX": "false", "JAXSUS_CACHE": "__tmp__"}, True, "failed"),
    ({"JAXSUS_NATIVE": ""}, False, "off by default")])
def test_fallback_to_the_jax_solver(tmp_path, env, build, why):
    """Disabled, never built, or a compiler that fails: the JAX solver runs, with the reason
    in `status()` (no warning); the answer is the same root."""
    env = {k: (str(tmp_path) if v == "__tmp__" else v) for k, v in env.items()}
    out = subprocess.run([sys.executable, "-c", _CHILD, *(["build"] if build else [])],
                         capture_output=True, text=True, env={**os.environ, **env},
                         check=True).stdout.strip().split("|")
    assert out[0].strip() == "False" and why in out[1]
    assert int(out[2]) == 0
    z_ref = float(_ref_root(0.02, jaxsus.Tire(), jaxsus.get_soil("dry_sand"))[0])
    assert abs(float(out[3]) - z_ref) <= 8 * EPS * 0.02


@pytest.mark.skipif(shutil.which("objdump") is None or "avx512" not in
                    [v[0] for v in native.variants()], reason="needs objdump and x86-64")
def test_the_lane_loop_is_vectorised(built):
    """gcc silently runs the lane loop scalar (several times slower) when it cannot
    if-convert the update (soft_contact.cc, "Vectorisation"). Each solve routine of the
    AVX-512 variant (disassembled, so any x86-64 CPU checks it) must hold hundreds of
    512-bit instructions (measured: about 850 in float64, 750 in float32; under 10 when
    the loop fell back to scalar)."""
    path = built["avx512"]
    if not os.path.exists(path):
        pytest.skip(f"the AVX-512 variant did not build here ({path})")
    dump = subprocess.run(["objdump", "-d", "--no-show-raw-insn", "-C", path],
                          capture_output=True, text=True, check=True).stdout
    counts, name = {}, None
    for line in dump.splitlines():
        if line.endswith(">:") and "<" in line:
            name = line.split("<", 1)[1]
            if "solve<" in name:
                name = name.split("solve<", 1)[1].split(">", 1)[0]  # e.g. "double, true"
                counts[name] = 0
            else:
                name = None
        elif name is not None and "zmm" in line:
            counts[name] += 1
    assert len(counts) == 4, counts  # float64 and float32, shared and per-lane parameters
    assert all(c > 300 for c in counts.values()), counts
