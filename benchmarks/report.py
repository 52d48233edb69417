"""From the results dict R to the summary, the report and the scaling plot.

`sections(R)` builds the report once, as a list of `Section`s (a title, a
table of already formatted cells, notes); `render_text` and `render_markdown`
only lay that one list out, so bench.txt and bench.md carry the same figures.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from config import TARGETS, VIC_PARAMS

M = 1e6  # throughputs are shown in M road-steps/s
# the issue-13 peers (workers._PeersInterleaved): key in R, label in the report
NEW_PEERS = (("soa_numba", "SoA numba"), ("simd_c", "SIMD C"))
# Judged like-for-like: jaxsus computing the peers' six metrics (metrics=CORE_METRICS).
T13 = {"soa_numba": ("forward_speedup_vs_soa_numba", "forward >= 1.5x SoA numba (float64, "
                     "all cores, the peers' six metrics)"),
       "simd_c": ("forward_ratio_vs_simd_c", "forward >= 0.8x SIMD C (float64, all cores, "
                  "the peers' six metrics)")}
T13_F32 = "float32 >= 1.5x float64"
# issue 29: a gradient target that a faster forward cannot fail (it replaced "gradient <= 3x
# forward", which made a faster forward unwelcome)
T29_GRAD = ("gradient throughput >= 0.5x SoA numba forward throughput (all cores, the peers' "
            "six metrics, headline K, same run)")
T29_STEP = "tuning gradient step, 64 roads x 10 s <= 0.15 s (jaxsus tune's)"


def _t13_grad_run(g, top, headline_K):
    """Is gradient run g the one issue 13's gradient condition is judged on (all cores,
    the headline remat_segment, six metrics)? The other six-metric ratios are shown only
    (docs/performance.md, Update 10)."""
    return (str(g["n_dev"]) == str(top) and g["K"] == headline_K
            and "grad_over_forward_core" in g)


def _core(f):
    """The forward with the six core metrics (an older bench.json lacks it: the full run)."""
    return f.get("float64_core", f["float64"])


def _new_peers(R, n):
    """The issue-13 peers measured beside n devices: {key: summary}, {} in an older bench.json."""
    return R["forward"][n].get("peers_interleaved", {})


# =============================================================================
# Summary (stored in bench.json as R["summary"])
# =============================================================================
def summarize(R, device_counts):
    S = {}
    nb = R["numba"]["batch"]["throughput"]
    nb1 = R["numba_1thread"]["batch"]["throughput"]
    fw = R["forward"]
    one, top = str(device_counts[0]), str(max(device_counts))
    S["numba_threads"] = R["numba"]["threads"]
    S["forward_f64"] = {n: fw[n]["float64"]["throughput"] for n in fw}
    S["forward_f32"] = {n: fw[n]["float32"]["throughput"] for n in fw}
    S["forward_f64_core"] = {n: _core(fw[n])["throughput"] for n in fw}
    S["core_speedup"] = {n: S["forward_f64_core"][n] / S["forward_f64"][n] for n in fw}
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
    # issue 13: jaxsus (float64, all devices) against the strongest peers interleaved with it
    for key, _ in NEW_PEERS:
        q = _new_peers(R, top).get(key)
        ok = q is not None and "skipped" not in q
        S[key] = {"throughput": q["throughput"] if ok else None,
                  "ratio": _core(fw[top])["throughput"] / q["throughput"] if ok else None,
                  "ratio_all_metrics": (fw[top]["float64"]["throughput"] / q["throughput"]
                                        if ok else None),
                  "rel_diff_vs_numba": max((_new_peers(R, n)[key]["rel_diff_vs_numba"]
                                            for n in fw if "rel_diff_vs_numba"
                                            in _new_peers(R, n).get(key, {})), default=None),
                  "skipped": None if ok else (q or {}).get("skipped", "not measured")}
    S["jax_vs_numba_rel_diff"] = max(v["max_rel_diff"] for k, v in R["agreement"].items()
                                     if k.endswith("vs_numba"))
    S["compile_forward_s"] = fw[one]["float64"]["compile_s"]
    gr = [g for g in R["grad"] if "skipped" not in g]
    head = [g for g in gr if g["n_dev"] == 1 and g["K"] == R["config"]["grad_headline_K"]]
    head = head[0] if head else (gr[0] if gr else None)
    S["grad_headline"] = None if head is None else {
        "K": head["K"], "grad_over_forward": head["grad_over_forward"],
        "grad_over_forward_core": head.get("grad_over_forward_core"),
        "grad_throughput": head["grad"]["throughput"], "compile_s": head["grad"]["compile_s"],
        "rss_peak_mb": head["rss_peak_mb"]}
    S["compile_grad_s"] = None if head is None else head["grad"]["compile_s"]
    t13 = [g for g in gr if _t13_grad_run(g, top, R["config"]["grad_headline_K"])]
    S["grad_headline_all_cores_core"] = t13[0]["grad_over_forward_core"] if t13 else None
    # issue 29: that gradient's throughput against the SoA numba peer's forward, same run
    soa = S["soa_numba"]["throughput"]
    S["grad_all_cores_core_throughput"] = t13[0]["grad_core"]["throughput"] if t13 else None
    S["grad_vs_soa_numba_forward"] = (None if not t13 or soa is None
                                      else S["grad_all_cores_core_throughput"] / soa)
    S["grad_over_forward"] = {f"{g['n_dev']}dev_K={g['K']}": g["grad_over_forward"] for g in gr}
    S["grad_over_forward_core"] = {f"{g['n_dev']}dev_K={g['K']}": g["grad_over_forward_core"]
                                   for g in gr if "grad_over_forward_core" in g}
    if gr:  # remat and sharding must not change the gradient
        g0 = gr[0]
        S["grad_agreement_max_rel_diff"] = max(
            max(abs(g["grads"][k] - g0["grads"][k]) / max(abs(g0["grads"][k]), 1e-300)
                for k in g0["grads"]) for g in gr)
    recompiled = []
    for n in fw:
        for d in ("float64", "float32", "float64_core", "float64_unsharded", "float64_unplaced"):
            if d in fw[n] and fw[n][d]["recompiled_on_later_calls"]:
                recompiled.append(f"forward {d} {n} dev")
    for g in gr:
        for part in ("forward", "grad", "forward_core", "grad_core"):
            if part in g and g[part]["recompiled_on_later_calls"]:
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
    T = {**TARGETS, **R["targets"]}  # an older bench.json lacks the newer targets
    S["targets"] = {
        "forward >= 3x numba (float64, all cores)": S["speedup_vs_numba_all_cores"]
        >= T["forward_speedup_vs_numba"],
        T29_GRAD: (None if S["grad_vs_soa_numba_forward"] is None  # not measured
                   else S["grad_vs_soa_numba_forward"] >= T["grad_vs_soa_numba_forward"]),
        "first-call compile <= 10 s (forward)": S["compile_forward_s"] <= T["compile_s"],
        "first-call compile <= 10 s (gradient)": bool(S["compile_grad_s"] is not None
                                                      and S["compile_grad_s"] <= T["compile_s"]),
        "float32 at least as fast as float64": min(S["f32_speed_ratio"].values())
        >= T["float32_speed_ratio"],
        "float32 within 1 % of float64": S["f32_rel_diff"] <= T["float32_rel_diff"],
        "jaxsus == numba to ~1e-9": S["jax_vs_numba_rel_diff"] <= T["jax_vs_numba_rel_diff"],
        "no recompilation on later calls": not recompiled,
    }
    for key, (tkey, label) in T13.items():  # None: the peer was not measured (skipped)
        r = S[key]["ratio"]
        S["targets"][label] = None if r is None else r >= T[tkey]
    S["targets"][T13_F32] = (min(S["f32_speed_ratio"].values())
                             >= T["float32_speed_ratio_issue13"])
    ts = tune_step_summary(R.get("tune_step"), R.get("tune_step_64_extra"))
    if ts is not None:
        S["tune_step"] = ts
        S["targets"][T29_STEP] = (None if ts["step_64_s"] is None
                                  else ts["step_64_s"] <= T["tune_step_64_s"])
    if len(device_counts) > 1:
        ss = S["sharded_vs_unsharded"]
        S["targets"]["sharded == unsharded (bit-identical or <= 1e-14, a few ulp)"] = bool(
            ss["in_process"] and (ss["in_process"]["bit_identical"]
                                  or ss["in_process"]["max_rel_diff"] <= 1e-14))
    return S


# =============================================================================
# The report: one list of sections, two renderers
# =============================================================================
@dataclass
class Section:
    """A titled table of formatted cells, and notes below it.

    A row shorter than `columns` ends in a cell that spans the rest of the row.
    """

    title: str
    columns: tuple = ()
    rows: list = field(default_factory=list)
    notes: list = field(default_factory=list)


def _devs(n):
    return f"{n} device{'s' if int(n) > 1 else ''}"


def _g(x):
    """A target threshold, short: 3, 10, 1e-9 (not 1e-09)."""
    return re.sub(r"e([+-])0*(\d)", r"e\1\2", f"{x:g}")


def _status(ok):
    return "skipped" if ok is None else "met" if ok else "NOT MET"


def _by_count(d):
    return sorted(d.items(), key=lambda kv: int(kv[0]))


def _busy(summary):
    """Cores busy during the best steady-state call (all calls are steady without a first_s)."""
    steady = summary["calls"][1:] if "first_s" in summary else summary["calls"]
    best = min(steady or summary["calls"], key=lambda c: c["s"])
    b = best.get("cores_busy")
    return "" if b is None else f"{b:.2f}"


def _xla_s(q):
    return q["calls"][0]["compile_phase_s"].get("backend_compile_duration", 0.0)


SLOWDOWN_FLAG = 0.15  # the same peer this much slower in one device count's phase: noisy run


def _machine_speed(R):
    """The same compiled peer, timed beside every device count's jaxsus runs: the machine's
    speed through the run. A drop the probes miss (another guest on the host) shows here."""
    name = "SIMD C"
    speed = {n: _new_peers(R, n).get("simd_c", {}).get("throughput") for n in R["forward"]}
    if None in speed.values():  # no compiler (or an older json): the straightforward numba
        name = "numba_batch"
        speed = {n: f["numba_interleaved"]["throughput"] for n, f in R["forward"].items()}
    if len(speed) < 2:
        return []
    lo, hi = min(speed.values()), max(speed.values())
    drop = 1.0 - lo / hi
    phases = sorted(speed.items(), key=lambda x: int(x[0]))
    return [f"machine speed through the run ({name}, the same peer, interleaved): "
            + ", ".join(f"beside {_devs(n)} {v / M:.1f}" for n, v in phases)
            + f" M road-steps/s ({100 * drop:.0f} % apart)"
            + ("  -> NOISY RUN: the machine slowed down during the run; the slower phase's "
               "figures and ratios, and ratios between device counts, are not representative"
               if drop > SLOWDOWN_FLAG else "")]


def _header(R):
    cfg, m, v, st, src = R["config"], R["machine"], R["versions"], R["setup"], R["source"]
    load = {k: ", ".join(f"{x:.2f}" for x in m[f"loadavg_at_{k}"]) for k in ("start", "end")}
    notes = []
    notes.append(f"machine: {m['cpu']}, {m['cores']} cores, {m['mem_gb']:.0f} GB; load average at "
                 f"start {load['start']}, at end {load['end']}")
    notes.append(f"effective parallel cores (CPU-bound probe): start "
                 f"{R['core_probe_start']['effective_cores']:.2f}, end "
                 f"{R['core_probe_end']['effective_cores']:.2f} of {m['cores']}")
    if R.get("other_processes_cores"):
        noise = R["other_processes_cores"]
        worst = max(noise, key=lambda x: x[1])
        notes.append(f"other processes' CPU use during the workers: mean "
                     f"{sum(x[1] for x in noise) / len(noise):.2f} cores, worst {worst[1]:.2f} "
                     f"({worst[0]})" + ("  -> NOISY RUN" if worst[1] > 0.25 else ""))
    notes += _machine_speed(R)
    notes.append(f"jaxsus sources: fingerprint {src['fingerprint_start']} (git {src.get('commit')}"
                 f"{', uncommitted changes' if src.get('jaxsus_uncommitted_changes') else ''})"
                 + ("; WARNING: CHANGED DURING THE RUN -> " + src["fingerprint_end"]
                    if src["changed_during_run"] else ""))
    notes.append(f"versions: jax {v['jax']}, jaxlib {v['jaxlib']}, numba {v['numba']}, numpy "
                 f"{v['numpy']}, equinox {v['equinox']}, python {m['python']}")
    flags = {f["info"].get("xla_flags") for f in R["forward"].values()} - {None}
    if flags:  # the forward workers' XLA_FLAGS (device count and jaxsus's option)
        notes.append("XLA_FLAGS in the workers: " + "; ".join(sorted(flags)))
    size = cfg["n_roads"] * cfg["n_steps"]
    notes.append(f"setup: VIC() on {st['soil']}, {st['road']} at {st['speed_m_s']:g} m/s, seed "
                 f"{st['seed']}, dt {st['dt'] * 1e3:g} ms, {cfg['n_roads']} roads x "
                 f"{cfg['n_steps']} steps = {size / M:.2f} M road-steps; {st['contact']} contact, "
                 f"{st['substeps']} RK4 step per period")
    return Section(f"jaxsus benchmark, {R['mode']} mode, {R['date']}", notes=notes)


def _headline(R):
    """The figures of issue 4 against their targets (the table pasted into the README)."""
    S, cfg, fw = R["summary"], R["config"], R["forward"]
    T = {**TARGETS, **R["targets"]}
    ns = sorted(fw, key=int)
    one, top = ns[0], ns[-1]
    ok = S["targets"]
    f64_top = fw[top]["float64"]["throughput"]
    rows = []
    for n in ns[::-1]:
        f, ref = fw[n], fw[n]["numba_interleaved"]
        target = ((f">= {_g(T['forward_speedup_vs_numba'])} x",
                   _status(ok["forward >= 3x numba (float64, all cores)"])) if n == top
                  else ("", ""))
        rows.append((f"forward float64, {_devs(n)} (M road-steps/s)",
                     f"{f['float64']['throughput'] / M:.2f}",
                     f"numba prange {ref['threads']} thr: {ref['throughput'] / M:.2f}",
                     f"{f['float64']['throughput'] / ref['throughput']:.2f} x", *target))
    rows.append((f"forward float64, {_devs(one)} vs numba 1 thread",
                 f"{fw[one]['float64']['throughput'] / M:.2f}",
                 f"{R['numba_1thread']['batch']['throughput'] / M:.2f}",
                 f"{S['speedup_1dev_vs_numba_1thread']:.2f} x", "", ""))
    if S.get("numba_jaxsus_algo"):
        rows.append((f"forward float64, {_devs(top)} vs numba with jaxsus's contact algorithm",
                     f"{f64_top / M:.2f}",
                     f"numba prange {S['numba_threads']} thr: {S['numba_jaxsus_algo'] / M:.2f}",
                     f"{S['speedup_vs_numba_jaxsus_algo']:.2f} x", "", ""))
    if "float64_core" in fw[top]:
        rows.append((f"forward float64, {_devs(top)}, six metrics (metrics=CORE_METRICS)",
                     f"{_core(fw[top])['throughput'] / M:.2f}", f"all ten: {f64_top / M:.2f}",
                     f"{S['core_speedup'][top]:.2f} x", "", ""))
    for key, name in NEW_PEERS:
        q, (tkey, label) = S.get(key), T13[key]
        if q is None:  # a summary from before issue 13
            continue
        peer = (f"{name} {S['numba_threads']} thr: {q['throughput'] / M:.2f}"
                if q["ratio"] is not None else q["skipped"])
        which = "six metrics" if "float64_core" in fw[top] else "all metrics"  # older json
        rows.append((f"forward float64, {_devs(top)}, {which}, vs {name}",
                     f"{_core(fw[top])['throughput'] / M:.2f}",
                     peer, "" if q["ratio"] is None else f"{q['ratio']:.2f} x",
                     f">= {_g(T[tkey])} x", _status(ok[label])))
        if q.get("ratio_all_metrics") is not None and "float64_core" in fw[top]:
            rows.append((f"forward float64, {_devs(top)}, all ten metrics, vs {name}",
                         f"{f64_top / M:.2f}", peer, f"{q['ratio_all_metrics']:.2f} x", "", ""))
    for key in ("numpy_loop", "solve_ivp_road"):
        q = R["numba"].get(key)
        if q:
            rows.append((f"forward vs {key} (1 road x {q['steps']}, extrapolated)",
                         f"{f64_top / M:.2f}", f"{q['throughput'] / M:.4f}",
                         f"{f64_top / q['throughput']:.0f} x", "", ""))
    for n in ns[::-1]:
        f, ratio = fw[n], S["f32_speed_ratio"][n]
        rows.append((f"forward float32, {_devs(n)} (M road-steps/s)",
                     f"{f['float32']['throughput'] / M:.2f}",
                     f"float64: {f['float64']['throughput'] / M:.2f}", f"{ratio:.2f} x",
                     f">= {_g(T['float32_speed_ratio'])} x",
                     _status(ratio >= T["float32_speed_ratio"])))
    if T13_F32 in ok:
        worst = min(S["f32_speed_ratio"].items(), key=lambda kv: kv[1])
        rows.append((f"forward float32 / float64, slowest ({_devs(worst[0])})",
                     f"{worst[1]:.2f} x", "", "", f">= {_g(T['float32_speed_ratio_issue13'])} x",
                     _status(ok[T13_F32])))
    rows.append(("float32 vs float64, max rel. metric difference", f"{S['f32_rel_diff']:.1e}", "",
                 "", f"<= {_g(T['float32_rel_diff'])}",
                 _status(ok["float32 within 1 % of float64"])))
    rows.append(("jaxsus vs numba, max rel. metric difference (float64)",
                 f"{S['jax_vs_numba_rel_diff']:.1e}", "", "",
                 f"~{_g(T['jax_vs_numba_rel_diff'])}", _status(ok["jaxsus == numba to ~1e-9"])))
    for key, name in NEW_PEERS:
        q = S.get(key)
        if q and q["rel_diff_vs_numba"] is not None:
            rows.append((f"{name} vs numba_batch, max rel. metric difference (float64)", "",
                         f"{q['rel_diff_vs_numba']:.1e}", "", "", ""))
    for g in R["grad"]:
        if "skipped" in g or g["K"] not in (cfg["grad_headline_K"], None):
            continue  # the headline K, and the default (no remat, as in the README)
        rows.append((f"gradient / forward time, remat_segment={g['K']}, {_devs(g['n_dev'])}",
                     f"{g['grad']['best_s']:.2f} s", f"forward {g['forward']['best_s']:.2f} s",
                     f"{g['grad_over_forward']:.2f} x", "shown, not a target", ""))
        if "grad_over_forward_core" in g:
            r = g["grad_over_forward_core"]
            rows.append((f"  the same, six metrics (metrics=CORE_METRICS), {_devs(g['n_dev'])}",
                         f"{g['grad_core']['best_s']:.2f} s",
                         f"forward {g['forward_core']['best_s']:.2f} s", f"{r:.2f} x", "", ""))
    if S.get("grad_vs_soa_numba_forward") is not None:
        rows.append((f"gradient throughput, {_devs(top)}, six metrics, remat_segment="
                     f"{cfg['grad_headline_K']} (M road-steps/s)",
                     f"{S['grad_all_cores_core_throughput'] / M:.2f}",
                     f"SoA numba forward: {S['soa_numba']['throughput'] / M:.2f}",
                     f"{S['grad_vs_soa_numba_forward']:.2f} x",
                     f">= {_g(T['grad_vs_soa_numba_forward'])} x", _status(ok[T29_GRAD])))
    if S.get("tune_step") and S["tune_step"]["step_64_s"] is not None:
        per = S["tune_step"].get("step_64_processes_s")
        rows.append(("tuning gradient step, 64 roads x 10 s (jaxsus tune's"
                     + ("" if not per else f"; best of {len(per)} fresh processes: "
                        + ", ".join(f"{x:.3f}" for x in per) + " s") + ")",
                     f"{S['tune_step']['step_64_s']:.3f} s", "", "",
                     f"<= {_g(T['tune_step_64_s'])} s", _status(ok[T29_STEP])))
    rows.append((f"first call - steady call, simulate ({_devs(one)}, fresh process)",
                 f"{S['compile_forward_s']:.1f} s", "", "", f"<= {_g(T['compile_s'])} s",
                 _status(ok["first-call compile <= 10 s (forward)"])))
    gh = S["grad_headline"]
    if gh:
        rows.append((f"first call - steady call, gradient (remat_segment={gh['K']})",
                     f"{gh['compile_s']:.1f} s", "", "", f"<= {_g(T['compile_s'])} s",
                     _status(ok["first-call compile <= 10 s (gradient)"])))
    rows.append(("numba compile (first call)", "", f"{R['numba']['compile_s']:.1f} s", "", "", ""))
    if "scaleout_speedup" in S:
        ss = S["sharded_vs_unsharded"]["in_process"]
        rows.append((f"scale-out: {_devs(top)} / {_devs(one)}, main batch",
                     f"{S['scaleout_speedup']:.2f} x", "", "", "", ""))
        if "float64_unplaced" in fw[top]:  # older json: the roads were copied every call
            un = fw[top]["float64_unplaced"]["throughput"]
            rows.append((f"forward float64, {_devs(top)}, roads passed on one device (copied "
                         "onto the devices every call; M road-steps/s)", f"{un / M:.2f}",
                         f"placed once: {f64_top / M:.2f}", f"{un / f64_top:.2f} x", "", ""))
        bits = "bit-identical" if ss["bit_identical"] else "not bit-identical"
        rows.append(("sharded vs unsharded, max rel. metric difference",
                     f"{ss['max_rel_diff']:.1e} ({bits})", "", "", "~1e-15",
                     _status(ok["sharded == unsharded (bit-identical or <= 1e-14, a few ulp)"])))
    rows.append(("recompilation on 2nd and later calls",
                 ", ".join(S["recompiled_on_later_calls"]) or "none", "", "", "none",
                 _status(ok["no recompilation on later calls"])))
    notes = ["gradient / forward is shown, not a target: as a target it made a faster forward "
             "unwelcome. The gradient is judged by its throughput against the SoA numba peer's "
             "forward throughput in the same run."]
    return Section("Headline figures (targets: measured, not asserted)",
                   ("figure", "jaxsus", "peer (same run)", "ratio", "target", "status"), rows,
                   notes)


def _forward(R):
    S, cfg = R["summary"], R["config"]
    nb, thr_n = R["numba"]["batch"], R["numba"]["threads"]
    size = cfg["n_roads"] * cfg["n_steps"]

    def row(name, best_s, thr, ref, busy=""):
        return (name, f"{best_s:.3f}", f"{thr / M:.3f}", f"{thr / ref:.3f} x", busy)

    rows = []
    for n, f in _by_count(R["forward"]):
        ref = f["numba_interleaved"]
        rows += [row(f"jaxsus.simulate float64, {_devs(n)}", f["float64"]["best_s"],
                     f["float64"]["throughput"], ref["throughput"], _busy(f["float64"])),
                 row(f"  numba_batch {ref['threads']} thr, interleaved", ref["best_s"],
                     ref["throughput"], ref["throughput"], _busy(ref)),
                 *[row(f"  {name} {q['threads']} thr, interleaved", q["best_s"], q["throughput"],
                       ref["throughput"], _busy(q))
                   for key, name in NEW_PEERS
                   for q in [_new_peers(R, n).get(key, {"skipped": True})] if "skipped" not in q],
                 row(f"jaxsus.simulate float32, {_devs(n)}", f["float32"]["best_s"],
                     f["float32"]["throughput"], ref["throughput"], _busy(f["float32"]))]
        if "float64_core" in f:
            rows.append(row(f"jaxsus.simulate float64, six metrics, {_devs(n)}",
                            f["float64_core"]["best_s"], f["float64_core"]["throughput"],
                            ref["throughput"], _busy(f["float64_core"])))
    rows.append(row(f"numba_batch prange, {thr_n} thr (own process)", nb["best_s"],
                    nb["throughput"], nb["throughput"], _busy(nb)))
    nb1 = R["numba_1thread"]["batch"]
    rows.append(row("numba_batch, 1 thread (own process)", nb1["best_s"], nb1["throughput"],
                    nb["throughput"], _busy(nb1)))
    nbj = R["numba"].get("batch_jaxsus_algo")
    if nbj:
        rows.append(row(f"numba, jaxsus's contact algo, {thr_n} thr", nbj["best_s"],
                        nbj["throughput"], nb["throughput"]))
    for key in ("numpy_loop", "solve_ivp_road"):
        q = R["numba"].get(key)
        if q:
            rows.append(row(f"{key} (1 road x {q['steps']}; extrap.)", size / q["throughput"],
                            q["throughput"], nb["throughput"]))
    top = max(R["forward"], key=int)
    notes = []
    for key, name in NEW_PEERS:
        q = _new_peers(R, top).get(key)
        if q and "skipped" in q:
            notes.append(f"{name} peer {q['skipped']}")
    notes.append("vs numba: jaxsus rows against the numba_batch calls interleaved with them in the "
                 f"same process (same machine conditions); other rows against numba_batch {thr_n} "
                 "thr in its own process. numpy_loop / solve_ivp 'best s' = extrapolated to the "
                 "whole batch.")
    notes.append("jaxsus's roads are placed on its devices once, before timing "
                 "(`jaxsus.shard_roads`; the 1-device runs' roads lie on their device from the "
                 "start), as the peers' arrays lie in memory; the 'roads passed on one device' "
                 "row times the copy onto the devices that simulate then makes on every call.")
    n_proc = cfg.get("processes", 1)
    if n_proc > 1:
        spread = "; ".join(
            f"{_devs(n)} {d}: " + ", ".join(f"{size / t / 1e6:.1f}"
                                            for t in f["processes_best_s"][d])
            for n, f in _by_count(R["forward"]) if "processes_best_s" in f
            for d in ("float64", "float32", "float64_core") if d in f["processes_best_s"])
        notes.append(f"each jaxsus and interleaved-peer row: the best of {n_proc} fresh processes "
                     f"(this machine makes whole processes fast or slow); jaxsus per process, "
                     f"M road-steps/s: {spread}")
    notes.append(f"speed-up vs numba ({thr_n} thr), float64: {_devs(top)} "
                 f"{S['speedup_vs_numba_all_cores']:.2f} x (float32 "
                 f"{S['speedup_f32_vs_numba_all_cores']:.2f} x); 1 device "
                 f"{S['speedup_1dev_vs_numba_all_threads']:.2f} x; 1 device vs numba 1 thread "
                 f"{S['speedup_1dev_vs_numba_1thread']:.2f} x")
    if _new_peers(R, top):
        notes.append("strongest peers (one call of each after every numba_batch call, same "
                     "process): SoA numba = peers_soa.py, prange over blocks of roads, roads "
                     "innermost, fastmath; SIMD C = peer_simd.c, OpenMP blocks, omp simd over "
                     "roads, libmvec exp/log; both solve the contact by 2 warm-started Newton "
                     "steps without jaxsus's safeguards")
    return Section(f"Forward throughput ({cfg['n_roads']} roads x {cfg['n_steps']} steps)",
                   ("run", "best s", "M road-steps/s", "vs numba", "cores busy"), rows, notes)


def _compile(R):
    S = R["summary"]

    def row(name, q):
        return (name, f"{q['first_s']:.2f}", f"{q['best_s']:.2f}", f"{q['compile_s']:.2f}",
                f"{_xla_s(q):.2f}")

    rows = [row(f"simulate {d}, {_devs(n)}", f[d])
            for n, f in _by_count(R["forward"]) for d in ("float64", "float32", "float64_core")
            if d in f]
    rows += [row(f"value_and_grad remat_segment={g['K']}, {_devs(g['n_dev'])}", g["grad"])
             for g in R["grad"] if "skipped" not in g]
    notes = []
    notes.append("first - steady includes first-touch memory; XLA compile s = backend compile "
                 "only; the float32 row follows float64 in the same process")
    notes.append(f"numba_batch compile (first call, tiny input): {R['numba']['compile_s']:.2f} s; "
                 f"first full call {R['numba']['batch']['first_s']:.2f} s")
    peers13 = _new_peers(R, min(R["forward"], key=int))
    q = peers13.get("soa_numba")
    if q and "compile_s" in q:
        vm = q["vector_math"]
        vec = ", ".join(vm.get("ir_vector_intrinsics", [])) or "none"
        notes.append(f"SoA numba compile: {q['compile_s']:.2f} s; exp/log vectorised by LLVM as "
                     f"{vec}, executed as " + (", ".join(vm.get("vector_lib_calls", []))
                                                if vm.get("vector_lib_calls") else
                                                "scalar libm calls, one per lane (numba has no "
                                                "SVML here)"))
    q = peers13.get("simd_c")
    if q and "build" in q:
        b = q["build"]
        notes.append(f"SIMD C build: {b['build_s']:.2f} s{' (cached)' if b['cached'] else ''}, "
                     f"{b['version']} {b['flags']}, block {b['block']} roads; vector math: "
                     f"{', '.join(b['vector_math']) or 'none'}")
    notes.append("recompilation on later calls: "
                 f"{', '.join(S['recompiled_on_later_calls']) or 'none'}")
    return Section("Compile / first call (fresh process)",
                   ("call", "first s", "steady s", "first - steady", "XLA compile s"), rows, notes)


def _gradient(R):
    S, cfg = R["summary"], R["config"]
    g0 = next((g for g in R["grad"] if "shape" in g), None)
    shape = g0["shape"] if g0 else [cfg["grad_n_roads"], cfg["grad_n_steps"]]
    rows = []
    for g in R["grad"]:
        if "skipped" in g:
            rows.append((str(g["K"]), str(g["n_dev"]), f"skipped: {g['skipped']}"))
            continue
        rows.append((str(g["K"]), str(g["n_dev"]), f"{g['forward']['best_s']:.3f}",
                     f"{g['grad']['best_s']:.3f}", f"{g['grad_over_forward']:.2f} x",
                     f"{_busy(g['forward'])} / {_busy(g['grad'])}",
                     f"{g['grad']['throughput'] / M:.3f}", f"{g['rss_after_forward_mb']:.0f}",
                     f"{g['rss_peak_mb']:.0f}"))
        if "grad_core" in g:
            rows.append((f"{g['K']}, six metrics", str(g["n_dev"]),
                         f"{g['forward_core']['best_s']:.3f}", f"{g['grad_core']['best_s']:.3f}",
                         f"{g['grad_over_forward_core']:.2f} x",
                         f"{_busy(g['forward_core'])} / {_busy(g['grad_core'])}",
                         f"{g['grad_core']['throughput'] / M:.3f}", "", ""))
    notes = []
    core = [g for g in R["grad"] if "grads_core" in g]
    if core:
        worst = max(abs(g["grads_core"][k] - g["grads"][k]) / max(abs(g["grads"][k]), 1e-300)
                    for g in core for k in g["grads"])
        notes.append("six metrics: simulate(..., metrics=CORE_METRICS) in the forward and in the "
                     "loss (the Wk filter and four sums compiled out); its gradient equals the "
                     f"full run's to {worst:.1e} (relative)")
    if "grad_agreement_max_rel_diff" in S:
        notes.append(f"the gradient is the same in every row to "
                     f"{S['grad_agreement_max_rel_diff']:.1e} (max. relative difference over the "
                     f"{len(VIC_PARAMS)} components)")
    return Section(f"Reverse-mode gradient: jax.value_and_grad of the mean rms_body_acc over "
                   f"{shape[0]} roads x {shape[1]} steps w.r.t. {', '.join(VIC_PARAMS)}; each row "
                   "a fresh process, the headline remat_segment's the best of "
                   f"{R['config'].get('processes', 1)} (peak RSS = ru_maxrss, whole process)",
                   ("remat_segment", "devices", "forward s", "gradient s", "gradient / forward",
                    "cores busy, forward / gradient", "gradient M road-steps/s",
                    "peak RSS, forward only (MB)", "peak RSS with gradient (MB)"), rows, notes)


def tune_step_summary(T, extra=None):
    """The tuning step's figures from `R["tune_step"]` (benchmarks/tune_step.py's dict), or
    None: the 64-road step of the variant `jaxsus tune` runs (and every variant's), the
    fixed costs per period. `extra`: more processes' dicts of the 64-road step alone (its
    variant's figure is then the best over all processes, each process's kept)."""
    if not T or "variants" not in T:
        return None
    long = T["duration_s"] >= 10.0  # the target is stated at 10 s roads
    default = T.get("default") if T.get("default") in T["variants"] else next(iter(T["variants"]))
    out = {"default": default, "variants": {}}
    for v, r in T["variants"].items():
        step64 = (r["grad_s"][T["sizes"].index(64)] if 64 in T["sizes"] and long else None)
        out["variants"][v] = {"step_64_s": step64,
                              "grad_fixed_us_per_period": r["grad_fit"]["fixed_us_per_period"],
                              "forward_fixed_us_per_period":
                              r["forward_fit"]["fixed_us_per_period"]}
    out["step_64_s"] = out["variants"][out["default"]]["step_64_s"]
    if out["step_64_s"] is not None and extra:
        per = [out["step_64_s"]] + [x["variants"][out["default"]]["grad_s"][0] for x in extra
                                    if out["default"] in x.get("variants", {})]
        out["step_64_processes_s"] = per
        out["step_64_s"] = min(per)
    return out


def tune_step_section(T):
    """The tuning step section from benchmarks/tune_step.py's dict (`make bench`'s report;
    `tune_step.py --md` writes it on its own)."""
    n = T["n_periods"]
    rows = []
    for v, r in T["variants"].items():
        for i, size in enumerate(T["sizes"]):
            g, f = r["grad_s"][i], r["forward_s"][i]
            rows.append((v + (" (jaxsus tune's)" if v == T.get("default") else ""), str(size),
                         f"{g:.3f}", f"{size * n / g / M:.2f}", f"{f:.3f}",
                         f"{size * n / f / M:.2f}"))
    notes = []
    for v, r in T["variants"].items():
        for k, name in (("grad", "gradient step"), ("forward", "forward-only loss")):
            q = r[f"{k}_fit"]
            one = q["one_road_us_per_period"]
            notes.append(f"{v}, {name}: fixed cost {q['fixed_us_per_period']:.1f} us per period "
                         f"(least-squares time = a + b roads over {T['sizes']}; a / periods), "
                         f"{1e6 * q['b_s_per_road'] / n:.3f} us per road and period"
                         + ("" if one is None else f"; 1 road: {one:.1f} us per period"))
    notes.append("gradient step = `optimise._update` (value and gradient of the loss: the "
                 "controller run and passive on the same roads, then the optax and multiplier "
                 "updates), float64, all cores (one XLA device "
                 f"per core: {T['devices']}); forward = the loss alone, jitted. Variants timed "
                 "in one process, alternating call by call, best of "
                 f"{T.get('repeats', '?')}; two-scan = controller and passive as two scans, "
                 "remat segments of 100 periods (the former loss); auto = what jaxsus tune "
                 "runs: up to 64 roads x 10 s passive in the controller's batch "
                 "(optimise.fused_metrics) and no remat, above that two-scan")
    return Section(f"Tuning step as jaxsus tune runs it ({T['duration_s']:g} s roads at "
                   f"{1e3 * T.get('dt', 1e-3):g} ms, {n} periods)",
                   ("loss", "roads", "gradient step s", "M road-steps/s", "forward s",
                    "M road-steps/s"), rows, notes)


def _agreement(R):
    rows = [(k, f"{a['max_rel_diff']:.2e}", str(a.get("bit_identical", "")))
            for k, a in R["agreement"].items()]
    for n, f in R["forward"].items():
        rows.append((f"float32 vs float64, {_devs(n)}", f"{f['f32_vs_f64']['max_rel_diff']:.2e}",
                     ""))
        if "sharded_vs_unsharded" in f:
            s = f["sharded_vs_unsharded"]
            rows.append(("sharded vs devices=None, same process", f"{s['max_rel_diff']:.2e}",
                         str(s["bit_identical"])))
    for n, _ in _by_count(R["forward"]):
        for key, name in NEW_PEERS:
            q = _new_peers(R, n).get(key, {})
            if "rel_diff_vs_numba" in q:
                rows.append((f"{name} vs numba_batch (benchmark roads, beside {_devs(n)})",
                             f"{q['rel_diff_vs_numba']:.2e}", ""))
    for key in ("numpy_loop", "solve_ivp_road"):
        q = R["numba"].get(key)
        if q:
            rows.append((f"{key} vs numba (1 road x {q['steps']})",
                         f"{q['rel_diff_vs_numba']:.2e}", ""))
    return Section("Agreement (max relative difference over the six metrics and all roads)",
                   ("comparison", "max rel. diff", "bit-identical"), rows)


def _scaling(R):
    S, cfg = R["summary"], R["config"]
    steps = next(iter(R["scaling"].values()))["n_steps"]

    def row(name, points):
        return (name, *(f"{q['throughput'] / M:.3f}" for q in points))

    rows = [row(f"jaxsus, {_devs(n)}", sc["points"]) for n, sc in _by_count(R["scaling"])]
    nsc = R["numba"].get("scaling")
    if nsc:
        rows.append(row(f"numba, {R['numba']['threads']} threads", nsc["points"]))
    notes = []
    if "scaleout_speedup" in S:
        notes.append(f"{_devs(max(R['forward'], key=int))} vs 1 on the main batch: "
                     f"{S['scaleout_speedup']:.2f} x")
    return Section(f"Scaling (float64, roads of {steps} steps; M road-steps/s, best of "
                   f"{cfg['scaling_repeats']})",
                   ("batch", *(str(b) for b in cfg["scaling_batches"])), rows, notes)


def _worker_messages(R):
    """Worker stderr other than progress lines, once each (JAX warnings repeat per process)."""
    seen = {}
    for w in R.get("worker_stderr", []):
        for line in w["lines"]:
            key = re.sub(r"^\S+ \S+\s+\d+ ", "", line)[:160]  # drop the glog time stamp
            key = re.sub(r"f\d+\[[\d,]+\]", "f..[..]", key)  # and the array shapes
            seen.setdefault(key, w["worker"])
    return [f"{worker}: {key}" for key, worker in seen.items()]


def sections(R):
    """The whole report, built once from R."""
    out = [_header(R), _headline(R), _forward(R), _compile(R)]
    if R["grad"]:
        out.append(_gradient(R))
    if R.get("tune_step"):
        out.append(tune_step_section(R["tune_step"]))
    out += [_agreement(R), _scaling(R),
            Section("Targets (measured, not asserted)", ("target", "status"),
                    [(k, _status(ok)) for k, ok in R["summary"]["targets"].items()])]
    messages = _worker_messages(R)
    if messages:
        out.append(Section("Other messages from the workers (stderr, deduplicated)",
                           notes=messages))
    out.append(Section(f"wall time {R['bench_wall_s']:.0f} s; files: "
                       f"{', '.join(R['out_files'])}"))
    return out


def render_text(secs):
    """Plain text: columns padded to width, first one left-aligned, the others right-aligned."""
    L = []
    for s in secs:
        L.append(s.title)
        table = [s.columns, *s.rows] if s.columns else []
        w = [max(len(r[i]) for r in table if len(r) == len(s.columns))
             for i in range(len(s.columns))]
        for r in table:
            cells = [c.ljust(w[0]) if i == 0 else c.rjust(w[i]) for i, c in enumerate(r[:-1])]
            last = r[-1] if len(r) < len(s.columns) else r[-1].rjust(w[len(r) - 1])
            L.append(("  " + "   ".join([*cells, last])).rstrip())
        L += [f"  {n}" for n in s.notes]
        L.append("")
    return "\n".join(L).rstrip()


def render_markdown(secs):
    """Markdown: the title as a paragraph, the table, the notes as a list."""
    L = []
    for s in secs:
        L += [s.title, ""]
        if s.columns:
            L.append("| " + " | ".join(s.columns) + " |")
            L.append("|" + "---|" * len(s.columns))
            for r in s.rows:
                L.append("| " + " | ".join((*r, *[""] * (len(s.columns) - len(r)))) + " |")
            L.append("")
        if s.notes:
            L += [f"- {n}" for n in s.notes] + [""]
    return "\n".join(L).rstrip()


# =============================================================================
# Plot
# =============================================================================
def plot_scaling(R, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for n, sc in _by_count(R["scaling"]):
        pts = sc["points"]
        ax.plot([p["batch"] for p in pts], [p["throughput"] / M for p in pts], "o-",
                label=f"jaxsus, {_devs(n)} (float64)")
    nsc = R["numba"].get("scaling")
    if nsc:
        pts = nsc["points"]
        ax.plot([p["batch"] for p in pts], [p["throughput"] / M for p in pts], "s--",
                color="gray", label=f"numba prange, {R['numba']['threads']} threads")
    ax.set_xscale("log", base=2)
    bs = sorted({p["batch"] for sc in R["scaling"].values() for p in sc["points"]})
    ax.set_xticks(bs)
    ax.set_xticklabels([str(b) for b in bs])
    ax.set_xlabel("batch size (roads)")
    ax.set_ylabel("throughput (M road-steps / s)")
    steps = next(iter(R["scaling"].values()))["n_steps"]
    m = R["machine"]
    ax.set_title(f"jaxsus forward, VIC on {R['setup']['soil']}, roads of {steps} steps at "
                 f"{R['setup']['dt'] * 1e3:g} ms\n"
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
