"""The measurements, each run in a fresh subprocess by `harness.Runner`:

    python benchmarks/workers.py KIND ARGS_JSON RESULT_JSON

JAX and jaxsus are imported inside the JAX workers only, after the parent has
set XLA_FLAGS (the device count) in this process's environment; the numba
worker never loads JAX.
"""

from __future__ import annotations

import json
import sys

from config import DT, VIC_PARAMS
from harness import Compiles, bit_identical, log, max_rel, maxrss_mb, time_calls, timed


def _jax_setup(n_dev):
    """JAX, jaxsus, the benchmark's model, the `devices=` argument for n_dev, and a compile
    counter (registered before anything is compiled)."""
    import jax

    import jaxsus

    # float64 and jaxsus's XLA option, as the CLI (importing jaxsus no longer turns float64
    # on: without this the "float64" runs were float32); the device count is the parent's
    jaxsus.configure(host_devices=None)
    local = jax.local_devices()
    if n_dev > len(local):
        raise SystemExit(f"asked for {n_dev} devices, have {len(local)}")
    devices = "auto" if n_dev == len(local) else (None if n_dev == 1 else local[:n_dev])
    model = jaxsus.Model(terrain=jaxsus.get_soil(jaxsus.DEFAULT_SOIL), controller=jaxsus.VIC(),
                         dt=DT)
    import os

    info = {"n_devices": n_dev, "local_devices": len(local), "platform": local[0].platform,
            "device_kind": local[0].device_kind, "jax": jax.__version__,
            "xla_flags": os.environ.get("XLA_FLAGS", "")}  # jaxsus adds an option on import
    return jax, jaxsus, model, devices, info, Compiles()


def _jax_calls(fn, n_calls, label, comp, size, between=None):
    """`time_calls` of a JAX function: each call waits for its result (async dispatch)."""
    import jax

    return time_calls(lambda: jax.block_until_ready(fn()), n_calls, label, size, comp, between)


def _load_roads(path):
    """The saved roads as float64 (the workers' "float64" runs take them as they are)."""
    import numpy as np

    return np.ascontiguousarray(np.load(path), dtype=np.float64)


def _metrics_dict(res):
    import numpy as np

    return {k: np.asarray(getattr(res.metrics, k)) for k in res.metrics.names}


class _PeersInterleaved:
    """The compiled peers timed in the jaxsus process, one call of each between jaxsus calls
    (same machine conditions): `peers.numba_batch` (the straightforward loop), and the two
    issue-13 peers, `peers_soa.soa_batch` (SoA numba) and `peer_simd.simd_batch` (SIMD C),
    always in that order. The new peers' metrics are compared with numba_batch's."""

    def __init__(self, roads_np, label):
        import numba
        import peer_simd
        import peers
        import peers_soa

        self.peers, self.roads, self.label = peers, roads_np, label
        self.threads = numba.get_num_threads()
        self.calls = []
        self.ready = False
        self.fns = {"soa_numba": peers_soa.soa_batch}
        self.extra = {"soa_numba": {"threads": self.threads, "calls": []},
                      "simd_c": {"threads": self.threads, "calls": []}}
        if peer_simd.available():
            self.fns["simd_c"] = lambda r, dt: peer_simd.simd_batch(r, dt, threads=self.threads)
        else:
            self.extra["simd_c"] = {"skipped": peer_simd.why_unavailable()}
        self._soa, self._simd = peers_soa, peer_simd

    def _warm_up(self):
        """Compile (timed here: these peers have no worker of their own) and warm up."""
        tiny = self.roads[:2, :10]
        self.peers.numba_batch(tiny, DT)
        self.peers.numba_batch(self.roads, DT)
        for name, fn in self.fns.items():
            _, t, _ = timed(lambda fn=fn: fn(tiny, DT))
            fn(self.roads, DT)
            self.extra[name]["first_call_tiny_s"] = t
        e = self.extra["soa_numba"]
        e["compile_s"] = self._soa.compile_s()
        e["vector_math"] = self._soa.vector_math()
        log(f"  SoA numba compile {e['compile_s']:.2f} s; vector math {e['vector_math']}")
        if "simd_c" in self.fns:
            e = self.extra["simd_c"]
            e["build"] = self._simd.build_info()
            log(f"  SIMD C build {e['build']['build_s']:.2f} s (cached {e['build']['cached']}); "
                f"vector math {e['build']['vector_math']}")
        else:
            log(f"  SIMD C peer {self.extra['simd_c']['skipped']}")
        self.ready = True

    def __call__(self):
        if not self.ready:
            self._warm_up()
        ref, t, busy = timed(lambda: self.peers.numba_batch(self.roads, DT))
        self.calls.append({"s": t, "cores_busy": busy})
        log(f"  {self.label} (interleaved) numba_batch {self.threads} thr: {t:.3f} s "
            f"({self.roads.size / t:.3g} road-steps/s), {busy:.2f} cores busy")
        for name, fn in self.fns.items():
            res, t, busy = timed(lambda fn=fn: fn(self.roads, DT))
            e = self.extra[name]
            e["calls"].append({"s": t, "cores_busy": busy})
            e["rel_diff_vs_numba"], e["per_metric_vs_numba"] = max_rel(
                res, ref, self.peers.METRIC_NAMES)
            log(f"  {self.label} (interleaved) {name} {self.threads} thr: {t:.3f} s "
                f"({self.roads.size / t:.3g} road-steps/s), {busy:.2f} cores busy, max rel diff "
                f"vs numba_batch {e['rel_diff_vs_numba']:.1e}")

    def summary(self):
        best = min(c["s"] for c in self.calls)
        return {"threads": self.threads, "calls": self.calls, "best_s": best,
                "throughput": self.roads.size / best}

    def summary_new_peers(self):
        out = {}
        for name, e in self.extra.items():
            if "skipped" not in e:
                best = min(c["s"] for c in e["calls"])
                e = {**e, "best_s": best, "throughput": self.roads.size / best}
            out[name] = e
        return out


def worker_forward(a):
    import numpy as np

    jax, jaxsus, model, devices, info, comp = _jax_setup(a["n_dev"])
    import jax.numpy as jnp

    names = jaxsus.METRIC_NAMES
    roads_np = _load_roads(a["roads"])
    roads = jnp.asarray(roads_np)
    size = roads.size
    out = {"info": info, "shape": list(roads.shape), "rss_before_mb": maxrss_mb()}
    saved = {}
    nb = (_PeersInterleaved(roads_np, f"forward float64 {a['n_dev']} dev")
          if a.get("interleave_numba") else None)
    # "float64_core": the six metrics the compiled peers compute (metrics=CORE_METRICS),
    # like-for-like with them; the full run adds the actuator and ISO 2631 comfort metrics.
    runs = (("float64", "float64", None), ("float32", "float32", None),
            ("float64_core", "float64", jaxsus.CORE_METRICS))
    for key, dtype, sel in runs:
        # placed on the devices once, before timing, as the 1-device runs' roads are (and
        # as the peers' arrays lie in memory); see "float64_unplaced" for the copy per call
        r = jax.block_until_ready(jaxsus.shard_roads(roads.astype(dtype), devices))
        label = f"forward {key} {a['n_dev']} dev"
        # the compiled peers interleaved with the float64 calls only (the same peers for
        # both float64 runs: their best is over all these calls)
        res, out[key] = _jax_calls(
            lambda r=r, sel=sel: jaxsus.simulate(model, r, metrics=sel, devices=devices),
            1 + a["repeats"], label, comp, size, between=nb if dtype == "float64" else None)
        if sel is None:
            saved[dtype] = _metrics_dict(res)
        else:
            core = _metrics_dict(res)
            out["core_vs_full"] = {"bit_identical": bit_identical(core, saved["float64"], sel),
                                   "max_rel_diff": max_rel(core, saved["float64"], sel)[0]}
            log(f"  core metrics vs the full run: bit-identical "
                f"{out['core_vs_full']['bit_identical']}")
    if nb is not None:
        out["numba_interleaved"] = nb.summary()
        out["peers_interleaved"] = nb.summary_new_peers()
    if a["n_dev"] > 1:
        # roads on one device, so every sharded call first copies them onto the devices
        _, out["float64_unplaced"] = _jax_calls(
            lambda: jaxsus.simulate(model, roads, devices=devices), 1 + a["repeats"],
            f"forward float64, roads on device 0 (copied every call) {a['n_dev']} dev", comp,
            size)
        # the same process, unsharded (one device): must not change results
        res, out["float64_unsharded"] = _jax_calls(
            lambda: jaxsus.simulate(model, roads, devices=None), 1 + a["repeats"],
            "forward float64 unsharded (devices=None)", comp, size)
        un = _metrics_dict(res)
        su = out["sharded_vs_unsharded"] = {
            "bit_identical": bit_identical(saved["float64"], un, names),
            "max_rel_diff": max_rel(saved["float64"], un, names)[0]}
        log(f"  sharded vs unsharded: bit-identical {su['bit_identical']}"
            f", max rel diff {su['max_rel_diff']:.2e}")
    out["f32_vs_f64"] = dict(zip(("max_rel_diff", "per_metric"),
                                 max_rel(saved["float32"], saved["float64"], names), strict=True))
    out["rss_peak_mb"] = maxrss_mb()
    np.savez(a["metrics_out"], **{f"{d}__{k}": v for d, m in saved.items() for k, v in m.items()})
    return out


def worker_grad(a):

    jax, jaxsus, model, devices, info, comp = _jax_setup(a["n_dev"])
    import equinox as eqx
    import jax.numpy as jnp

    roads = jaxsus.shard_roads(_load_roads(a["roads"])[:a["n_roads"], :a["n_steps"]], devices)
    size = roads.size
    K = a["K"]
    out = {"info": info, "K": K, "shape": list(roads.shape), "rss_before_mb": maxrss_mb()}

    p0 = tuple(getattr(model.controller, n) for n in VIC_PARAMS)

    def loss(p, sel):
        m = eqx.tree_at(lambda m: tuple(getattr(m.controller, n) for n in VIC_PARAMS), model,
                        tuple(p))
        res = jaxsus.simulate(m, roads, metrics=sel, remat_segment=K, devices=devices)
        return jnp.mean(res.metrics.rms_body_acc)

    # The forward and the gradient with all metrics (the default), and with the six of the
    # compiled peers (metrics=CORE_METRICS, `a["core"]`): each ratio within one selection.
    for suffix, sel in (("", None), ("_core", jaxsus.CORE_METRICS)):
        if suffix and not a.get("core"):
            continue
        _, fwd = _jax_calls(lambda sel=sel: jaxsus.simulate(model, roads, metrics=sel,
                                                            devices=devices),
                            1 + a["repeats"], f"forward{suffix} (for the ratio) {a['n_dev']} dev",
                            comp, size)
        out["forward" + suffix] = fwd
        if not suffix:
            out["rss_after_forward_mb"] = maxrss_mb()
        # as a user would write it (README); not wrapped in jit
        vg = jax.value_and_grad(lambda p, sel=sel: loss(p, sel))
        (val, grads), g = _jax_calls(lambda vg=vg: vg(p0), 1 + a["repeats"],
                                     f"value_and_grad{suffix} remat_segment={K} "
                                     f"{a['n_dev']} dev", comp, size)
        out["grad" + suffix] = g
        out["grad_over_forward" + suffix] = g["best_s"] / fwd["best_s"]
        out["value" + suffix] = float(val)
        out["grads" + suffix] = {n: float(x) for n, x in zip(VIC_PARAMS, grads, strict=True)}
        log(f"  grad/forward{suffix} = {out['grad_over_forward' + suffix]:.2f}")
    out["rss_peak_mb"] = maxrss_mb()
    log(f"  peak RSS {out['rss_peak_mb']:.0f} MB (after forward {out['rss_after_forward_mb']:.0f} "
        "MB)")
    return out


def worker_scaling(a):

    _, jaxsus, model, devices, info, comp = _jax_setup(a["n_dev"])
    import jax.numpy as jnp

    all_roads = _load_roads(a["roads"])
    out = {"info": info, "n_steps": int(all_roads.shape[1]), "points": []}
    for b in a["batches"]:
        r = jnp.asarray(all_roads[:b])
        if b % a["n_dev"] == 0:  # placed once, like the forward's roads
            r = jaxsus.shard_roads(r, devices)
        _, s = _jax_calls(lambda r=r: jaxsus.simulate(model, r, devices=devices),
                          1 + a["repeats"], f"scaling {a['n_dev']} dev batch {b}", comp, r.size)
        out["points"].append({"batch": b, **s})
    return out


def worker_numba(a):
    import numba
    import numpy as np
    import peers

    names = peers.METRIC_NAMES  # the peers' own outputs: no JAX in this process
    roads = np.ascontiguousarray(np.load(a["roads"]))
    size = roads.size
    threads = numba.get_num_threads()
    n_calls = 1 + a["repeats"]
    out = {"numba": numba.__version__, "threads": threads}

    _, out["compile_s"], _ = timed(lambda: peers.numba_batch(roads[:2, :10], DT))
    log(f"  numba compile (first call, 2 roads x 10 steps): {out['compile_s']:.2f} s "
        f"({threads} threads)")
    res, batch = time_calls(lambda: peers.numba_batch(roads, DT), n_calls,
                            f"numba_batch {threads} thr", size)
    out["batch"] = {**batch, "shape": list(roads.shape)}
    np.savez(a["metrics_out"], **res)

    if a.get("jaxsus_algo"):
        # The same loop with jaxsus's own contact algorithm (Taylor predictor + one
        # Halley step) instead of the straightforward Newton: separates what the
        # algorithm buys from what the JAX implementation buys.
        peers.numba_batch(roads[:2, :10], DT, contact_algo="jaxsus")  # compiles this variant
        res_j, s = time_calls(lambda: peers.numba_batch(roads, DT, contact_algo="jaxsus"),
                              n_calls, f"numba_batch (jaxsus's contact algorithm) {threads} thr",
                              size)
        out["batch_jaxsus_algo"] = {"best_s": s["best_s"], "throughput": s["throughput"],
                                    "rel_diff_vs_newton": max_rel(res_j, res, names)[0]}

    def one_road(fn, road, n_calls, label):
        """Pure-Python peers on one short road (best of n_calls; no warm-up to discard)."""
        runs = [timed(lambda: fn(road, DT)) for _ in range(n_calls)]
        best = min(t for _, t, _ in runs)
        rel = max_rel(runs[-1][0], peers.numba_batch(road[None], DT), names)[0]
        log(f"  {label} 1 road x {road.size}: {best:.3f} s ({road.size / best:.3g} road-steps/s)")
        return {"steps": int(road.size), "best_s": best, "throughput": road.size / best,
                "rel_diff_vs_numba": rel}

    if a.get("per_road"):
        out["numpy_loop"] = one_road(peers.numpy_loop, roads[0, :a["numpy_steps"]], 2,
                                     "numpy_loop")
        out["solve_ivp_road"] = one_road(peers.solve_ivp_road, roads[0, :a["ivp_steps"]], 1,
                                         "solve_ivp_road (DOP853 per period)")

    if a.get("scaling_roads"):
        sr = np.ascontiguousarray(np.load(a["scaling_roads"]))
        out["scaling"] = {"n_steps": int(sr.shape[1]), "points": []}
        for b in a["batches"]:
            r = np.ascontiguousarray(sr[:b])
            _, s = time_calls(lambda r=r: peers.numba_batch(r, DT), 1 + a["repeats"],
                              f"scaling numba batch {b}", r.size)
            out["scaling"]["points"].append({"batch": b, "best_s": s["best_s"],
                                             "throughput": s["throughput"]})
    return out


def worker_tune_step(a):
    """The tuning step as `jaxsus tune` runs it (tune_step.py), at a["sizes"] roads."""
    import jaxsus

    jaxsus.configure(host_devices=None)  # float64 and jaxsus's XLA option, as the CLI
    import tune_step

    return tune_step.measure(a["sizes"], a["duration"], a["repeats"], a["variants"],
                             progress=lambda m: log("  " + m))


WORKERS = {"forward": worker_forward, "grad": worker_grad, "scaling": worker_scaling,
           "numba": worker_numba, "tune_step": worker_tune_step}


def main(kind, args_path, result_path):
    with open(args_path) as fh:
        a = json.load(fh)
    res = WORKERS[kind](a)
    res["wall_rss_peak_mb"] = maxrss_mb()
    with open(result_path, "w") as fh:
        json.dump(res, fh)
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
