"""SIMD C peer: `peer_simd.c` built with the system compiler, called through ctypes.

    python benchmarks/peer_simd.py    # build, vectorisation facts, accuracy vs peers.numba_batch

The kernel (see the C source) is the structure-of-arrays layout a skilled C programmer
would write: a block of roads per OpenMP thread, `#pragma omp simd` over the roads of a
block, vector exp/log from glibc's libmvec, and contact by exactly two warm-started Newton
steps with none of jaxsus's safeguards (no bracket, no bisection fallback, no convergence
test). VIC on soft soil only: the benchmark's scenario.

It is compiled at first use with `cc -O3 -march=native -ffast-math -fopenmp -shared -fPIC`
into a cache directory keyed by the source, the flags and the compiler, so an edit to the
source rebuilds it. Without a C compiler (or OpenMP) `available()` is False and
`why_unavailable()` says why; the benchmark reports the peer as skipped.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
SOURCE = os.path.join(HERE, "peer_simd.c")
FLAGS = ["-O3", "-march=native", "-ffast-math", "-fopenmp", "-shared", "-fPIC"]
CACHE = os.path.join(tempfile.gettempdir(), "jaxsus_peer_simd")

_lib = None
_why = None  # reason the peer is unavailable, once known
_build = {}  # facts about the build: compiler, flags, seconds, vector math calls


def _compiler():
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def _load():
    global _lib, _why
    if _lib is not None or _why is not None:
        return _lib
    cc = _compiler()
    if cc is None:
        _why = "skipped: no C compiler"
        return None
    try:
        ver = subprocess.run([cc, "--version"], capture_output=True, text=True,
                             check=False).stdout.splitlines()[:1]
    except OSError:
        ver = []
    with open(SOURCE, "rb") as fh:
        src = fh.read()
    key = hashlib.sha256(src + " ".join([cc, *FLAGS, *ver]).encode()).hexdigest()[:16]
    so = os.path.join(CACHE, f"peer_simd_{key}.so")
    t0 = time.perf_counter()
    cached = os.path.exists(so)
    if not cached:
        os.makedirs(CACHE, exist_ok=True)
        tmp = f"{so}.{os.getpid()}.tmp"  # then renamed: concurrent builds never see half a file
        res = subprocess.run([cc, *FLAGS, "-o", tmp, SOURCE, "-lm"], capture_output=True,
                             text=True, check=False)
        if res.returncode != 0:
            _why = f"skipped: C build failed ({cc}): {res.stderr.strip()[-300:]}"
            return None
        os.replace(tmp, so)
    try:
        lib = ctypes.CDLL(so)
    except OSError as e:
        _why = f"skipped: cannot load the built kernel: {e}"
        return None
    f = lib.peer_simd_vic_soft
    dp = ctypes.POINTER(ctypes.c_double)
    f.argtypes = [dp, ctypes.c_int64, ctypes.c_int64, ctypes.c_double, dp, dp, dp, ctypes.c_int]
    f.restype = ctypes.c_int
    with open(so, "rb") as fh:  # the vector math the compiler emitted: libmvec's _ZGV names
        vec = sorted(set(re.findall(rb"_ZGV\w+", fh.read())))
    _build.update(compiler=cc, version=ver[0] if ver else "", flags=" ".join(FLAGS), so=so,
                  cached=cached, build_s=time.perf_counter() - t0, block=lib.peer_simd_block(),
                  vector_math=[v.decode() for v in vec])
    _lib = lib
    return lib


def available():
    return _load() is not None


def why_unavailable():
    _load()
    return _why


def build_info():
    _load()
    return dict(_build)


def default_threads():
    """numba's thread count (the other peers'), else OMP_NUM_THREADS, else all cores."""
    try:
        import numba

        return numba.get_num_threads()
    except ImportError:
        return int(os.environ.get("OMP_NUM_THREADS", os.cpu_count() or 1))


def simd_batch(roads, dt, vehicle=None, soil=None, vic=None, threads=None) -> dict:
    """roads (n_roads, N) -> dict of the six metric arrays (n_roads,); VIC on soft soil."""
    import peers

    lib = _load()
    if lib is None:
        raise RuntimeError(_why)
    roads = np.ascontiguousarray(np.atleast_2d(np.asarray(roads, dtype=np.float64)))
    _, _, p, _, vp = peers._pack("vic", "soft", vehicle or peers.DEFAULT_VEHICLE,
                                 soil or peers.DEFAULT_SOIL, vic or peers.DEFAULT_VIC, None,
                                 (0.8, 1000.0, 1000.0), peers.DEFAULT_SKYHOOK_C)
    out = np.zeros((roads.shape[0], 6))

    def ptr(a):
        return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))

    lib.peer_simd_vic_soft(ptr(roads), roads.shape[0], roads.shape[1], float(dt), ptr(p),
                           ptr(vp), ptr(out), int(threads or default_threads()))
    return {name: out[:, j].copy() for j, name in enumerate(peers.METRIC_NAMES)}


def main():
    import peers

    if not available():
        print(why_unavailable())
        return 0
    info = build_info()
    print(f"built with {info['version']} {info['flags']} in {info['build_s']:.2f} s "
          f"(cached {info['cached']}), block {info['block']} roads, vector math "
          f"{', '.join(info['vector_math']) or 'none (scalar libm calls)'}")
    dt = 1e-3
    worst = peers.check_against_numba(simd_batch, dt)
    roads = peers.iso_c_roads(256, 2000, dt)
    simd_batch(roads[:2, :10], dt)
    t0 = time.perf_counter()
    simd_batch(roads, dt)
    t = time.perf_counter() - t0
    print(f"  256 roads x 2000, {default_threads()} threads: {t:.3f} s, "
          f"{roads.size / t / 1e6:.2f} M road-steps/s")
    print(f"agreement with numba_batch: worst {worst:.2e} ({'PASS' if worst < 1e-9 else 'FAIL'} "
          "at 1e-9)")
    return 0 if worst < 1e-9 else 1


if __name__ == "__main__":
    sys.path.insert(0, HERE)
    sys.exit(main())
