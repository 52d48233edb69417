"""Measuring machinery: timing, compile counting, RSS, the subprocess runner, machine facts.

Imports no JAX at module level: the parent must not start JAX before the
children are given their device counts, and the numba worker runs without it.
"""

from __future__ import annotations

import json
import os
import platform
import re
import resource
import subprocess
import sys
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
WORKER_SCRIPT = os.path.join(HERE, "workers.py")
PEER_SOURCES = ("peers.py", "peers_soa.py", "peer_simd.py", "peer_simd.c")


def log(msg):
    print(f"[bench] {msg}", file=sys.stderr, flush=True)


def cpu_s():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def maxrss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


# -----------------------------------------------------------------------------
# Comparing metric dicts ({name: array over roads})
# -----------------------------------------------------------------------------
def max_rel(a, b, names, floor=1e-12):
    """Max over metrics and roads of |a - b| / max(|b|, floor); also per metric."""
    import numpy as np

    per = {}
    for name in names:
        x = np.asarray(a[name], dtype=np.float64)
        y = np.asarray(b[name], dtype=np.float64)
        per[name] = float(np.max(np.abs(x - y) / np.maximum(np.abs(y), floor)))
    return max(per.values()), per


def bit_identical(a, b, names):
    import numpy as np

    return all(np.array_equal(np.asarray(a[k]), np.asarray(b[k])) for k in names)


def write_json(R, out_dir):
    with open(os.path.join(out_dir, "bench.json"), "w") as fh:
        json.dump(R, fh, indent=1, default=float)


def load_npz(path):
    import numpy as np

    with np.load(path) as z:
        return {k: z[k] for k in z.files}


# -----------------------------------------------------------------------------
# Timing (inside a worker)
# -----------------------------------------------------------------------------
class Compiles:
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


def timed(fn):
    """One call: (fn(), wall s, cores busy = process CPU s / wall s)."""
    c0, t0 = cpu_s(), time.perf_counter()
    out = fn()
    t = time.perf_counter() - t0
    return out, t, (cpu_s() - c0) / t if t > 0 else None


def time_calls(fn, n_calls, label, size, comp=None, between=None):
    """Call fn() n_calls times; return (last output, summary). Call 0 is the warm-up.

    fn must block until its result is ready. With `comp` (a `Compiles`), each
    call also records the XLA compilations it caused. `between()`, if given,
    runs before every steady-state call (interleaved peer timing).
    """
    calls = []
    out = None
    for i in range(n_calls):
        if between is not None and i > 0:
            between()
        m = comp.mark() if comp else None
        out, t, busy = timed(fn)
        call = {"s": t, "cores_busy": busy}
        msg = f"  {label} call {i + 1}/{n_calls}: {t:.3f} s ({size / t:.3g} road-steps/s), " \
              f"{busy:.2f} cores busy"
        if comp:
            n_comp, phases = comp.since(m)
            call.update(xla_compiles=n_comp,
                        compile_phase_s={k.rsplit("/", 1)[-1]: v for k, v in phases.items()})
            msg += f", {n_comp} XLA compile(s)"
        calls.append(call)
        log(msg)
    best = min(c["s"] for c in calls[1:] or calls)
    summary = {"calls": calls, "first_s": calls[0]["s"], "best_s": best, "throughput": size / best}
    if comp:
        summary["compile_s"] = calls[0]["s"] - best
        summary["recompiled_on_later_calls"] = any(c["xla_compiles"] > 0 for c in calls[1:])
    return out, summary


# -----------------------------------------------------------------------------
# The subprocess runner (parent side)
# -----------------------------------------------------------------------------
def child_env(n_dev=None, numba_threads=None):
    env = dict(os.environ)
    if n_dev is not None:
        flags = re.sub(r"--xla_force_host_platform_device_count=\S+", "",
                       env.get("XLA_FLAGS", "")).strip()
        env["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n_dev}".strip()
    if numba_threads is not None:
        env["NUMBA_NUM_THREADS"] = str(numba_threads)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def machine_busy_s():
    """Busy CPU seconds of the whole machine so far (/proc/stat), or None."""
    try:
        with open("/proc/stat") as fh:
            f = [int(x) for x in fh.readline().split()[1:]]
        hz = os.sysconf("SC_CLK_TCK")
        busy = f[0] + f[1] + f[2] + f[5] + f[6] + (f[7] if len(f) > 7 else 0)  # steal counts
        return busy / hz
    except (OSError, ValueError, IndexError):
        return None


def children_cpu_s():
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


class Runner:
    """Runs each measurement in a fresh `workers.py` subprocess (clean compile times and RSS)."""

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
        busy0, ours0 = machine_busy_s(), children_cpu_s() + cpu_s()
        t0 = time.perf_counter()
        proc = subprocess.Popen(
            [sys.executable, WORKER_SCRIPT, kind, ap, rp],
            env=child_env(n_dev, numba_threads), stderr=subprocess.PIPE, stdout=subprocess.PIPE,
            text=True, cwd=ROOT)
        other = []

        def relay():  # progress lines go through; the rest is kept for the report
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
        busy1, ours1 = machine_busy_s(), children_cpu_s() + cpu_s()
        if busy0 is not None and busy1 is not None:
            # CPU used by other processes on this machine while the worker ran (noise)
            res["other_processes_cores"] = max(0.0, ((busy1 - busy0) - (ours1 - ours0)) / wall)
            self.noise.append((label, res["other_processes_cores"]))
            log(f"  (other processes used {res['other_processes_cores']:.2f} cores on average "
                f"during this worker)")
        return res


# -----------------------------------------------------------------------------
# Machine, versions, sources (recorded beside the timings)
# -----------------------------------------------------------------------------
def machine():
    model_name, cores = platform.processor() or "unknown", os.cpu_count()
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        out = ""  # no lscpu: platform.processor() it is
    for line in out.splitlines():
        if line.startswith("Model name:"):
            model_name = line.split(":", 1)[1].strip()
    try:
        with open("/proc/meminfo") as fh:
            mem = {ln.split(":")[0]: int(ln.split()[1]) for ln in fh if ":" in ln}
        mem_gb = mem.get("MemTotal", 0) / 2**20
        avail_gb = mem.get("MemAvailable", 0) / 2**20
    except (OSError, ValueError, IndexError):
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


def versions():
    import importlib.metadata as md

    out = {}
    for p in ("jax", "jaxlib", "numba", "numpy", "equinox", "scipy", "jaxsus"):
        try:
            out[p] = md.version(p)
        except md.PackageNotFoundError:
            out[p] = None
    return out


def source_fingerprint():
    """sha256 of jaxsus/**/*.py and the peers' sources: detects code changing during a run."""
    import hashlib

    h = hashlib.sha256()
    pkg = os.path.join(ROOT, "jaxsus")
    files = sorted(os.path.join(d, f) for d, _, fs in os.walk(pkg) for f in fs if f.endswith(".py"))
    for path in files + [os.path.join(HERE, f) for f in PEER_SOURCES]:
        with open(path, "rb") as fh:
            h.update(os.path.relpath(path, ROOT).encode() + b"\0" + fh.read())
    return h.hexdigest()[:16]


def git_state():
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                             text=True, check=False).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "jaxsus",
                                *(f"benchmarks/{f}" for f in PEER_SOURCES)],
                               cwd=ROOT, capture_output=True, text=True, check=False).stdout.strip()
        return {"commit": rev, "jaxsus_uncommitted_changes": bool(dirty)}
    except OSError:  # no git
        return {}
