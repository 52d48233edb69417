"""Peer implementations for benchmarking the JAX simulator (benchmark-only).

These are "the tools users would otherwise reach for", all implementing the
same physics as docs/model.md (one classical RK4 step per control period by
default, exact tire-soil contact re-solved at every RK4 stage, controller force
and road sample held over each period):

  * ``numba_batch``   - compiled per-road loop, ``@njit(parallel=True)`` with
                        ``prange`` over roads; contact by safeguarded Newton.
  * ``numpy_loop``    - the very same per-road code run as plain Python
                        (scalar math, no JIT).
  * ``solve_ivp_road`` - scipy ``solve_ivp`` per period (via the test oracle
                        ``tests/reference_model.simulate_ref``).

Contact solve (soft soil): with m = (2n+1)/2 and
C = b (3-n) (k_c/b + k_phi) sqrt(D) / 3 (so W = C z0^m inverts Bekker's eq. 18),
z0 is the root in (0, q) of r(z) = C z^m + k_t z - k_t q (r(0) < 0 < r(q),
r increasing); W = k_t (q - z0).  Newton, warm-started from the previous
solution of the same road, kept inside the shrinking bracket with a bisection
fallback, stopped when the step is below 1e-14 q.

Run ``python benchmarks/peers.py`` for timings and agreement checks.
"""

from __future__ import annotations

import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir, "tests"))
import reference_model as rm

DEFAULT_VEHICLE = rm.DEFAULT_VEHICLE
DEFAULT_SOIL = rm.DEFAULT_SOIL
DEFAULT_VIC = rm.DEFAULT_VIC
DEFAULT_SKYHOOK_C = rm.DEFAULT_SKYHOOK_C
METRIC_NAMES = rm.METRIC_NAMES
G = rm.G

_CTRL = {"passive": 0, "lqr": 1, "vic": 2, "skyhook": 3}
_TERRAIN = {"rigid": 0, "soft": 1}

# indices into the packed parameter vector
(_MS, _MU, _KS, _CS, _KT, _WS, _QS, _CB, _MEXP, _ZSTAT, _CSKY) = range(11)


# ----------------------------------------------------------------------------
# Per-road kernel, written once in plain Python and compiled (or not) by a
# decorator so that numba_batch and numpy_loop run literally the same code.
# ----------------------------------------------------------------------------
def _build(decorate, parallel_decorate, prange_fn=range, algo="newton"):
    # algo "newton": the straightforward loop (Newton from the last solution of the
    # same road). algo "jaxsus": jaxsus's own contact algorithm copied into the loop
    # (second-order Taylor predictor from the period-start solution, one Halley step).
    taylor = algo == "jaxsus"

    def contact_newton(q, k_t, Cb, m, zguess):
        """Returns (W, z0) for compression q; zguess warm-starts Newton."""
        if q <= 0.0:
            return 0.0, 0.0
        tol = 1e-14 * q
        lo = 0.0
        hi = q
        z = zguess
        if not (z > 0.0 and z < q):
            z = 0.5 * q
        for _ in range(200):
            zm1 = z ** (m - 1.0)
            r = Cb * zm1 * z + k_t * (z - q)
            if r == 0.0:
                break
            if r > 0.0:
                hi = z
            else:
                lo = z
            dz = r / (m * Cb * zm1 + k_t)
            if abs(dz) <= tol:  # converged Newton step (test before the bracket: a step
                z -= dz  # below rounding would otherwise look "outside" and bisect)
                break
            znew = z - dz
            if not (znew > lo and znew < hi):
                znew = 0.5 * (lo + hi)  # safeguard: bisection inside the bracket
            if hi - lo <= tol:
                z = znew
                break
            z = znew
        return k_t * (q - z), z

    def contact_halley(q, k_t, Cb, m, zguess):
        """Returns (W, z0) for compression q; zguess warm-starts the iteration.

        The same safeguarded Halley iteration as jaxsus (every derivative of r
        from the one power z^m), stopped on the same predicted-error test
        (leading error term <= 8 eps q)."""
        if q <= 0.0:
            return 0.0, 0.0
        tol = 8.0 * 2.220446049250313e-16 * q
        lo = 0.0
        hi = q
        z = zguess
        if not (z > 0.0 and z < q):
            z = q
        for _ in range(200):
            czm = Cb * z ** m
            r = czm + k_t * (z - q)
            if r == 0.0:
                break
            if r > 0.0:
                hi = z
            else:
                lo = z
            t = m * czm / z
            r1 = t + k_t
            a2 = (m - 1.0) * (t / r1) / (2.0 * z)
            a3 = (m - 2.0) * a2 / (3.0 * z)
            newton = -r / r1
            d = 1.0 + a2 * newton
            if d > 0.5 and d < 2.0:
                dz = newton / d
                err = (a2 * a2 + abs(a3)) * abs(dz) ** 3
            else:
                dz = newton
                err = abs(a2) * dz * dz
            if abs(dz) > 0.25 * z:
                err = max(err, abs(dz))
            znew = z + dz
            if not (znew >= lo and znew <= hi):
                znew = 0.5 * (lo + hi)  # safeguard: bisection inside the bracket
                err = hi - lo
            z = znew
            if err <= tol:
                break
        return k_t * (q - z), z

    contact_soft = decorate(contact_halley if taylor else contact_newton)

    def slopes(q, z0, k_t, m):
        """(dz0/dq, d2z0/dq2) at a root (C z^m = W there): the Taylor predictor."""
        czm = k_t * (q - z0)
        r1 = m * czm / z0 + k_t
        r2 = m * (m - 1.0) * czm / (z0 * z0)
        s1 = k_t / r1
        return s1, -r2 * s1 * s1 / r1

    slopes = decorate(slopes)

    def accel(zs, vs, zu, vu, F, zr, p, soft, zg, zP, qP, s1, s2):
        """(a_s, a_u, z0) at this state, held force F, held road sample zr."""
        q = p[_QS] + zr - zu
        if soft:
            if taylor:
                zg = zP + (q - qP) * (s1 + 0.5 * s2 * (q - qP))
            W, z0 = contact_soft(q, p[_KT], p[_CB], p[_MEXP], zg)
        else:
            W = p[_KT] * q if q > 0.0 else 0.0
            z0 = 0.0
        fe = p[_KS] * (zs - zu) + p[_CS] * (vs - vu)
        return (F - fe) / p[_MS], (fe - F + (W - p[_WS])) / p[_MU], z0

    accel = decorate(accel)

    def clip(x, lo, hi):
        return min(max(x, lo), hi)

    clip = decorate(clip)

    def sim_road(road, dt, ctrl, soft, p, K, vp, substeps, out):
        """Simulate one road; writes the six metrics into out[0:6]."""
        N = len(road)
        m_s = p[_MS]
        k_s = p[_KS]
        c_s = p[_CS]
        k_t = p[_KT]
        W_s = p[_WS]
        q_s = p[_QS]
        z_eq = road[0] - p[_ZSTAT] if soft else road[0]
        z_r0 = road[0]
        zs = z_eq
        zu = z_eq
        vs = 0.0
        vu = 0.0
        zg = p[_ZSTAT]  # Newton warm start
        zP = zg  # Taylor predictor base (algo "jaxsus"): sinkage, compression, slopes
        qP = q_s + zg
        s1 = 0.0
        s2 = 0.0
        a_prev = 0.0
        s_acc = 0.0
        s_defl = 0.0
        pk_defl = 0.0
        s_tire = 0.0
        s_abs_p = 0.0
        s_pos_p = 0.0
        h = dt / substeps
        for k in range(N):
            zr = road[k]
            defl = zs - zu
            fe = k_s * defl + c_s * (vs - vu)
            if ctrl == 0:
                F = 0.0
            elif ctrl == 1:
                F = -(K[0] * defl + K[1] * vs + K[2] * ((zu - z_eq) - (zr - z_r0)) + K[3] * vu)
            elif ctrl == 2:
                d = abs(defl)
                a = a_prev
                K_d = clip(vp[2] + vp[3] * d, vp[14], vp[15])
                M_d = clip(vp[0] + vp[4] * a - vp[5] * (d - vp[8]), vp[10], vp[11])
                C_d = clip(vp[1] - vp[6] * (d - vp[8]) + vp[7] * (a - vp[9]), vp[12], vp[13])
                F = (1.0 - m_s / M_d) * fe - (m_s / M_d) * (C_d * vs + K_d * (zs - z_eq))
            else:
                F = -p[_CSKY] * vs
            a_s = (F - fe) / m_s
            q = q_s + zr - zu
            if soft:
                if taylor:
                    zg = zP + (q - qP) * (s1 + 0.5 * s2 * (q - qP))
                W, z0 = contact_soft(q, k_t, p[_CB], p[_MEXP], zg)
                if z0 > 0.0:
                    zg = z0
                    if taylor:
                        zP, qP = z0, q
                        s1, s2 = slopes(q, z0, k_t, p[_MEXP])
            else:
                W = k_t * q if q > 0.0 else 0.0
            tire = (W - W_s) / k_t
            pw = F * (vs - vu)
            s_acc += a_s * a_s
            s_defl += defl * defl
            pk_defl = max(pk_defl, abs(defl))
            s_tire += tire * tire
            s_abs_p += abs(pw)
            if pw > 0.0:
                s_pos_p += pw
            a_prev = abs(a_s)
            for _ in range(substeps):
                a1, b1, g1 = accel(zs, vs, zu, vu, F, zr, p, soft, zg, zP, qP, s1, s2)
                if g1 > 0.0:
                    zg = g1
                zs2 = zs + 0.5 * h * vs
                vs2 = vs + 0.5 * h * a1
                zu2 = zu + 0.5 * h * vu
                vu2 = vu + 0.5 * h * b1
                a2, b2, g2 = accel(zs2, vs2, zu2, vu2, F, zr, p, soft, zg, zP, qP, s1, s2)
                if g2 > 0.0:
                    zg = g2
                zs3 = zs + 0.5 * h * vs2
                vs3 = vs + 0.5 * h * a2
                zu3 = zu + 0.5 * h * vu2
                vu3 = vu + 0.5 * h * b2
                a3, b3, g3 = accel(zs3, vs3, zu3, vu3, F, zr, p, soft, zg, zP, qP, s1, s2)
                if g3 > 0.0:
                    zg = g3
                zs4 = zs + h * vs3
                vs4 = vs + h * a3
                zu4 = zu + h * vu3
                vu4 = vu + h * b3
                a4, b4, g4 = accel(zs4, vs4, zu4, vu4, F, zr, p, soft, zg, zP, qP, s1, s2)
                if g4 > 0.0:
                    zg = g4
                zs = zs + h / 6.0 * (vs + 2.0 * vs2 + 2.0 * vs3 + vs4)
                vs = vs + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
                zu = zu + h / 6.0 * (vu + 2.0 * vu2 + 2.0 * vu3 + vu4)
                vu = vu + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        out[0] = math.sqrt(s_acc / N)
        out[1] = math.sqrt(s_defl / N)
        out[2] = pk_defl
        out[3] = math.sqrt(s_tire / N)
        out[4] = s_abs_p / N
        out[5] = s_pos_p / N

    sim_road = decorate(sim_road)

    def batch(roads, dt, ctrl, soft, p, K, vp, substeps, out):
        for i in prange_fn(roads.shape[0]):
            sim_road(roads[i], dt, ctrl, soft, p, K, vp, substeps, out[i])

    return sim_road, parallel_decorate(batch)


try:
    import numba
    from numba import njit
    from numba import prange as _nb_prange

    def _compile(algo="newton"):
        return _build(njit(cache=False), njit(parallel=True, cache=False), _nb_prange, algo)

    _HAVE_NUMBA = True
except ImportError:  # pragma: no cover - numba is a bench extra
    numba = None
    _HAVE_NUMBA = False

_py_sim_road, _ = _build(lambda f: f, lambda f: f)
_nb_batch = {}
CONTACT_ALGOS = ("newton", "jaxsus")


def _get_nb_batch(algo="newton"):
    if algo not in CONTACT_ALGOS:
        raise ValueError(f"contact_algo must be one of {CONTACT_ALGOS}, got {algo!r}")
    if algo not in _nb_batch:
        if not _HAVE_NUMBA:
            raise ImportError("numba is required for numba_batch (pip install jaxsus[bench])")
        _nb_batch[algo] = _compile(algo)[1]
    return _nb_batch[algo]


# ----------------------------------------------------------------------------
# Parameter packing
# ----------------------------------------------------------------------------
def _pack(controller, terrain, vehicle, soil, vic, lqr_K, lqr_weights, skyhook_c):
    if controller not in _CTRL:
        raise ValueError(f"unknown controller {controller!r}")
    if terrain not in _TERRAIN:
        raise ValueError(f"unknown terrain {terrain!r}")
    m_s, m_u = float(vehicle["m_s"]), float(vehicle["m_u"])
    k_t = float(vehicle["k_t"])
    b, D = float(vehicle["width"]), float(vehicle["diameter"])
    n = float(soil["n"])
    W_s = (m_s + m_u) * G
    Cb = b * (3.0 - n) * (soil["k_c"] / b + soil["k_phi"]) * math.sqrt(D) / 3.0
    p = np.array([m_s, m_u, float(vehicle["k_s"]), float(vehicle["c_s"]), k_t, W_s, W_s / k_t,
                  Cb, (2.0 * n + 1.0) / 2.0, rm.sinkage_ref(W_s, soil, b, D), float(skyhook_c)])
    if controller == "lqr":
        K = rm.lqr_ref(vehicle, *lqr_weights)[0] if lqr_K is None else lqr_K
        K = np.ascontiguousarray(np.asarray(K, dtype=np.float64).ravel())
    else:
        K = np.zeros(4)
    vp = np.array([vic["M_base"], vic["C_base"], vic["K_base"], vic["alpha"], vic["beta"],
                   vic["gamma"], vic["lambda_"], vic["epsilon"], vic["delta_ref"], vic["a_ref"],
                   vic["M_range"][0], vic["M_range"][1], vic["C_range"][0], vic["C_range"][1],
                   vic["K_range"][0], vic["K_range"][1]], dtype=np.float64)
    return _CTRL[controller], bool(_TERRAIN[terrain]), p, K, vp


def numba_batch(roads, dt, controller="vic", terrain="soft", vehicle=DEFAULT_VEHICLE,
                soil=DEFAULT_SOIL, vic=DEFAULT_VIC, lqr_K=None, lqr_weights=(0.8, 1000.0, 1000.0),
                skyhook_c=DEFAULT_SKYHOOK_C, substeps=1, contact_algo="newton") -> dict:
    """Compiled batch: roads (n_roads, N) -> dict of six metric arrays (n_roads,).

    `contact_algo`: "newton" (the straightforward loop) or "jaxsus" (jaxsus's
    predictor and Halley step, to compare implementations of one algorithm).
    """
    roads = np.ascontiguousarray(np.atleast_2d(np.asarray(roads, dtype=np.float64)))
    ctrl, soft, p, K, vp = _pack(controller, terrain, vehicle, soil, vic, lqr_K, lqr_weights,
                                 skyhook_c)
    out = np.zeros((roads.shape[0], 6))
    _get_nb_batch(contact_algo)(roads, float(dt), ctrl, soft, p, K, vp, int(substeps), out)
    return {name: out[:, j].copy() for j, name in enumerate(METRIC_NAMES)}


def numpy_loop(road, dt, controller="vic", terrain="soft", vehicle=DEFAULT_VEHICLE,
               soil=DEFAULT_SOIL, vic=DEFAULT_VIC, lqr_K=None, lqr_weights=(0.8, 1000.0, 1000.0),
               skyhook_c=DEFAULT_SKYHOOK_C, substeps=1) -> dict:
    """Plain Python/numpy loop over one road (the numba kernel's code, uncompiled)."""
    road = np.asarray(road, dtype=np.float64).ravel()
    ctrl, soft, p, K, vp = _pack(controller, terrain, vehicle, soil, vic, lqr_K, lqr_weights,
                                 skyhook_c)
    # plain Python floats/lists: scalar math without numpy-scalar overhead
    out = [0.0] * 6
    _py_sim_road(road.tolist(), float(dt), ctrl, soft, p.tolist(), K.tolist(), vp.tolist(),
                 int(substeps), out)
    return {name: float(out[j]) for j, name in enumerate(METRIC_NAMES)}


def solve_ivp_road(road, dt, controller="vic", terrain="soft", vehicle=DEFAULT_VEHICLE,
                   soil=DEFAULT_SOIL, vic=DEFAULT_VIC, lqr_K=None,
                   lqr_weights=(0.8, 1000.0, 1000.0), skyhook_c=DEFAULT_SKYHOOK_C,
                   ivp_method="DOP853") -> dict:
    """scipy solve_ivp per control period (the test oracle's integrator-free reference)."""
    return rm.simulate_ref(road, dt, controller, terrain, vehicle=vehicle, soil=soil, vic=vic,
                           lqr_weights=lqr_weights, skyhook_c=skyhook_c, method="solve_ivp",
                           ivp_method=ivp_method, lqr_K=lqr_K)


def iso_c_roads(n_roads, n_steps, dt, v=20.0, seed=0):
    """ISO 8608 class C roads by the exact recursion of docs/model.md sec. 3 (numpy seed)."""
    return rm.iso8608_roads_ref(n_roads, n_steps, dt, road_class="C", v=v, f_min=0.01, seed=seed)


def check_against_numba(batch_fn, dt=1e-3):
    """Self-check of a peer: its metrics against `numba_batch` on odd sizes (a padded block,
    a partial chunk); prints each and returns the worst relative difference."""
    worst = 0.0
    for n_roads, n_steps in ((3, 700), (37, 2000)):
        roads = iso_c_roads(n_roads, n_steps, dt, seed=1)
        err = _max_rel(batch_fn(roads, dt), numba_batch(roads, dt))
        worst = max(worst, err)
        print(f"  {n_roads} roads x {n_steps}: max rel diff vs numba_batch {err:.2e}")
    return worst


def _max_rel(a, b, floor=1e-12):
    worst = 0.0
    for name in METRIC_NAMES:
        x = np.asarray(a[name], float)
        y = np.asarray(b[name], float)
        worst = max(worst, float(np.max(np.abs(x - y) / np.maximum(np.abs(y), floor))))
    return worst


def main():
    dt = 1e-3
    print(f"numba {numba.__version__ if numba else 'missing'}, threads "
          f"{numba.get_num_threads() if numba else 0}, cpu count {os.cpu_count()}")

    # compile
    t0 = time.perf_counter()
    numba_batch(iso_c_roads(2, 10, dt), dt, "vic", "soft")
    t_compile = time.perf_counter() - t0
    print(f"numba compile (first call, tiny input): {t_compile:.2f} s")

    # agreement with the oracle: 2 roads x 2 s, every controller and terrain
    small = iso_c_roads(2, 2000, dt)
    worst_all = 0.0
    for terrain in ("soft", "rigid"):
        for ctrl in ("passive", "lqr", "vic", "skyhook"):
            nb = numba_batch(small, dt, ctrl, terrain)
            refs = [rm.simulate_ref(r, dt, ctrl, terrain, method="rk4") for r in small]
            ref = {k: np.array([r[k] for r in refs]) for k in METRIC_NAMES}
            err = _max_rel(nb, ref)
            worst_all = max(worst_all, err)
            print(f"  numba vs simulate_ref(rk4) {ctrl:8s} {terrain:5s}: max rel diff {err:.2e}")
    print(f"numba agreement with simulate_ref: worst {worst_all:.2e} "
          f"({'PASS' if worst_all < 1e-9 else 'FAIL'} at 1e-9)")

    # throughput: 1024 roads x 10 s
    n_roads, n_steps = 1024, 10000
    roads = iso_c_roads(n_roads, n_steps, dt)
    for ctrl, terrain in (("vic", "soft"), ("passive", "rigid")):
        numba_batch(roads[:2, :10], dt, ctrl, terrain)
        t0 = time.perf_counter()
        numba_batch(roads, dt, ctrl, terrain)
        t = time.perf_counter() - t0
        print(f"numba_batch {ctrl}/{terrain} {n_roads} roads x {n_steps} steps: {t:.2f} s, "
              f"{n_roads * n_steps / t:.3e} road-steps/s")

    # plain Python loop and solve_ivp on one short road
    road = roads[0, :1000]
    t0 = time.perf_counter()
    r_np = numpy_loop(road, dt, "vic", "soft")
    t = time.perf_counter() - t0
    print(f"numpy_loop vic/soft 1 road x {road.size} steps: {t:.3f} s, "
          f"{road.size / t:.3e} road-steps/s")
    t0 = time.perf_counter()
    r_ivp = solve_ivp_road(road, dt, "vic", "soft")
    t = time.perf_counter() - t0
    print(f"solve_ivp_road vic/soft 1 road x {road.size} steps: {t:.3f} s, "
          f"{road.size / t:.3e} road-steps/s")
    r_nb = numba_batch(road[None, :], dt, "vic", "soft")
    print(f"  numpy_loop vs numba max rel diff {_max_rel(r_np, r_nb):.2e}; "
          f"solve_ivp vs numba (RK4 1 step/period) {_max_rel(r_nb, r_ivp):.2e}")


if __name__ == "__main__":
    main()
