"""Benchmark of jaxsus against its peers (GitHub issue 4).

    python benchmarks/bench.py [--quick] [--json] [--out DIR] [--devices 1,2]

Measures, in one run and on one machine (every configuration in a fresh
subprocess, so compile times and peak memory are clean and the CPU device
count can be chosen before JAX starts):

  * forward throughput (road-steps/s) of `jaxsus.simulate`, float64 and
    float32, on 1 and 2 devices, beside `peers.numba_batch` (prange over roads,
    all threads and 1 thread) on the very same roads; `peers.numpy_loop` and
    `peers.solve_ivp_road` on one short road (extrapolated);
  * agreement of the six metrics: jaxsus vs numba, float32 vs float64,
    sharded vs unsharded (in one process and across processes);
  * first-call compile time (first call minus steady-state call) of the
    forward and of the gradient, and the number of XLA compilations per call
    (a steady-state call that compiles is a recompilation bug);
  * reverse-mode gradient (`jax.value_and_grad` of the mean rms_body_acc
    w.r.t. eight VIC parameters) with and without `remat_segment=K`: time
    against the forward time in the same process, and peak RSS;
  * scaling: throughput against batch size, one line per device count (and
    numba for reference), plotted to `scaling.png`.

Writes `bench.json` (every number) and `scaling.png` to the output directory
(default `benchmarks/out/`); prints the table to stdout (`--json`: the JSON
instead) and one progress line per measurement to stderr. Nothing is asserted:
the targets of issue 4 are reported as met or not met.

On CPU the devices are XLA host devices
(`XLA_FLAGS=--xla_force_host_platform_device_count=n`, set in each child). On
a GPU machine the child uses the first n of `jax.local_devices()` instead.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import resource
import subprocess
import sys
import tempfile
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)

DT = 1e-3
SOIL = "sandy_loam_15"
ROAD_CLASS, SPEED, SEED = "C", 20.0, 0
VIC_PARAMS = ("C_base", "M_base", "K_base", "alpha", "beta", "gamma", "lambda_", "epsilon")
METRIC_NAMES = ("rms_body_acc", "rms_susp_defl", "peak_susp_defl", "rms_tire_defl",
                "mean_abs_power", "mean_pos_power")

CONFIGS = {
    "full": dict(
        n_roads=1024, n_steps=10_000, repeats=3,
        grad_n_roads=1024, grad_n_steps=10_000, grad_repeats=2,
        grad_K=[None, 10, 100, 1000], grad_K_multi=[100], grad_headline_K=100,
        scaling_batches=[16, 64, 256, 1024, 4096], scaling_steps=2000, scaling_repeats=3,
        numpy_steps=2000, ivp_steps=1000,
    ),
    "quick": dict(
        n_roads=128, n_steps=2000, repeats=2,
        grad_n_roads=128, grad_n_steps=2000, grad_repeats=2,
        grad_K=[None, 100], grad_K_multi=[], grad_headline_K=100,
        scaling_batches=[16, 64, 256], scaling_steps=500, scaling_repeats=2,
        numpy_steps=1000, ivp_steps=200,
    ),
}

TARGETS = {
    "forward_speedup_vs_numba": 3.0,  # >=
    "grad_over_forward": 3.0,  # <=
    "compile_s": 10.0,  # <=
    "float32_speed_ratio": 1.0,  # >= (f32 throughput / f64 throughput)
    "float32_rel_diff": 0.01,  # <=
    "jax_vs_numba_rel_diff": 1e-9,  # ~
}

BYTES_PER_ROAD_STEP_NO_REMAT = 1000  # measured ~720 B on CPU float64; used to skip if RAM is short


def log(msg):
    print(f"[bench] {msg}", file=sys.stderr, flush=True)


def _cpu_s():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _maxrss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def _max_rel(a, b, floor=1e-12):
    """Max over metrics and roads of |a - b| / max(|b|, floor)."""
    import numpy as np

    worst, per = 0.0, {}
    for name in METRIC_NAMES:
        x = np.asarray(a[name], dtype=np.float64)
        y = np.asarray(b[name], dtype=np.float64)
        d = float(np.max(np.abs(x - y) / np.maximum(np.abs(y), floor)))
        per[name] = d
        worst = max(worst, d)
    return worst, per


def _bit_identical(a, b):
    import numpy as np

    return all(np.array_equal(np.asarray(a[k]), np.asarray(b[k])) for k in METRIC_NAMES)


# =============================================================================
# Workers (run in a fresh subprocess each)
# =============================================================================
class _Compiles:
    """Counts XLA backend compilations (and all compile-phase seconds) via jax.monitoring."""

    def __init__(self):
        import jax.monitoring

        self.events = []
        jax.monitoring.register_event_duration_secs_listener(self._on)

    def _on(self, event, duration, **kwargs):
        if event.startswith("/jax/core/compile") or "compile" in event:
            self.events.append((event, float(duration)))

    def mark(self):
        return len(self.events)

    def since(self, mark):
        ev = self.events[mark:]
        n = sum(1 for e, _ in ev if e.endswith("backend_compile_duration"))
        phases = {}
        for e, d in ev:
            phases[e] = phases.get(e, 0.0) + d
        return n, phases


def _timed_calls(fn, n_calls, label, comp, size, between=None):
    """Call fn() n_calls times (blocking); return per-call records. Call 0 is the warm-up.

    `between()`, if given, runs before every steady-state call (interleaved peer timing).
    """
    import jax

    calls = []
    for i in range(n_calls):
        if between is not None and i > 0:
            between()
        m = comp.mark()
        c0 = _cpu_s()
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        t = time.perf_counter() - t0
        cpu = _cpu_s() - c0
        n_comp, phases = comp.since(m)
        calls.append({"s": t, "cores_busy": cpu / t if t > 0 else None, "xla_compiles": n_comp,
                      "compile_phase_s": {k.rsplit("/", 1)[-1]: v for k, v in phases.items()}})
        log(f"  {label} call {i + 1}/{n_calls}: {t:.3f} s"
            + (f" ({size / t:.3g} road-steps/s)" if size else "")
            + f", {cpu / t:.2f} cores busy, {n_comp} XLA compile(s)")
    steady = [c["s"] for c in calls[1:]] or [calls[0]["s"]]
    best = min(steady)
    summary = {
        "calls": calls,
        "first_s": calls[0]["s"],
        "best_s": best,
        "compile_s": calls[0]["s"] - best,
        "throughput": size / best if size else None,
        "recompiled_on_later_calls": any(c["xla_compiles"] > 0 for c in calls[1:]),
    }
    return out, summary


def _jax_setup(n_dev):
    import jax
    import jaxsus

    local = jax.local_devices()
    if n_dev > len(local):
        raise SystemExit(f"asked for {n_dev} devices, have {len(local)}")
    devices = "auto" if n_dev == len(local) else (None if n_dev == 1 else local[:n_dev])
    model = jaxsus.Model(terrain=jaxsus.get_soil(SOIL), controller=jaxsus.VIC(), dt=DT)
    info = {"n_devices": n_dev, "local_devices": len(local), "platform": local[0].platform,
            "device_kind": local[0].device_kind, "jax": jax.__version__}
    return jax, jaxsus, model, devices, info


def _metrics_dict(res):
    import numpy as np

    return {k: np.asarray(getattr(res.metrics, k)) for k in METRIC_NAMES}


class _NumbaInterleaved:
    """numba_batch timed in the jaxsus process, one call between jaxsus calls (same conditions)."""

    def __init__(self, roads_np, label):
        sys.path.insert(0, HERE)
        import numba
        import peers

        self.peers, self.roads, self.label = peers, roads_np, label
        self.threads = numba.get_num_threads()
        self.calls = []
        self.ready = False

    def __call__(self):
        if not self.ready:  # compile (timed in the numba worker) and warm up, not counted
            self.peers.numba_batch(self.roads[:2, :10], DT)
            self.peers.numba_batch(self.roads, DT)
            self.ready = True
        c0, t0 = _cpu_s(), time.perf_counter()
        self.peers.numba_batch(self.roads, DT)
        t = time.perf_counter() - t0
        self.calls.append({"s": t, "cores_busy": (_cpu_s() - c0) / t})
        log(f"  {self.label} (interleaved) numba_batch {self.threads} thr: {t:.3f} s "
            f"({self.roads.size / t:.3g} road-steps/s), {self.calls[-1]['cores_busy']:.2f} "
            "cores busy")

    def summary(self):
        best = min(c["s"] for c in self.calls)
        return {"threads": self.threads, "calls": self.calls, "best_s": best,
                "throughput": self.roads.size / best}


def worker_forward(a):
    import numpy as np

    jax, jaxsus, model, devices, info = _jax_setup(a["n_dev"])
    import jax.numpy as jnp

    comp = _Compiles()
    roads_np = np.ascontiguousarray(np.load(a["roads"]))
    roads = jnp.asarray(roads_np)
    size = roads.size
    out = {"info": info, "shape": list(roads.shape), "rss_before_mb": _maxrss_mb()}
    saved = {}
    nb = None
    for dtype in ("float64", "float32"):
        r = jax.block_until_ready(roads.astype(dtype))
        def fn(r=r):
            return jaxsus.simulate(model, r, devices=devices)

        label = f"forward {dtype} {a['n_dev']} dev"
        if dtype == "float64" and a.get("interleave_numba"):
            nb = _NumbaInterleaved(roads_np, label)
        res, s = _timed_calls(fn, 1 + a["repeats"], label, comp, size,
                              between=nb if dtype == "float64" else None)
        out[dtype] = s
        saved[dtype] = _metrics_dict(res)
        if nb is not None and dtype == "float64":
            out["numba_interleaved"] = nb.summary()
    if a["n_dev"] > 1:  # the same process, unsharded (one device): must not change results
        r = roads
        res, s = _timed_calls(lambda: jaxsus.simulate(model, r, devices=None),
                              1 + a["repeats"], "forward float64 unsharded (devices=None)",
                              comp, size)
        out["float64_unsharded"] = s
        un = _metrics_dict(res)
        out["sharded_vs_unsharded"] = {"bit_identical": _bit_identical(saved["float64"], un),
                                       "max_rel_diff": _max_rel(saved["float64"], un)[0]}
        log(f"  sharded vs unsharded: bit-identical {out['sharded_vs_unsharded']['bit_identical']}"
            f", max rel diff {out['sharded_vs_unsharded']['max_rel_diff']:.2e}")
    out["f32_vs_f64"] = dict(zip(("max_rel_diff", "per_metric"),
                                 _max_rel(saved["float32"], saved["float64"]), strict=True))
    out["rss_peak_mb"] = _maxrss_mb()
    np.savez(a["metrics_out"], **{f"{d}__{k}": v for d, m in saved.items() for k, v in m.items()})
    return out


def worker_grad(a):
    import numpy as np

    jax, jaxsus, model, devices, info = _jax_setup(a["n_dev"])
    import equinox as eqx
    import jax.numpy as jnp

    comp = _Compiles()
    roads = jnp.asarray(np.load(a["roads"])[:a["n_roads"], :a["n_steps"]])
    size = roads.size
    K = a["K"]
    out = {"info": info, "K": K, "shape": list(roads.shape), "rss_before_mb": _maxrss_mb()}

    _, fwd = _timed_calls(lambda: jaxsus.simulate(model, roads, devices=devices),
                          1 + a["repeats"], f"forward (for the ratio) {a['n_dev']} dev", comp, size)
    out["forward"] = fwd
    out["rss_after_forward_mb"] = _maxrss_mb()

    p0 = tuple(getattr(model.controller, n) for n in VIC_PARAMS)

    def loss(p):
        m = eqx.tree_at(lambda m: tuple(getattr(m.controller, n) for n in VIC_PARAMS), model,
                        tuple(p))
        res = jaxsus.simulate(m, roads, remat_segment=K, devices=devices)
        return jnp.mean(res.metrics.rms_body_acc)

    vg = jax.value_and_grad(loss)  # as a user would write it (README); not wrapped in jit
    (val, grads), g = _timed_calls(lambda: vg(p0), 1 + a["repeats"],
                                   f"value_and_grad remat_segment={K} {a['n_dev']} dev",
                                   comp, size)
    out["grad"] = g
    out["grad_over_forward"] = g["best_s"] / fwd["best_s"]
    out["rss_peak_mb"] = _maxrss_mb()
    out["value"] = float(val)
    out["grads"] = {n: float(x) for n, x in zip(VIC_PARAMS, grads, strict=True)}
    log(f"  grad/forward = {out['grad_over_forward']:.2f}, peak RSS {out['rss_peak_mb']:.0f} MB "
        f"(after forward {out['rss_after_forward_mb']:.0f} MB)")
    return out


def worker_scaling(a):
    import numpy as np

    jax, jaxsus, model, devices, info = _jax_setup(a["n_dev"])
    import jax.numpy as jnp

    comp = _Compiles()
    all_roads = np.load(a["roads"])
    out = {"info": info, "n_steps": int(all_roads.shape[1]), "points": []}
    for b in a["batches"]:
        r = jnp.asarray(all_roads[:b])
        _, s = _timed_calls(lambda r=r: jaxsus.simulate(model, r, devices=devices),
                            1 + a["repeats"], f"scaling {a['n_dev']} dev batch {b}", comp, r.size)
        out["points"].append({"batch": b, **s})
    return out


def worker_numba(a):
    import numpy as np

    sys.path.insert(0, HERE)
    import numba
    import peers

    roads = np.ascontiguousarray(np.load(a["roads"]))
    size = roads.size
    out = {"numba": numba.__version__, "threads": numba.get_num_threads()}

    t0 = time.perf_counter()
    peers.numba_batch(roads[:2, :10], DT)  # compiles the kernel
    out["compile_s"] = time.perf_counter() - t0
    log(f"  numba compile (first call, 2 roads x 10 steps): {out['compile_s']:.2f} s "
        f"({out['threads']} threads)")

    calls = []
    res = None
    for i in range(1 + a["repeats"]):
        c0, t0 = _cpu_s(), time.perf_counter()
        res = peers.numba_batch(roads, DT)
        t = time.perf_counter() - t0
        calls.append({"s": t, "cores_busy": (_cpu_s() - c0) / t})
        log(f"  numba_batch {out['threads']} thr call {i + 1}/{1 + a['repeats']}: {t:.3f} s "
            f"({size / t:.3g} road-steps/s), {calls[-1]['cores_busy']:.2f} cores busy")
    best = min(c["s"] for c in calls[1:])
    out["batch"] = {"calls": calls, "first_s": calls[0]["s"], "best_s": best,
                    "throughput": size / best, "shape": list(roads.shape)}
    np.savez(a["metrics_out"], **res)

    if a.get("jaxsus_algo"):
        # The same loop with jaxsus's own contact algorithm (Taylor predictor + one
        # Halley step) instead of the straightforward Newton: separates what the
        # algorithm buys from what the JAX implementation buys.
        peers.numba_batch(roads[:2, :10], DT, contact_algo="jaxsus")
        ts = []
        for i in range(1 + a["repeats"]):
            t0 = time.perf_counter()
            res_j = peers.numba_batch(roads, DT, contact_algo="jaxsus")
            ts.append(time.perf_counter() - t0)
            log(f"  numba_batch (jaxsus's contact algorithm) {out['threads']} thr call "
                f"{i + 1}/{1 + a['repeats']}: {ts[-1]:.3f} s ({size / ts[-1]:.3g} road-steps/s)")
        best_j = min(ts[1:])
        out["batch_jaxsus_algo"] = {"best_s": best_j, "throughput": size / best_j,
                                    "rel_diff_vs_newton": _max_rel(res_j, res)[0]}

    if a.get("per_road"):
        road_np = roads[0, :a["numpy_steps"]]
        ts = []
        for _ in range(2):
            t0 = time.perf_counter()
            r_np = peers.numpy_loop(road_np, DT)
            ts.append(time.perf_counter() - t0)
        out["numpy_loop"] = {"steps": int(road_np.size), "best_s": min(ts),
                             "throughput": road_np.size / min(ts),
                             "rel_diff_vs_numba": _max_rel(
                                 r_np, peers.numba_batch(road_np[None], DT))[0]}
        log(f"  numpy_loop 1 road x {road_np.size}: {min(ts):.3f} s "
            f"({out['numpy_loop']['throughput']:.3g} road-steps/s)")
        road_ivp = roads[0, :a["ivp_steps"]]
        t0 = time.perf_counter()
        r_ivp = peers.solve_ivp_road(road_ivp, DT)
        t = time.perf_counter() - t0
        out["solve_ivp_road"] = {"steps": int(road_ivp.size), "best_s": t,
                                 "throughput": road_ivp.size / t,
                                 "rel_diff_vs_numba": _max_rel(
                                     r_ivp, peers.numba_batch(road_ivp[None], DT))[0]}
        log(f"  solve_ivp_road (DOP853 per period) 1 road x {road_ivp.size}: {t:.3f} s "
            f"({out['solve_ivp_road']['throughput']:.3g} road-steps/s)")

    if a.get("scaling_roads"):
        sr = np.ascontiguousarray(np.load(a["scaling_roads"]))
        out["scaling"] = {"n_steps": int(sr.shape[1]), "points": []}
        for b in a["batches"]:
            r = np.ascontiguousarray(sr[:b])
            ts = []
            for _ in range(1 + a["repeats"]):
                t0 = time.perf_counter()
                peers.numba_batch(r, DT)
                ts.append(time.perf_counter() - t0)
            best = min(ts[1:])
            out["scaling"]["points"].append({"batch": b, "best_s": best,
                                             "throughput": r.size / best})
            log(f"  scaling numba batch {b}: {best:.3f} s ({r.size / best:.3g} road-steps/s)")
    return out


WORKERS = {"forward": worker_forward, "grad": worker_grad, "scaling": worker_scaling,
           "numba": worker_numba}


def _worker_main(kind, args_path, result_path):
    with open(args_path) as fh:
        a = json.load(fh)
    res = WORKERS[kind](a)
    res["wall_rss_peak_mb"] = _maxrss_mb()
    with open(result_path, "w") as fh:
        json.dump(res, fh)


# =============================================================================
# Parent: orchestration, comparisons, report
# =============================================================================
def _child_env(n_dev=None, numba_threads=None):
    env = dict(os.environ)
    if n_dev is not None:
        flags = re.sub(r"--xla_force_host_platform_device_count=\S+", "",
                       env.get("XLA_FLAGS", "")).strip()
        env["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n_dev}".strip()
    if numba_threads is not None:
        env["NUMBA_NUM_THREADS"] = str(numba_threads)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _machine_busy_s():
    """Busy CPU seconds of the whole machine so far (/proc/stat), or None."""
    try:
        with open("/proc/stat") as fh:
            f = [int(x) for x in fh.readline().split()[1:]]
        hz = os.sysconf("SC_CLK_TCK")
        busy = f[0] + f[1] + f[2] + f[5] + f[6] + (f[7] if len(f) > 7 else 0)  # steal counts
        return busy / hz
    except Exception:
        return None


def _children_cpu_s():
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


class Runner:
    def __init__(self, tmp):
        self.tmp = tmp
        self.count = 0
        self.stderr_other = []
        self.noise = []

    def run(self, kind, args, label, n_dev=None, numba_threads=None):
        self.count += 1
        ap = os.path.join(self.tmp, f"args{self.count}.json")
        rp = os.path.join(self.tmp, f"result{self.count}.json")
        with open(ap, "w") as fh:
            json.dump(args, fh)
        log(f"{label} (fresh subprocess)")
        busy0, ours0 = _machine_busy_s(), _children_cpu_s() + _cpu_s()
        t0 = time.perf_counter()
        proc = subprocess.Popen(
            [sys.executable, os.path.abspath(__file__), "--worker", kind, ap, rp],
            env=_child_env(n_dev, numba_threads), stderr=subprocess.PIPE, stdout=subprocess.PIPE,
            text=True, cwd=ROOT)
        other = []

        def relay():
            for line in proc.stderr:
                if line.startswith("[bench]"):
                    sys.stderr.write(line)
                    sys.stderr.flush()
                elif line.strip():
                    other.append(line.rstrip())

        th = threading.Thread(target=relay, daemon=True)
        th.start()
        stdout = proc.stdout.read()
        rc = proc.wait()
        th.join()
        if other:
            self.stderr_other.append({"worker": label, "lines": other[-20:]})
        if rc != 0 or not os.path.exists(rp):
            sys.stderr.write("\n".join(other[-40:]) + "\n" + stdout)
            raise RuntimeError(f"worker {label!r} failed (exit {rc})")
        with open(rp) as fh:
            res = json.load(fh)
        wall = time.perf_counter() - t0
        res["worker_wall_s"] = wall
        busy1, ours1 = _machine_busy_s(), _children_cpu_s() + _cpu_s()
        if busy0 is not None and busy1 is not None:
            # CPU used by other processes on this machine while the worker ran (noise)
            res["other_processes_cores"] = max(0.0, ((busy1 - busy0) - (ours1 - ours0)) / wall)
            self.noise.append((label, res["other_processes_cores"]))
            log(f"  (other processes used {res['other_processes_cores']:.2f} cores on average "
                f"during this worker)")
        return res


def _machine():
    model_name, cores = platform.processor() or "unknown", os.cpu_count()
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                model_name = line.split(":", 1)[1].strip()
    except Exception:
        pass
    try:
        with open("/proc/meminfo") as fh:
            mem = {ln.split(":")[0]: int(ln.split()[1]) for ln in fh if ":" in ln}
        mem_gb = mem.get("MemTotal", 0) / 2**20
        avail_gb = mem.get("MemAvailable", 0) / 2**20
    except Exception:
        mem_gb = avail_gb = float("nan")
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    return {"cpu": model_name, "cores": cores, "mem_gb": mem_gb, "mem_available_gb": avail_gb,
            "loadavg_at_start": load, "python": platform.python_version(),
            "platform": platform.platform()}


_BURN = ("import time\nt = time.perf_counter()\nx = 0\nfor i in range(6_000_000):\n"
         "    x += i\nprint(time.perf_counter() - t)\n")


def probe_cores():
    """Effective parallel cores right now: one CPU-bound process alone, then one per core at once.

    On a shared or oversubscribed machine this is below os.cpu_count(); it is
    printed beside the timings so that noisy runs can be recognised.
    """
    n = os.cpu_count() or 1

    def burn(k):
        procs = [subprocess.Popen([sys.executable, "-c", _BURN], stdout=subprocess.PIPE, text=True)
                 for _ in range(k)]
        return [float(p.communicate()[0]) for p in procs]

    t1 = min(burn(1)[0] for _ in range(2))
    tn = max(burn(n))
    eff = n * t1 / tn
    log(f"core probe: 1 process {t1:.2f} s, {n} at once {tn:.2f} s -> {eff:.2f} effective cores")
    return {"cores": n, "one_s": t1, "all_s": tn, "effective_cores": eff}


def _versions():
    import importlib.metadata as md

    out = {}
    for p in ("jax", "jaxlib", "numba", "numpy", "equinox", "scipy", "jaxsus"):
        try:
            out[p] = md.version(p)
        except md.PackageNotFoundError:
            out[p] = None
    return out


def source_fingerprint():
    """sha256 of jaxsus/**/*.py (and peers.py): detects the code changing during a run."""
    import hashlib

    h = hashlib.sha256()
    pkg = os.path.join(ROOT, "jaxsus")
    files = sorted(os.path.join(d, f) for d, _, fs in os.walk(pkg) for f in fs if f.endswith(".py"))
    for path in files + [os.path.join(HERE, "peers.py")]:
        with open(path, "rb") as fh:
            h.update(os.path.relpath(path, ROOT).encode() + b"\0" + fh.read())
    return h.hexdigest()[:16]


def _git_state():
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                             text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "jaxsus", "benchmarks/peers.py"],
                               cwd=ROOT, capture_output=True, text=True).stdout.strip()
        return {"commit": rev, "jaxsus_uncommitted_changes": bool(dirty)}
    except Exception:
        return {}


def _load_npz(path):
    import numpy as np

    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def run_benchmark(quick, device_counts, out_dir):
    import numpy as np

    cfg = CONFIGS["quick" if quick else "full"]
    t_start = time.perf_counter()
    os.makedirs(out_dir, exist_ok=True)
    R = {"mode": "quick" if quick else "full", "config": cfg,
         "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
         "machine": _machine(), "versions": _versions(), "targets": TARGETS,
         "setup": {"soil": SOIL, "controller": "VIC() defaults", "road": f"ISO {ROAD_CLASS}",
                   "speed_m_s": SPEED, "seed": SEED, "dt": DT, "contact": "exact",
                   "substeps": 1}}
    multi = [n for n in device_counts if n > 1]
    R["core_probe_start"] = probe_cores()
    R["source"] = {"fingerprint_start": source_fingerprint(), **_git_state()}

    with tempfile.TemporaryDirectory(prefix="jaxsus_bench_") as tmp:
        # --- roads: generated once by jaxsus, handed to every worker as the same .npy
        log("generating roads with jaxsus.generate_roads")
        import jaxsus

        n_main = max(cfg["n_roads"], cfg["grad_n_roads"])
        s_main = max(cfg["n_steps"], cfg["grad_n_steps"])
        roads_main = np.asarray(jaxsus.generate_roads(
            SEED, jaxsus.iso_road(ROAD_CLASS, SPEED), n_main, s_main, DT))
        fwd_path = os.path.join(tmp, "roads_fwd.npy")
        np.save(fwd_path, np.ascontiguousarray(roads_main[:cfg["n_roads"], :cfg["n_steps"]]))
        grad_path = os.path.join(tmp, "roads_grad.npy")
        np.save(grad_path, roads_main)
        roads_sc = np.asarray(jaxsus.generate_roads(
            SEED, jaxsus.iso_road(ROAD_CLASS, SPEED), max(cfg["scaling_batches"]),
            cfg["scaling_steps"], DT))
        sc_path = os.path.join(tmp, "roads_scaling.npy")
        np.save(sc_path, roads_sc)
        del roads_main, roads_sc
        run = Runner(tmp)

        # --- forward, per device count
        R["forward"] = {}
        fwd_metrics = {}
        for n in device_counts:
            mp = os.path.join(tmp, f"fwd_metrics_{n}.npz")
            R["forward"][str(n)] = run.run(
                "forward", {"roads": fwd_path, "n_dev": n, "repeats": cfg["repeats"],
                            "metrics_out": mp, "interleave_numba": True},
                f"forward float64+float32, {n} device(s), {cfg['n_roads']} x {cfg['n_steps']}",
                n_dev=n)
            fwd_metrics[n] = _load_npz(mp)

        # --- numba (all threads, with per-road peers and scaling) and numba 1 thread
        mp = os.path.join(tmp, "numba_metrics.npz")
        R["numba"] = run.run(
            "numba", {"roads": fwd_path, "repeats": cfg["repeats"], "metrics_out": mp,
                      "per_road": True, "jaxsus_algo": True, "numpy_steps": cfg["numpy_steps"],
                      "ivp_steps": cfg["ivp_steps"], "scaling_roads": sc_path,
                      "batches": cfg["scaling_batches"]},
            f"numba_batch ({os.cpu_count()} threads), numpy_loop, solve_ivp_road")
        nb_metrics = _load_npz(mp)
        mp1 = os.path.join(tmp, "numba1_metrics.npz")
        R["numba_1thread"] = run.run(
            "numba", {"roads": fwd_path, "repeats": max(1, cfg["repeats"] - 1),
                      "metrics_out": mp1}, "numba_batch (1 thread)", numba_threads=1)

        # --- agreement
        agree = {}
        for n in device_counts:
            f64 = {k: fwd_metrics[n][f"float64__{k}"] for k in METRIC_NAMES}
            worst, per = _max_rel(f64, nb_metrics)
            agree[f"jaxsus_{n}dev_vs_numba"] = {"max_rel_diff": worst, "per_metric": per}
        if len(device_counts) > 1:
            base = {k: fwd_metrics[device_counts[0]][f"float64__{k}"] for k in METRIC_NAMES}
            for n in device_counts[1:]:
                other = {k: fwd_metrics[n][f"float64__{k}"] for k in METRIC_NAMES}
                agree[f"jaxsus_{n}dev_vs_{device_counts[0]}dev_processes"] = {
                    "bit_identical": _bit_identical(other, base),
                    "max_rel_diff": _max_rel(other, base)[0]}
        R["agreement"] = agree

        # --- gradient: remat sweep on 1 device, headline K on the multi-device count
        R["grad"] = []
        avail = R["machine"]["mem_available_gb"]
        gsize = cfg["grad_n_roads"] * cfg["grad_n_steps"]
        grad_jobs = [(1, K) for K in cfg["grad_K"]] + [(n, K) for n in multi
                                                       for K in cfg["grad_K_multi"]]
        for n, K in grad_jobs:
            if K is None and gsize * BYTES_PER_ROAD_STEP_NO_REMAT / 2**30 > 0.6 * avail:
                R["grad"].append({"K": None, "n_dev": n, "skipped": (
                    f"no-remat gradient needs ~{gsize * BYTES_PER_ROAD_STEP_NO_REMAT / 2**30:.1f}"
                    f" GB, {avail:.1f} GB available")})
                log(f"skipping no-remat gradient: {R['grad'][-1]['skipped']}")
                continue
            res = run.run("grad", {"roads": grad_path, "n_dev": n, "K": K,
                                   "n_roads": cfg["grad_n_roads"],
                                   "n_steps": cfg["grad_n_steps"],
                                   "repeats": cfg["grad_repeats"]},
                          f"gradient remat_segment={K}, {n} device(s), "
                          f"{cfg['grad_n_roads']} x {cfg['grad_n_steps']}", n_dev=n)
            res["n_dev"] = n
            R["grad"].append(res)

        # --- scaling
        R["scaling"] = {}
        for n in device_counts:
            R["scaling"][str(n)] = run.run(
                "scaling", {"roads": sc_path, "n_dev": n, "batches": cfg["scaling_batches"],
                            "repeats": cfg["scaling_repeats"]},
                f"scaling, {n} device(s), batches {cfg['scaling_batches']} x "
                f"{cfg['scaling_steps']} steps", n_dev=n)
        R["worker_stderr"] = run.stderr_other
        R["other_processes_cores"] = run.noise

    R["core_probe_end"] = probe_cores()
    R["source"]["fingerprint_end"] = source_fingerprint()
    R["source"]["changed_during_run"] = (R["source"]["fingerprint_end"]
                                         != R["source"]["fingerprint_start"])
    if R["source"]["changed_during_run"]:
        log("WARNING: jaxsus sources changed during the run; the figures mix two versions")
    R["summary"] = summarize(R, device_counts)
    R["bench_wall_s"] = time.perf_counter() - t_start
    R["machine"]["loadavg_at_end"] = os.getloadavg()
    R["plot"] = plot_scaling(R, os.path.join(out_dir, "scaling.png"))
    with open(os.path.join(out_dir, "bench.json"), "w") as fh:
        json.dump(R, fh, indent=1, default=float)
    return R


def summarize(R, device_counts):
    S = {}
    nb = R["numba"]["batch"]["throughput"]
    nb1 = R["numba_1thread"]["batch"]["throughput"]
    fw = R["forward"]
    one, top = str(device_counts[0]), str(max(device_counts))
    S["numba_threads"] = R["numba"]["threads"]
    S["forward_f64"] = {n: fw[n]["float64"]["throughput"] for n in fw}
    S["forward_f32"] = {n: fw[n]["float32"]["throughput"] for n in fw}
    # headline: jaxsus against the numba calls interleaved with it in the same process
    nbi = {n: fw[n]["numba_interleaved"]["throughput"] for n in fw}
    S["numba_interleaved"] = nbi
    S["numba_own_process"] = nb
    S["speedup_vs_numba_all_cores"] = fw[top]["float64"]["throughput"] / nbi[top]
    S["speedup_vs_numba_own_process"] = fw[top]["float64"]["throughput"] / nb
    nbj = R["numba"].get("batch_jaxsus_algo")
    S["numba_jaxsus_algo"] = None if nbj is None else nbj["throughput"]
    S["speedup_vs_numba_jaxsus_algo"] = (None if nbj is None
                                         else fw[top]["float64"]["throughput"] / nbj["throughput"])
    S["speedup_1dev_vs_numba_1thread"] = fw[one]["float64"]["throughput"] / nb1
    S["speedup_1dev_vs_numba_all_threads"] = fw[one]["float64"]["throughput"] / nbi[one]
    S["speedup_f32_vs_numba_all_cores"] = fw[top]["float32"]["throughput"] / nbi[top]
    S["f32_speed_ratio"] = {n: fw[n]["float32"]["throughput"] / fw[n]["float64"]["throughput"]
                            for n in fw}
    S["f32_rel_diff"] = max(fw[n]["f32_vs_f64"]["max_rel_diff"] for n in fw)
    S["jax_vs_numba_rel_diff"] = max(v["max_rel_diff"] for k, v in R["agreement"].items()
                                     if k.endswith("vs_numba"))
    S["compile_forward_s"] = fw[one]["float64"]["compile_s"]
    gr = [g for g in R["grad"] if "skipped" not in g]
    head = [g for g in gr if g["n_dev"] == 1 and g["K"] == R["config"]["grad_headline_K"]]
    head = head[0] if head else (gr[0] if gr else None)
    S["grad_headline"] = None if head is None else {
        "K": head["K"], "grad_over_forward": head["grad_over_forward"],
        "grad_throughput": head["grad"]["throughput"], "compile_s": head["grad"]["compile_s"],
        "rss_peak_mb": head["rss_peak_mb"]}
    S["compile_grad_s"] = None if head is None else head["grad"]["compile_s"]
    S["grad_over_forward"] = {f"{g['n_dev']}dev_K={g['K']}": g["grad_over_forward"] for g in gr}
    if gr:  # remat and sharding must not change the gradient
        g0 = gr[0]
        S["grad_agreement_max_rel_diff"] = max(
            max(abs(g["grads"][k] - g0["grads"][k]) / max(abs(g0["grads"][k]), 1e-300)
                for k in g0["grads"]) for g in gr)
    recompiled = []
    for n in fw:
        for d in ("float64", "float32", "float64_unsharded"):
            if d in fw[n] and fw[n][d]["recompiled_on_later_calls"]:
                recompiled.append(f"forward {d} {n} dev")
    for g in gr:
        for part in ("forward", "grad"):
            if g[part]["recompiled_on_later_calls"]:
                recompiled.append(f"{part} K={g['K']} {g['n_dev']} dev")
    for n, sc in R["scaling"].items():
        for p in sc["points"]:
            if p["recompiled_on_later_calls"]:
                recompiled.append(f"scaling batch {p['batch']} {n} dev")
    S["recompiled_on_later_calls"] = recompiled
    if len(device_counts) > 1:
        S["scaleout_speedup"] = fw[top]["float64"]["throughput"] / fw[one]["float64"]["throughput"]
        S["sharded_vs_unsharded"] = {
            "in_process": fw[top].get("sharded_vs_unsharded"),
            "across_processes": R["agreement"].get(f"jaxsus_{top}dev_vs_{one}dev_processes")}
    T = TARGETS
    gh = S["grad_headline"]
    S["targets"] = {
        "forward >= 3x numba (float64, all cores)": S["speedup_vs_numba_all_cores"]
        >= T["forward_speedup_vs_numba"],
        "gradient <= 3x forward (headline K)": bool(gh and gh["grad_over_forward"]
                                                    <= T["grad_over_forward"]),
        "first-call compile <= 10 s (forward)": S["compile_forward_s"] <= T["compile_s"],
        "first-call compile <= 10 s (gradient)": bool(S["compile_grad_s"] is not None
                                                      and S["compile_grad_s"] <= T["compile_s"]),
        "float32 at least as fast as float64": min(S["f32_speed_ratio"].values())
        >= T["float32_speed_ratio"],
        "float32 within 1 % of float64": S["f32_rel_diff"] <= T["float32_rel_diff"],
        "jaxsus == numba to ~1e-9": S["jax_vs_numba_rel_diff"] <= T["jax_vs_numba_rel_diff"],
        "no recompilation on later calls": not recompiled,
    }
    if len(device_counts) > 1:
        ss = S["sharded_vs_unsharded"]
        S["targets"]["sharded == unsharded (bit-identical or <= 1e-14, a few ulp)"] = bool(
            ss["in_process"] and (ss["in_process"]["bit_identical"]
                                  or ss["in_process"]["max_rel_diff"] <= 1e-14))
    return S


def plot_scaling(R, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for n, sc in sorted(R["scaling"].items(), key=lambda kv: int(kv[0])):
        pts = sc["points"]
        ax.plot([p["batch"] for p in pts], [p["throughput"] / 1e6 for p in pts], "o-",
                label=f"jaxsus, {n} device{'s' if int(n) > 1 else ''} (float64)")
    nsc = R["numba"].get("scaling")
    if nsc:
        pts = nsc["points"]
        ax.plot([p["batch"] for p in pts], [p["throughput"] / 1e6 for p in pts], "s--",
                color="gray", label=f"numba prange, {R['numba']['threads']} threads")
    ax.set_xscale("log", base=2)
    bs = [p["batch"] for sc in R["scaling"].values() for p in sc["points"]]
    ax.set_xticks(sorted(set(bs)))
    ax.set_xticklabels([str(b) for b in sorted(set(bs))])
    ax.set_xlabel("batch size (roads)")
    ax.set_ylabel("throughput (M road-steps / s)")
    steps = next(iter(R["scaling"].values()))["n_steps"]
    m = R["machine"]
    ax.set_title(f"jaxsus forward, VIC on {SOIL}, roads of {steps} steps at 1 ms\n"
                 f"{m['cpu']}, {m['cores']} cores, {R['date'][:10]}; effective cores (probe) "
                 f"{R['core_probe_start']['effective_cores']:.1f} / "
                 f"{R['core_probe_end']['effective_cores']:.1f}", fontsize=9)
    ax.set_ylim(bottom=0)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# -----------------------------------------------------------------------------
def _fmt_rate(x):
    return "-" if x is None else f"{x / 1e6:7.3f} M"


def report(R):
    S, cfg, m, v = R["summary"], R["config"], R["machine"], R["versions"]
    L = []
    p = L.append
    p(f"jaxsus benchmark (issue 4), {R['mode']} mode, {R['date']}")
    p(f"machine: {m['cpu']}, {m['cores']} cores, {m['mem_gb']:.0f} GB; load average at start "
      f"{', '.join(f'{x:.2f}' for x in m['loadavg_at_start'])}, at end "
      f"{', '.join(f'{x:.2f}' for x in m['loadavg_at_end'])}")
    p(f"effective parallel cores (CPU-bound probe): start "
      f"{R['core_probe_start']['effective_cores']:.2f}, end "
      f"{R['core_probe_end']['effective_cores']:.2f} of {m['cores']}")
    if R.get("other_processes_cores"):
        worst = max(R["other_processes_cores"], key=lambda x: x[1])
        mean = sum(x[1] for x in R["other_processes_cores"]) / len(R["other_processes_cores"])
        p(f"other processes' CPU use during the workers: mean {mean:.2f} cores, "
          f"worst {worst[1]:.2f} ({worst[0]})" + ("  -> NOISY RUN" if worst[1] > 0.25 else ""))
    src = R["source"]
    p(f"jaxsus sources: fingerprint {src['fingerprint_start']} (git {src.get('commit')}"
      f"{', uncommitted changes' if src.get('jaxsus_uncommitted_changes') else ''})"
      + ("; WARNING: CHANGED DURING THE RUN -> " + src["fingerprint_end"]
         if src["changed_during_run"] else ""))
    p(f"versions: jax {v['jax']}, jaxlib {v['jaxlib']}, numba {v['numba']}, numpy {v['numpy']}, "
      f"equinox {v['equinox']}, python {m['python']}")
    size = cfg["n_roads"] * cfg["n_steps"]
    p(f"setup: VIC() on {SOIL}, ISO {ROAD_CLASS} at {SPEED:g} m/s, seed {SEED}, dt 1 ms, "
      f"{cfg['n_roads']} roads x {cfg['n_steps']} steps = {size / 1e6:.2f} M road-steps")
    p("")
    nb = R["numba"]["batch"]["throughput"]
    thr_n = R["numba"]["threads"]
    p("Forward throughput                         best s   road-steps/s   vs numba*   cores busy")

    def busy(summary):
        steady = summary["calls"][1:] if "first_s" in summary else summary["calls"]
        best = min(steady or summary["calls"], key=lambda c: c["s"])
        return best.get("cores_busy")

    rows = []
    for n, f in sorted(R["forward"].items(), key=lambda kv: int(kv[0])):
        ref = f["numba_interleaved"]
        rows.append((f"jaxsus.simulate float64, {n} device(s)", f["float64"]["best_s"],
                     f["float64"]["throughput"], ref["throughput"], busy(f["float64"])))
        rows.append((f"  numba_batch {ref['threads']} thr, interleaved", ref["best_s"],
                     ref["throughput"], ref["throughput"], busy(ref)))
        rows.append((f"jaxsus.simulate float32, {n} device(s)", f["float32"]["best_s"],
                     f["float32"]["throughput"], ref["throughput"], busy(f["float32"])))
    rows.append((f"numba_batch prange, {thr_n} thr (own process)",
                 R["numba"]["batch"]["best_s"], nb, nb, busy(R["numba"]["batch"])))
    rows.append(("numba_batch, 1 thread (own process)", R["numba_1thread"]["batch"]["best_s"],
                 R["numba_1thread"]["batch"]["throughput"], nb, busy(R["numba_1thread"]["batch"])))
    nbj = R["numba"].get("batch_jaxsus_algo")
    if nbj:
        rows.append((f"numba, jaxsus's contact algo, {thr_n} thr", nbj["best_s"],
                     nbj["throughput"], nb, None))
    for key, name in (("numpy_loop", "numpy_loop"), ("solve_ivp_road", "solve_ivp_road")):
        q = R["numba"].get(key)
        if q:
            rows.append((f"{name} (1 road x {q['steps']}; extrap.)", size / q["throughput"],
                         q["throughput"], nb, None))
    for name, t, thr, ref, b in rows:
        p(f"  {name:40s} {t:8.3f}   {_fmt_rate(thr):>12s}   {thr / ref:8.3f} x"
          + (f"   {b:5.2f}" if b is not None else ""))
    p("  * jaxsus rows: against the numba_batch calls interleaved with them in the same process"
      " (same machine conditions);")
    p(f"    other rows: against numba_batch {thr_n} thr in its own process. numpy_loop / solve_ivp"
      " 'best s' = extrapolated to the whole batch.")
    p(f"  speed-up vs numba ({thr_n} thr), float64: {max(int(n) for n in R['forward'])} devices "
      f"{S['speedup_vs_numba_all_cores']:.2f} x (float32 {S['speedup_f32_vs_numba_all_cores']:.2f}"
      f" x); 1 device {S['speedup_1dev_vs_numba_all_threads']:.2f} x; 1 device vs numba 1 thread "
      f"{S['speedup_1dev_vs_numba_1thread']:.2f} x")
    p("")
    p("Compile / first call (fresh process)        first s   steady s   first - steady"
      "   XLA compile s")

    def xla(q):
        return q["calls"][0]["compile_phase_s"].get("backend_compile_duration", 0.0)

    for n, f in sorted(R["forward"].items(), key=lambda kv: int(kv[0])):
        for d in ("float64", "float32"):
            q = f[d]
            p(f"  simulate {d}, {n} device(s) {'':15s} {q['first_s']:8.2f}   {q['best_s']:8.2f}"
              f"   {q['compile_s']:8.2f}         {xla(q):8.2f}")
    for g in R["grad"]:
        if "skipped" in g:
            continue
        q = g["grad"]
        p(f"  value_and_grad remat={str(g['K']):5s}, {g['n_dev']} device(s) {'':4s}"
          f" {q['first_s']:8.2f}   {q['best_s']:8.2f}   {q['compile_s']:8.2f}"
          f"         {xla(q):8.2f}")
    p("  (first - steady includes first-touch memory; XLA compile s = backend compile only;"
      " the float32 row follows float64 in the same process)")
    p(f"  numba_batch compile (first call, tiny input): {R['numba']['compile_s']:.2f} s; "
      f"first full call {R['numba']['batch']['first_s']:.2f} s")
    p(f"  recompilation on later calls: {', '.join(S['recompiled_on_later_calls']) or 'none'}")
    p("")
    g0 = R["grad"][0] if R["grad"] else None
    if g0:
        gs = g0.get("shape") or [cfg["grad_n_roads"], cfg["grad_n_steps"]]
        p(f"Reverse-mode gradient (value_and_grad of mean rms_body_acc w.r.t. "
          f"{len(VIC_PARAMS)} VIC parameters), {gs[0]} x {gs[1]}")
        p("  remat_segment  devices  forward s   grad s   grad/fwd   grad road-steps/s"
          "   peak RSS MB (fwd only)")
        for g in R["grad"]:
            if "skipped" in g:
                p(f"  {str(g['K']):13s}  {g['n_dev']:7d}  skipped: {g['skipped']}")
                continue
            p(f"  {str(g['K']):13s}  {g['n_dev']:7d}  {g['forward']['best_s']:9.3f}  "
              f"{g['grad']['best_s']:7.3f}   {g['grad_over_forward']:8.2f}   "
              f"{_fmt_rate(g['grad']['throughput']):>14s}    {g['rss_peak_mb']:8.0f} "
              f"({g['rss_after_forward_mb']:.0f})")
        p("")
    if "grad_agreement_max_rel_diff" in S:
        p(f"  the gradients of all rows agree to {S['grad_agreement_max_rel_diff']:.1e} (max rel."
          " diff over the 8 components)")
        p("")
    p("Agreement (max relative difference over the six metrics and all roads)")
    for k, a in R["agreement"].items():
        extra = f", bit-identical {a['bit_identical']}" if "bit_identical" in a else ""
        p(f"  {k:40s} {a['max_rel_diff']:.2e}{extra}")
    for n, f in R["forward"].items():
        name = f"float32 vs float64, {n} device(s)"
        p(f"  {name:40s} {f['f32_vs_f64']['max_rel_diff']:.2e}")
        if "sharded_vs_unsharded" in f:
            s = f["sharded_vs_unsharded"]
            p(f"  {'sharded vs devices=None, same process':40s} {s['max_rel_diff']:.2e}, "
              f"bit-identical {s['bit_identical']}")
    for key in ("numpy_loop", "solve_ivp_road"):
        q = R["numba"].get(key)
        if q:
            p(f"  {key + ' vs numba (1 road x ' + str(q['steps']) + ')':40s} "
              f"{q['rel_diff_vs_numba']:.2e}")
    p("")
    p("Scaling (M road-steps/s; float64)")
    batches = cfg["scaling_batches"]
    p("  batch       " + "".join(f"{b:>9d}" for b in batches))
    for n, sc in sorted(R["scaling"].items(), key=lambda kv: int(kv[0])):
        p(f"  {n} device(s) " + "".join(f"{q['throughput'] / 1e6:9.3f}" for q in sc["points"]))
    nsc = R["numba"].get("scaling")
    if nsc:
        p(f"  numba {R['numba']['threads']} thr  "
          + "".join(f"{q['throughput'] / 1e6:9.3f}" for q in nsc["points"]))
    if "scaleout_speedup" in S:
        p(f"  {max(int(n) for n in R['forward'])} devices vs 1 on the main batch: "
          f"{S['scaleout_speedup']:.2f} x")
    p("")
    p("Targets of issue 4 (measured, not asserted)")
    for k, ok in S["targets"].items():
        p(f"  [{'MET' if ok else 'NOT MET':7s}] {k}")
    p("")
    seen = []
    for w in R.get("worker_stderr", []):
        for line in w["lines"]:
            key = re.sub(r"^\S+ \S+\s+\d+ ", "", line)[:160]
            key = re.sub(r"f\d+\[[\d,]+\]", "f..[..]", key)
            if key not in [k for k, _ in seen]:
                seen.append((key, w["worker"]))
    if seen:
        p("Other messages from the workers (stderr, deduplicated)")
        for key, worker in seen:
            p(f"  {worker}: {key}")
        p("")
    p(f"wall time {R['bench_wall_s']:.0f} s; JSON and plot: {R['out_files']}")
    return "\n".join(L)


def markdown(R):
    """The figures as Markdown tables (written to bench.md; pasted into the README section)."""
    S, cfg = R["summary"], R["config"]
    fw = R["forward"]
    ns = sorted(fw, key=int)
    one, top = ns[0], ns[-1]
    M = 1e6

    def ok(flag):
        return "met" if flag else "**not met**"

    T = S["targets"]
    L = []
    p = L.append
    p(f"Roads: {cfg['n_roads']} x {cfg['n_steps']} steps at 1 ms "
      f"({cfg['n_roads'] * cfg['n_steps'] / M:.2f} M road-steps), ISO {ROAD_CLASS} at "
      f"{SPEED:g} m/s, seed {SEED}; `VIC()` on `{SOIL}`; exact contact, 1 RK4 step per period.")
    p("")
    p("| figure | jaxsus | peer (same run) | ratio | target | |")
    p("|---|---|---|---|---|---|")
    for n in ns[::-1]:
        f = fw[n]
        ref = f["numba_interleaved"]
        p(f"| forward float64, {n} device{'s' if int(n) > 1 else ''} (M road-steps/s) | "
          f"{f['float64']['throughput'] / M:.2f} | numba prange {ref['threads']} thr: "
          f"{ref['throughput'] / M:.2f} | {f['float64']['throughput'] / ref['throughput']:.2f} x | "
          + (f">= 3 x | {ok(T['forward >= 3x numba (float64, all cores)'])} |" if n == top
             else "| |"))
    p(f"| forward float64, {one} device vs numba 1 thread | "
      f"{fw[one]['float64']['throughput'] / M:.2f} | "
      f"{R['numba_1thread']['batch']['throughput'] / M:.2f} | "
      f"{S['speedup_1dev_vs_numba_1thread']:.2f} x | | |")
    if S.get("numba_jaxsus_algo"):
        p(f"| forward float64, {top} devices vs numba with jaxsus's contact algorithm | "
          f"{fw[top]['float64']['throughput'] / M:.2f} | numba prange {S['numba_threads']} thr: "
          f"{S['numba_jaxsus_algo'] / M:.2f} | {S['speedup_vs_numba_jaxsus_algo']:.2f} x | | |")
    for key in ("numpy_loop", "solve_ivp_road"):
        q = R["numba"].get(key)
        if q:
            p(f"| forward vs `{key}` (1 road x {q['steps']}, extrapolated) | "
              f"{fw[top]['float64']['throughput'] / M:.2f} | {q['throughput'] / M:.4f} | "
              f"{fw[top]['float64']['throughput'] / q['throughput']:.0f} x | | |")
    for n in ns[::-1]:
        f = fw[n]
        p(f"| forward float32, {n} device{'s' if int(n) > 1 else ''} (M road-steps/s) | "
          f"{f['float32']['throughput'] / M:.2f} | float64: {f['float64']['throughput'] / M:.2f} | "
          f"{S['f32_speed_ratio'][n]:.2f} x | >= 1 x | "
          f"{ok(S['f32_speed_ratio'][n] >= 1)} |")
    p(f"| float32 vs float64, max rel. metric difference | {S['f32_rel_diff']:.1e} | | | <= 1e-2 |"
      f" {ok(T['float32 within 1 % of float64'])} |")
    p(f"| jaxsus vs numba, max rel. metric difference (float64) | "
      f"{S['jax_vs_numba_rel_diff']:.1e} | | | ~1e-9 | {ok(T['jaxsus == numba to ~1e-9'])} |")
    gh = S["grad_headline"]
    for g in R["grad"]:
        if "skipped" in g or g["K"] != cfg["grad_headline_K"]:
            continue
        p(f"| gradient / forward time, `remat_segment={g['K']}`, {g['n_dev']} device"
          f"{'s' if g['n_dev'] > 1 else ''} | {g['grad']['best_s']:.2f} s | forward "
          f"{g['forward']['best_s']:.2f} s | {g['grad_over_forward']:.2f} x | <= 3 x | "
          f"{ok(g['grad_over_forward'] <= 3)} |")
    p(f"| first call - steady call, `simulate` ({one} device, fresh process) | "
      f"{S['compile_forward_s']:.1f} s | | | <= 10 s | "
      f"{ok(T['first-call compile <= 10 s (forward)'])} |")
    if gh:
        p(f"| first call - steady call, gradient (`remat_segment={gh['K']}`) | "
          f"{gh['compile_s']:.1f} s | | | <= 10 s | "
          f"{ok(T['first-call compile <= 10 s (gradient)'])} |")
    p(f"| numba compile (first call) | | {R['numba']['compile_s']:.1f} s | | | |")
    if "scaleout_speedup" in S:
        ss = S["sharded_vs_unsharded"]["in_process"]
        p(f"| scale-out: {top} devices / {one} device, main batch | {S['scaleout_speedup']:.2f} x"
          f" | | | | |")
        p(f"| sharded vs unsharded, max rel. metric difference | {ss['max_rel_diff']:.1e} "
          f"({'bit-identical' if ss['bit_identical'] else 'not bit-identical'}) | | | ~1e-15 | "
          f"{ok(T['sharded == unsharded (bit-identical or <= 1e-14, a few ulp)'])} |")
    p(f"| recompilation on 2nd and later calls | "
      f"{', '.join(S['recompiled_on_later_calls']) or 'none'} | | | none | "
      f"{ok(T['no recompilation on later calls'])} |")
    p("")
    gs = [g for g in R["grad"]]
    if gs:
        g0 = next((g for g in gs if "shape" in g), None)
        shape = g0["shape"] if g0 else [cfg["grad_n_roads"], cfg["grad_n_steps"]]
        p(f"Gradient: `jax.value_and_grad` of the mean `rms_body_acc` over {shape[0]} roads x "
          f"{shape[1]} steps w.r.t. {', '.join(VIC_PARAMS)}; each row a fresh process "
          "(peak RSS = `ru_maxrss`, whole process).")
        p("")
        p("| `remat_segment` | devices | forward s | gradient s | gradient / forward | "
          "first call - steady s | XLA compile s | peak RSS, forward only (MB) | "
          "peak RSS with gradient (MB) |")
        p("|---|---|---|---|---|---|---|---|---|")
        for g in gs:
            if "skipped" in g:
                p(f"| {g['K']} | {g['n_dev']} | skipped: {g['skipped']} | | | | | | |")
                continue
            xla = g["grad"]["calls"][0]["compile_phase_s"].get("backend_compile_duration", 0.0)
            p(f"| {g['K']} | {g['n_dev']} | {g['forward']['best_s']:.2f} | "
              f"{g['grad']['best_s']:.2f} | {g['grad_over_forward']:.2f} x | "
              f"{g['grad']['compile_s']:.1f} | {xla:.1f} | "
              f"{g['rss_after_forward_mb']:.0f} | {g['rss_peak_mb']:.0f} |")
        if "grad_agreement_max_rel_diff" in S:
            p("")
            p(f"The gradient is the same in every row to {S['grad_agreement_max_rel_diff']:.0e} "
              "(max. relative difference over the eight components).")
        p("")
    batches = cfg["scaling_batches"]
    steps = next(iter(R["scaling"].values()))["n_steps"]
    p(f"Scaling (float64, roads of {steps} steps; M road-steps/s, best of "
      f"{cfg['scaling_repeats']}):")
    p("")
    p("| batch | " + " | ".join(str(b) for b in batches) + " |")
    p("|---|" + "---|" * len(batches))
    for n, sc in sorted(R["scaling"].items(), key=lambda kv: int(kv[0])):
        p(f"| jaxsus, {n} device{'s' if int(n) > 1 else ''} | "
          + " | ".join(f"{q['throughput'] / M:.2f}" for q in sc["points"]) + " |")
    nsc = R["numba"].get("scaling")
    if nsc:
        p(f"| numba, {R['numba']['threads']} threads | "
          + " | ".join(f"{q['throughput'] / M:.2f}" for q in nsc["points"]) + " |")
    return "\n".join(L)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small batch, short roads (< 2 min)")
    ap.add_argument("--json", action="store_true", help="print the JSON instead of the table")
    ap.add_argument("--out", default=os.path.join(HERE, "out"), help="output directory")
    ap.add_argument("--devices", default="1,2",
                    help="device counts to measure, comma-separated (default 1,2)")
    ap.add_argument("--from-json", metavar="BENCH_JSON",
                    help="measure nothing: re-render the report from a saved bench.json")
    ap.add_argument("--worker", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        _worker_main(*args.worker)
        return 0
    counts = sorted({int(x) for x in args.devices.split(",") if x.strip()})
    if not counts or counts[0] < 1:
        ap.error("--devices needs positive integers")
    if args.from_json:
        with open(args.from_json) as fh:
            R = json.load(fh)
        counts = sorted(int(n) for n in R["forward"])
        R["summary"] = summarize(R, counts)
        os.makedirs(args.out, exist_ok=True)
        R["plot"] = plot_scaling(R, os.path.join(args.out, "scaling.png"))
    else:
        R = run_benchmark(args.quick, counts, args.out)
    R["out_files"] = [os.path.join(args.out, f) for f in ("bench.json", "bench.txt", "bench.md")]
    R["out_files"].append(R["plot"])
    with open(os.path.join(args.out, "bench.json"), "w") as fh:
        json.dump(R, fh, indent=1, default=float)
    text = report(R)
    with open(os.path.join(args.out, "bench.txt"), "w") as fh:
        fh.write(text + "\n")
    with open(os.path.join(args.out, "bench.md"), "w") as fh:
        fh.write(markdown(R) + "\n")
    if args.json:
        print(json.dumps(R, indent=1, default=float))
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
