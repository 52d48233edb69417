"""The native contact kernel: the exact contact's root as an XLA CPU custom call (opt-in).

`soft_contact.cc` (next to this file) is the same safeguarded Halley iteration as
`exact._halley_root`, written so the compiler vectorises the common case (one
update per lane) and runs the full loop only for lanes that need it. It was
written when XLA's CPU backend split that update into many small loops; with
jax 0.10 the pure-JAX solver is faster on the machines measured (1.4-3 x on the
forward, docs/performance.md, "The native contact kernel"), so the kernel is off
by default and the pure-JAX solver is the path every platform runs: the same
algorithm, agreeing to a few ulp. `benchmarks/native_vs_jax.py` measures both on
any machine; `JAXSUS_NATIVE=1` turns the kernel on where it wins.

It is built ahead of time, never while tracing: `python -m jaxsus.contacts.native
build` (run by `make install`) compiles it with the system C++ compiler against
the XLA FFI headers that ship with jaxlib, into a cache directory keyed by the
source, the flags, jaxlib and the machine type. On x86-64 it builds a portable
baseline and AVX2 (x86-64-v3) and AVX-512 (x86-64-v4) variants, and the process
loads the best one its CPU supports; elsewhere one plain -O3 build. The build
holds a file lock (concurrent builds make one library) and records a failure,
which later builds do not retry (`build --force` does).

At run time, with `JAXSUS_NATIVE=1`, the kernel is only loaded, once per process,
and only where the default backend is the CPU; where no library is built
`available()` is False, `status()` says why, and the exact contact runs the
pure-JAX solver. GPUs always run the JAX solver, which XLA's GPU backend fuses well.

Environment: `JAXSUS_NATIVE=1` turns the kernel on (a variant's name, e.g.
`JAXSUS_NATIVE=baseline`, loads that one; unset or `0`: off); `JAXSUS_CACHE`
(default `$XDG_CACHE_HOME/jaxsus` or `~/.cache/jaxsus`) is where the library is
built; `CXX` picks the compiler.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import hashlib
import json
import os
import platform
import shutil
import subprocess
import tempfile

import jax
import jax.numpy as jnp

HERE = os.path.dirname(os.path.abspath(__file__))
SOURCE = os.path.join(HERE, "soft_contact.cc")
# No fast-math (the safeguards test NaN and order); multiply-adds may fuse (the kernel runs
# every lane through the same vector loop, so results stay independent of the batch split).
# No -march=native: the library must run on any CPU of its type (a shared home directory).
FLAGS = ["-O3", "-std=c++17", "-fno-math-errno", "-fopenmp-simd", "-fPIC", "-shared", "-w"]
# Variants, best first: (name, extra flags, the /proc/cpuinfo flags it needs).
_X86_VARIANTS = (
    ("avx512", ["-march=x86-64-v4", "-mprefer-vector-width=512"],
     ("avx512f", "avx512bw", "avx512cd", "avx512dq", "avx512vl", "avx2", "fma", "bmi2")),
    ("avx2", ["-march=x86-64-v3"], ("avx2", "fma", "bmi1", "bmi2", "f16c", "movbe")),
    ("baseline", [], ()),
)
# Each dtype is solved in its own precision (float32 in single-precision arithmetic, 16 lanes
# per AVX-512 vector; an earlier float32 kernel that worked in double was slower than JAX's).
TARGETS = {"float64": "jaxsus_soft_contact_f64", "float32": "jaxsus_soft_contact_f32"}
_SYMBOLS = {"float64": "JaxsusSoftContactF64", "float32": "JaxsusSoftContactF32"}
BUILD_COMMAND = "python -m jaxsus.contacts.native build"

_state: dict = {}  # once loaded: "ok": bool, "why": str, "path", "variant", "lib"


def _x86() -> bool:
    return platform.machine().lower() in ("x86_64", "amd64", "i686", "i386")


def variants() -> tuple:
    """The variants built here, best first: `(name, extra flags, CPU flags it needs)`."""
    return _X86_VARIANTS if _x86() else (("baseline", [], ()),)


def _cache_dir() -> str:
    if os.environ.get("JAXSUS_CACHE"):
        return os.environ["JAXSUS_CACHE"]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "jaxsus")


def _compiler() -> str | None:
    for name in (os.environ.get("CXX"), "c++", "g++", "clang++"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def _cpu_flags() -> set:
    """This CPU's feature flags (Linux /proc/cpuinfo; elsewhere none: the baseline runs)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith(("flags", "Features")):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def _key() -> str:
    """What a built library depends on: source, flags, jaxlib (the FFI headers), machine
    type. Not the compiler: loading must not need one (a failure record names it)."""
    import jaxlib

    with open(SOURCE, "rb") as f:
        parts = [f.read(), json.dumps([FLAGS, variants()]).encode(),
                 jaxlib.__version__.encode(), platform.machine().encode()]
    return hashlib.sha256(b"\0".join(parts)).hexdigest()[:16]


def _compiler_id(cxx: str | None) -> str:
    if cxx is None:
        return "none"
    ver = subprocess.run([cxx, "--version"], capture_output=True, text=True, check=False)
    return f"{cxx}: {ver.stdout.strip()}"


def _paths(key: str, variant: str) -> tuple[str, str]:
    """`(library, failure record)` of one variant."""
    stem = os.path.join(_cache_dir(), f"soft_contact_{key}_{variant}")
    return stem + ".so", stem + ".failed"


@contextlib.contextmanager
def _lock():
    """An exclusive lock on the cache directory: concurrent builds wait for each other."""
    os.makedirs(_cache_dir(), exist_ok=True)
    with open(os.path.join(_cache_dir(), "soft_contact.lock"), "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _compile(cxx: str, extra: list, out_dir: str, path: str) -> None:
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=out_dir)
    os.close(fd)
    try:
        res = subprocess.run([cxx, *FLAGS, *extra, "-I", jax.ffi.include_dir(), SOURCE,
                              "-o", tmp], capture_output=True, text=True, check=False)
        if res.returncode != 0:
            raise RuntimeError(f"{os.path.basename(cxx)} failed: {res.stderr.strip()[-2000:]}")
        os.replace(tmp, path)  # atomic: a loading process never sees a partial file
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def build(force: bool = False) -> dict:
    """Build every variant into the cache directory (the install step; idempotent).

    Under a file lock; a variant already built is kept, and one whose build failed is
    not retried unless `force` or the compiler changed. Returns `{variant: library path
    or "failed: why"}`.
    """
    cxx = _compiler()
    key, cxx_id = _key(), _compiler_id(cxx)
    out = {}
    with _lock():
        for name, extra, _ in variants():
            path, failed = _paths(key, name)
            if os.path.exists(path):
                out[name] = path
                continue
            if os.path.exists(failed) and not force:
                with open(failed) as fh:
                    record = json.load(fh)
                if record.get("compiler") == cxx_id:
                    out[name] = "failed: " + record["reason"]
                    continue
            try:
                if cxx is None:
                    raise RuntimeError("no C++ compiler found (set CXX, or install g++ or "
                                       "clang++)")
                _compile(cxx, extra, _cache_dir(), path)
                out[name] = path
                if os.path.exists(failed):
                    os.remove(failed)
            except Exception as e:  # recorded: the runtime and later builds read it
                why = f"{type(e).__name__}: {e}"
                with open(failed, "w") as fh:
                    json.dump({"reason": why, "compiler": cxx_id, "flags": FLAGS + extra}, fh)
                out[name] = "failed: " + why
    if not _state.get("ok"):
        _state.clear()  # the next `available()` loads what was just built
    return out


def _find(only: str | None = None) -> tuple[str | None, str, str]:
    """`(library, variant, why not)`: the best built variant this CPU runs (or `only`)."""
    key = _key()
    cpu, why = _cpu_flags(), []
    for name, _, needs in variants():
        if only is not None and name != only:
            continue
        if not set(needs) <= cpu:
            if only is not None:  # running it would die of an illegal instruction
                return None, "", f"this CPU lacks {', '.join(sorted(set(needs) - cpu))} " \
                    f"for JAXSUS_NATIVE={only}"
            continue
        path, failed = _paths(key, name)
        if os.path.exists(path):
            return path, name, ""
        if os.path.exists(failed):
            with open(failed) as fh:
                why.append(f"the {name} build failed ({json.load(fh)['reason']})")
    if why:
        return None, "", "; ".join(why)
    return None, "", f"not built (run `{BUILD_COMMAND}`, or `make install`)"


def _load() -> bool:
    if "ok" in _state:
        return _state["ok"]
    env = os.environ.get("JAXSUS_NATIVE", "").strip().lower()
    if env in ("", "0", "false", "no", "off"):
        # Opt-in: on the machines measured the pure-JAX solver is faster (docs/performance.md,
        # "The native contact kernel"; benchmarks/native_vs_jax.py measures it anywhere).
        _state.update(ok=False, why="disabled by JAXSUS_NATIVE=0" if env else
                      "off by default (set JAXSUS_NATIVE=1 to use it; the pure-JAX solver was "
                      "faster where measured)")
        return False
    names = [v[0] for v in variants()]
    if env not in ("1", "true", "yes", "on", *names):
        _state.update(ok=False, why=f"JAXSUS_NATIVE={env} is none of 0, 1, {', '.join(names)}")
        return False
    try:
        path, variant, why = _find(env if env in names else None)
        if path is None:
            _state.update(ok=False, why=why)
            return False
        lib = ctypes.cdll.LoadLibrary(path)
        for dtype, target in TARGETS.items():
            jax.ffi.register_ffi_target(target, jax.ffi.pycapsule(getattr(lib, _SYMBOLS[dtype])),
                                        platform="cpu")
    except Exception as e:  # any failure: the pure-JAX solver; status() says why
        _state.update(ok=False, why=f"{type(e).__name__}: {e}")
        return False
    _state.update(ok=True, why="", path=path, variant=variant, lib=lib)
    return True


def available() -> bool:
    """Whether the kernel is built and loaded (loads it on the first call; never builds)."""
    return _load()


def status() -> dict:
    """`{"available": bool, "reason": why not, "path": the loaded library, "variant": which,
    "flags": ..., "cache": the build directory}`."""
    ok = _load()
    variant = _state.get("variant")
    extra = next((v[1] for v in variants() if v[0] == variant), [])
    return {"available": ok, "reason": _state.get("why", ""), "path": _state.get("path"),
            "variant": variant, "flags": " ".join(FLAGS + extra), "cache": _cache_dir()}


def _ffi(q, k_t, C, m, *predictor):
    dtype = q.dtype
    out = jax.ShapeDtypeStruct(q.shape, dtype)
    return tuple(jax.ffi.ffi_call(TARGETS[jnp.dtype(dtype).name], (out,) * 4)(
        q, k_t, C, m, *predictor))


@jax.custom_batching.custom_vmap
def _solve(q, k_t, C, m, z0, q0, s1, s2):
    """The kernel on q and the predictor of one shape, k_t, C, m all scalars or all that."""
    return _ffi(q, k_t, C, m, z0, q0, s1, s2)


@_solve.def_vmap
def _solve_vmap(axis_size, in_batched, q, k_t, C, m, *predictor):
    # The kernel is elementwise over lanes, so a batch is more lanes. Parameters that are
    # the same for the whole batch stay one value (the kernel broadcasts them without
    # memory traffic); if any differs per lane, all three become per-lane arrays.
    def lanes(x, batched, shape):
        x = x if batched else jnp.broadcast_to(x, (axis_size,) + x.shape)
        return jnp.broadcast_to(x.reshape(x.shape + (1,) * (len(shape) - x.ndim + 1)),
                                (axis_size,) + shape)

    shape = q.shape[1:] if in_batched[0] else q.shape
    params = (k_t, C, m)
    if any(in_batched[1:4]) or any(jnp.ndim(p) for p in params):
        params = tuple(lanes(p, b, shape) for p, b in zip(params, in_batched[1:4]))
    q = lanes(q, in_batched[0], shape)
    predictor = tuple(lanes(x, b, shape) for x, b in zip(predictor, in_batched[4:]))
    return _solve(q, *params, *predictor), (True,) * 4


def solve(q, k_t, C, m, z0, q0, s1, s2):
    """`(W, z_0, dz_0/dq, d2z_0/dq2)` from the kernel, elementwise, for any q (q <= 0 is
    lift-off: all zero), from the warm start z0 + dq (s1 + s2 dq / 2), dq = q - q0.

    The contract of `exact._jax_solve`. Call only where `available()` is True.
    """
    q = jnp.asarray(q)
    lane_args = jnp.broadcast_arrays(q, *(jnp.asarray(x, q.dtype) for x in (z0, q0, s1, s2)))
    params = tuple(jnp.asarray(x, q.dtype) for x in (k_t, C, m))
    if any(p.ndim for p in params):  # the kernel takes all scalars or all per lane
        params = tuple(jnp.broadcast_to(p, lane_args[0].shape) for p in params)
    return _solve(lane_args[0], *params, *lane_args[1:])
