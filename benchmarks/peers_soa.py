"""Structure-of-arrays numba peer: the fastest numba a skilled user would write.

    python benchmarks/peers_soa.py    # compile, accuracy vs peers.numba_batch, a short timing

Same physics as `peers.numba_batch` (docs/model.md; one classical RK4 step per control
period, controller force and road sample held, contact re-solved at each RK4 stage, VIC
with unit-delayed |a_s|), laid out for SIMD instead of one road per thread:

  * a block of `BLOCK` roads per `prange` iteration, the roads innermost in every loop,
    so that LLVM can vectorise over roads (one lane = one road);
  * the block's whole state in ONE flat work array indexed `row * BLOCK + lane` with a
    compile-time BLOCK: LLVM then proves the rows disjoint and needs no runtime alias
    checks (a dozen separate arrays would exceed its check budget and stay scalar);
  * the roads, row-major (road, time), transposed `CHUNK` periods at a time into that
    work array, so the vector loop reads contiguous lanes;
  * `fastmath=True`;
  * contact by exactly two Newton steps per solve, warm-started from the road's previous
    solution (the period-start solve doubles as RK4 stage 1: same state, same q).

It deliberately skips the safeguards jaxsus keeps: no bracket (0, q), no bisection
fallback, no convergence test, no iteration cap beyond the two steps. That is accurate
here (r is increasing and convex, and consecutive solves differ by ~1e-4 m) but not in
general: e.g. on re-contact after a long lift-off the warm start can be far from the root
and two steps are not enough. VIC on soft soil only: the benchmark's scenario.

Vector math: numba vectorises exp/log only with Intel SVML (`intel-cmplr-lib-rt`); without
it LLVM keeps the loop scalar or calls scalar libm per lane. `vector_math()` says which.
"""

from __future__ import annotations

import math
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
if HERE not in sys.path:
    sys.path.insert(0, HERE)
import peers  # noqa: E402  (the packing, the roads, the reference peer)

BLOCK = 16  # roads per prange iteration: 2 AVX-512 / 4 AVX2 vectors of doubles
CHUNK = 256  # periods of road transposed at a time
NEWTON_STEPS = 2
# rows of the work array
_ZS, _VS, _ZU, _VU, _AP, _ZG, _ZEQ, _ACC = range(8)  # _ACC.._ACC+5: the six sums
_BUF = _ACC + 6  # then CHUNK rows of road samples
_ROWS = _BUF + CHUNK

(_MS, _MU, _KS, _CS, _KT, _WS, _QS, _CB, _MEXP, _ZSTAT) = range(10)  # peers._pack

_kernel = None
_compile_s = None


def _make():
    from numba import njit, prange

    B = BLOCK

    @njit(fastmath=True, inline="always")
    def newton2(q, z, kt, Cb, m, m1):
        # q floored so that lanes off the ground (result discarded) stay finite
        q = max(q, 1e-300)
        for _ in range(NEWTON_STEPS):
            zm1 = math.exp(m1 * math.log(z))
            z = z - (Cb * zm1 * z + kt * (z - q)) / (m * Cb * zm1 + kt)
        return z

    @njit(fastmath=True, inline="always")
    def clip(x, lo, hi):
        return min(max(x, lo), hi)

    @njit(parallel=True, fastmath=True)
    def soa_batch(roads, dt, p, vp, out):
        n, N = roads.shape
        ms, kt, Ws, qs, ks, cs = p[_MS], p[_KT], p[_WS], p[_QS], p[_KS], p[_CS]
        Cb, m = p[_CB], p[_MEXP]
        m1, ims, imu, ikt = m - 1.0, 1.0 / p[_MS], 1.0 / p[_MU], 1.0 / kt
        h, hh, h6 = dt, 0.5 * dt, dt / 6.0
        nblk = (n + B - 1) // B
        for b in prange(nblk):
            j0 = b * B
            w = np.empty(_ROWS * B)
            for j in range(B):
                jj = min(j0 + j, n - 1)  # lanes past the last road repeat it, unwritten
                w[_ZEQ * B + j] = roads[jj, 0] - p[_ZSTAT]
                w[_ZS * B + j] = w[_ZEQ * B + j]
                w[_ZU * B + j] = w[_ZEQ * B + j]
                w[_VS * B + j] = 0.0
                w[_VU * B + j] = 0.0
                w[_AP * B + j] = 0.0
                w[_ZG * B + j] = p[_ZSTAT]
                for c in range(6):
                    w[(_ACC + c) * B + j] = 0.0
            for k0 in range(0, N, CHUNK):
                T = min(CHUNK, N - k0)
                for j in range(B):
                    jj = min(j0 + j, n - 1)
                    for t in range(T):
                        w[(_BUF + t) * B + j] = roads[jj, k0 + t]
                for t in range(T):
                    for j in range(B):
                        zr = w[(_BUF + t) * B + j]
                        zs1 = w[_ZS * B + j]
                        vs1 = w[_VS * B + j]
                        zu1 = w[_ZU * B + j]
                        vu1 = w[_VU * B + j]
                        # VIC force from the period-start state, held over the period
                        defl = zs1 - zu1
                        d = abs(defl)
                        a = w[_AP * B + j]
                        fe1 = ks * defl + cs * (vs1 - vu1)
                        Kd = clip(vp[2] + vp[3] * d, vp[14], vp[15])
                        Md = clip(vp[0] + vp[4] * a - vp[5] * (d - vp[8]), vp[10], vp[11])
                        Cd = clip(vp[1] - vp[6] * (d - vp[8]) + vp[7] * (a - vp[9]), vp[12],
                                  vp[13])
                        rm = ms / Md
                        F = (1.0 - rm) * fe1 - rm * (Cd * vs1 + Kd * (zs1 - w[_ZEQ * B + j]))
                        # contact at the period start: the metrics' sample and RK4 stage 1
                        z = w[_ZG * B + j]
                        q = qs + zr - zu1
                        zn = newton2(q, z, kt, Cb, m, m1)
                        z = zn if q > 0.0 else z
                        W1 = kt * (q - zn) if q > 0.0 else 0.0
                        a1 = (F - fe1) * ims
                        b1 = (fe1 - F + (W1 - Ws)) * imu
                        tire = (W1 - Ws) * ikt
                        pw = F * (vs1 - vu1)
                        w[_ACC * B + j] += a1 * a1
                        w[(_ACC + 1) * B + j] += defl * defl
                        w[(_ACC + 2) * B + j] = max(w[(_ACC + 2) * B + j], d)
                        w[(_ACC + 3) * B + j] += tire * tire
                        w[(_ACC + 4) * B + j] += abs(pw)
                        w[(_ACC + 5) * B + j] += max(pw, 0.0)
                        w[_AP * B + j] = abs(a1)
                        # stage 2
                        zs2 = zs1 + hh * vs1
                        vs2 = vs1 + hh * a1
                        zu2 = zu1 + hh * vu1
                        vu2 = vu1 + hh * b1
                        q = qs + zr - zu2
                        zn = newton2(q, z, kt, Cb, m, m1)
                        z = zn if q > 0.0 else z
                        W2 = kt * (q - zn) if q > 0.0 else 0.0
                        fe2 = ks * (zs2 - zu2) + cs * (vs2 - vu2)
                        a2 = (F - fe2) * ims
                        b2 = (fe2 - F + (W2 - Ws)) * imu
                        # stage 3
                        zs3 = zs1 + hh * vs2
                        vs3 = vs1 + hh * a2
                        zu3 = zu1 + hh * vu2
                        vu3 = vu1 + hh * b2
                        q = qs + zr - zu3
                        zn = newton2(q, z, kt, Cb, m, m1)
                        z = zn if q > 0.0 else z
                        W3 = kt * (q - zn) if q > 0.0 else 0.0
                        fe3 = ks * (zs3 - zu3) + cs * (vs3 - vu3)
                        a3 = (F - fe3) * ims
                        b3 = (fe3 - F + (W3 - Ws)) * imu
                        # stage 4
                        zs4 = zs1 + h * vs3
                        vs4 = vs1 + h * a3
                        zu4 = zu1 + h * vu3
                        vu4 = vu1 + h * b3
                        q = qs + zr - zu4
                        zn = newton2(q, z, kt, Cb, m, m1)
                        z = zn if q > 0.0 else z
                        W4 = kt * (q - zn) if q > 0.0 else 0.0
                        fe4 = ks * (zs4 - zu4) + cs * (vs4 - vu4)
                        a4 = (F - fe4) * ims
                        b4 = (fe4 - F + (W4 - Ws)) * imu
                        w[_ZG * B + j] = z
                        w[_ZS * B + j] = zs1 + h6 * (vs1 + 2.0 * vs2 + 2.0 * vs3 + vs4)
                        w[_VS * B + j] = vs1 + h6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
                        w[_ZU * B + j] = zu1 + h6 * (vu1 + 2.0 * vu2 + 2.0 * vu3 + vu4)
                        w[_VU * B + j] = vu1 + h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
            for j in range(min(B, n - j0)):
                out[j0 + j, 0] = math.sqrt(w[_ACC * B + j] / N)
                out[j0 + j, 1] = math.sqrt(w[(_ACC + 1) * B + j] / N)
                out[j0 + j, 2] = w[(_ACC + 2) * B + j]
                out[j0 + j, 3] = math.sqrt(w[(_ACC + 3) * B + j] / N)
                out[j0 + j, 4] = w[(_ACC + 4) * B + j] / N
                out[j0 + j, 5] = w[(_ACC + 5) * B + j] / N

    return soa_batch


def _get():
    global _kernel, _compile_s
    if _kernel is None:
        t0 = time.perf_counter()
        k = _make()
        r = np.zeros((1, 4))
        k(r, 1e-3, np.ones(11), np.ones(16), np.zeros((1, 6)))  # compile for these types
        _kernel, _compile_s = k, time.perf_counter() - t0
    return _kernel


def compile_s():
    """Seconds the first call spent compiling (None before it)."""
    return _compile_s


def soa_batch(roads, dt, vehicle=None, soil=None, vic=None) -> dict:
    """roads (n_roads, N) -> dict of the six metric arrays (n_roads,); VIC on soft soil."""
    roads = np.ascontiguousarray(np.atleast_2d(np.asarray(roads, dtype=np.float64)))
    _, _, p, _, vp = peers._pack("vic", "soft", vehicle or peers.DEFAULT_VEHICLE,
                                 soil or peers.DEFAULT_SOIL, vic or peers.DEFAULT_VIC, None,
                                 (0.8, 1000.0, 1000.0), peers.DEFAULT_SKYHOOK_C)
    out = np.zeros((roads.shape[0], 6))
    _get()(roads, float(dt), p, vp, out)
    return {name: out[:, j].copy() for j, name in enumerate(peers.METRIC_NAMES)}


def vector_math():
    """What LLVM made of the kernel's exp/log: the vector intrinsics in the optimised IR
    (e.g. llvm.exp.v8f64: the loop was vectorised 8-wide), the vector-library calls in the
    machine code (SVML's __svml_*, none without it) and whether scalar libm exp/log are
    called instead (the backend's expansion of a vector intrinsic it has no library for)."""
    import re

    k = _get()
    ir = "\n".join(k.inspect_llvm().values())
    asm = "\n".join(k.inspect_asm().values())
    return {"ir_vector_intrinsics": sorted(set(re.findall(r"llvm\.(?:exp|log)\.v\d+f64", ir))),
            "vector_lib_calls": sorted(set(re.findall(r"__svml_\w+|_ZGV\w+", asm))),
            "scalar_libm_exp_log": bool(re.search(r"\$(?:exp|log)\b", asm)),
            "zmm_operands": asm.count("%zmm")}


def main():
    import numba

    dt = 1e-3
    soa_batch(peers.iso_c_roads(2, 10, dt), dt)
    print(f"numba {numba.__version__}, {numba.get_num_threads()} threads, SVML "
          f"{numba.config.USING_SVML}; compile {compile_s():.2f} s; block {BLOCK} roads")
    print(f"  vector math in the kernel: {vector_math()}")
    worst = peers.check_against_numba(soa_batch, dt)
    roads = peers.iso_c_roads(256, 2000, dt)
    for name, fn in (("soa_batch", soa_batch), ("numba_batch", peers.numba_batch)):
        fn(roads[:2, :10], dt)
        t0 = time.perf_counter()
        fn(roads, dt)
        t = time.perf_counter() - t0
        print(f"  {name} 256 roads x 2000: {t:.3f} s, {roads.size / t / 1e6:.2f} M road-steps/s")
    print(f"agreement with numba_batch: worst {worst:.2e} ({'PASS' if worst < 1e-9 else 'FAIL'} "
          "at 1e-9)")
    return 0 if worst < 1e-9 else 1


if __name__ == "__main__":
    sys.exit(main())
