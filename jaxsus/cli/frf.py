"""`jaxsus frf`: frequency response road -> body acceleration, rigid and soft (paper Fig. 10).

The library's `jaxsus.frf` computes; this module draws, tabulates and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np

from .._io import ensure_parent
from ..controllers import CONTROLLERS, DEFAULT_C_SKY, PAPER_WEIGHTS
from ..frf import DEFAULT_DURATION, DEFAULT_N_ROADS, PEAK_BAND_HZ, body_and_wheel_peaks
from ._args import (add_dt, add_soil, describe_devices, model_from_args, nonnegative_float,
                    positive_float, positive_int)

DEFAULT_OUT_DIR = "jaxsus_out"
TERRAIN_CHOICES = ("rigid", "soft", "both")
COLORS = {"rigid": "tab:blue", "soft": "tab:orange"}


def _gain_db(H):
    return 20.0 * np.log10(np.abs(H))


def _is_rigid(entry) -> bool:
    from .._soil import Rigid

    return isinstance(entry["model"].terrain, Rigid)


def _controller_name(entry) -> str:
    return type(entry["model"].controller).__name__.lower()


def simulated_near(entry: dict, f0: float) -> float:
    """The simulated estimate's gain at the bin nearest `f0` Hz, dB (NaN without one)."""
    sim = entry["sim"]
    if sim is None:
        return float("nan")
    return float(sim.gain_db[np.argmin(np.abs(sim.f_hz - f0))])


def frf_json(result: dict) -> dict:
    """The `--json` object: terrain -> {f_hz, gain_db, peaks_hz, peaks_db (the
    linearisation), simulated: {f_hz, gain_db, coherence, ...} or null, ...}; Hz, dB re 1 s^-2."""
    out = {}
    for name, e in result.items():
        d = {"controller": _controller_name(e), "soil": None if _is_rigid(e) else
             e["model"].terrain.name,
             "f_hz": e["f_hz"].tolist(), "gain_db": _gain_db(e["H"]).tolist(),
             "peaks_hz": e["peaks_hz"].tolist(), "peaks_db": e["peaks_db"].tolist(),
             "k_eq_n_per_m": float(e["lin"].k_eq), "modes": e["lin"].modes()}
        sim = e["sim"]
        d["simulated"] = None if sim is None else {
            "f_hz": sim.f_hz.tolist(), "gain_db": sim.gain_db.tolist(),
            "coherence": sim.coherence.tolist(), "n_roads": sim.n_roads,
            "duration_s": sim.duration_s, "nperseg": sim.nperseg,
            "roughness_m3": float(sim.road.roughness), "speed_m_s": float(sim.road.speed)}
        out[name] = d
    return out


def frf_table(result: dict) -> str:
    """The body and wheel-hop peaks beside the paper's (about 1.5 and 11 Hz on a rigid road;
    wheel hop about 54 -> 48 dB on soft soil), with the simulated estimate at each peak."""
    from ..paper.numbers import PAPER_FREQUENCY as P

    paper = {("rigid", "body"): (f"~{P['body_resonance_hz']:g}", "-"),
             ("rigid", "wheel"): (f"~{P['wheel_hop_hz']:g}", f"~{P['wheel_hop_peak_db_rigid']:g}"),
             ("soft", "body"): ("lower", "-"),
             ("soft", "wheel"): ("lower", f"~{P['wheel_hop_peak_db_soft']:g}")}
    rows = [("terrain", "controller", "peak", "f [Hz]", "gain [dB]", "sim. [dB]",
             "paper f [Hz]", "paper [dB]")]
    for name, e in result.items():
        pk = body_and_wheel_peaks(e)
        for key, label in (("body", "body"), ("wheel", "wheel hop")):
            pf, pdb = paper.get((name, key), ("-", "-"))
            if pk[key] is None:
                rows.append((name, _controller_name(e), label, "none", "-", "-", pf, pdb))
                continue
            fk, gk = pk[key]
            sim = simulated_near(e, fk)
            rows.append((name, _controller_name(e), label, f"{fk:.2f}", f"{gk:.1f}",
                         "-" if math.isnan(sim) else f"{sim:.1f}", pf, pdb))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) if i < 3 else c.rjust(w)
                               for i, (c, w) in enumerate(zip(r, widths))) for r in rows)


def _label(name, e) -> str:
    return name if _is_rigid(e) else f"{name} ({e['model'].terrain.name})"


def _log_thinned(f, per_decade):
    """Indices of `f` (increasing, > 0) at most `per_decade` per decade."""
    k = np.floor(np.log10(f) * per_decade)
    return np.nonzero(np.r_[True, k[1:] != k[:-1]])[0]


def plot_frf(result: dict, path: str) -> str:
    """|a_s / z_r| in dB against frequency: the linearisation (lines, peaks marked), the
    simulated H1 estimate (dots), the passive car for reference (dotted, when the controller
    is another) and the paper's wheel-hop peaks; below, the simulation's coherence."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from ..paper.numbers import PAPER_FREQUENCY as P

    fig = Figure(figsize=(9, 7.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax, axc = fig.subplots(2, 1, sharex=True, height_ratios=(3, 1))
    for name, e in result.items():
        c, where = COLORS.get(name), _label(name, e)
        ax.semilogx(e["f_hz"], _gain_db(e["H"]), color=c, lw=1.6,
                    label=f"{where}: linearisation (k_eq = {float(e['lin'].k_eq) / 1e3:.0f} kN/m)")
        if e["passive"] is not None:
            ax.semilogx(e["f_hz"], _gain_db(np.asarray(e["passive"].response(e["f_hz"]))),
                        color=c, lw=1.0, ls=":", label=f"{where}: passive, for reference")
        sim = e["sim"]
        if sim is not None:
            # About 60 bins per decade: the dots stay visible on the line.
            pick = _log_thinned(sim.f_hz, 60)
            ax.semilogx(sim.f_hz[pick], sim.gain_db[pick], "o", color=c, ms=3.5, mfc="none",
                        mew=0.8, label=f"{where}: simulated H1 ({sim.n_roads} roads x "
                              f"{sim.duration_s:.0f} s)")
            axc.semilogx(sim.f_hz, sim.coherence, color=c, lw=1.0, label=where)
        ax.plot(e["peaks_hz"], e["peaks_db"], "v", color=c, ms=7, mec="k")
        for fk, gk in zip(e["peaks_hz"], e["peaks_db"]):
            right = name == "rigid"  # the two body peaks are close: labels on either side
            ax.annotate(f"{fk:.2f} Hz, {gk:.1f} dB", (fk, gk), textcoords="offset points",
                        xytext=(6 if right else -6, 7), ha="left" if right else "right",
                        fontsize=8, color=c,
                        bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none",
                              "alpha": 0.8})
    for k, fp in enumerate((P["body_resonance_hz"], P["wheel_hop_hz"])):
        ax.axvline(fp, color="k", lw=0.8, ls=(0, (1, 3)),
                   label=None if k else f"paper: rigid-road resonances (~{P['body_resonance_hz']:g}"
                                        f" and ~{P['wheel_hop_hz']:g} Hz)")
    ax.plot([P["wheel_hop_hz"]], [P["wheel_hop_peak_db_rigid"]], "kx", ms=9, mew=2,
            label=f"paper: rigid-road wheel hop (~{P['wheel_hop_hz']:g} Hz, "
                  f"~{P['wheel_hop_peak_db_rigid']:g} dB)")
    ax.axhline(P["wheel_hop_peak_db_soft"], color="0.4", lw=0.8, ls="--",
               label=f"paper: soft-soil wheel-hop peak (~{P['wheel_hop_peak_db_soft']:g} dB)")
    for lim in PEAK_BAND_HZ:
        ax.axvline(lim, color="0.75", lw=0.8)
        axc.axvline(lim, color="0.75", lw=0.8)
    hi = max(float(np.max(_gain_db(e["H"]))) for e in result.values())
    ctrls = ", ".join(sorted({_controller_name(e) for e in result.values()}))
    ax.set(ylim=(hi - 35, hi + 5), ylabel="|a_s / z_r| [dB re 1 s$^{-2}$]",
           title=f"Road displacement to body acceleration, {ctrls} (cf. paper Fig. 10); "
                 f"peaks in {PEAK_BAND_HZ[0]:g}-{PEAK_BAND_HZ[1]:g} Hz")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7.5, loc="upper left")  # the empty corner: below 0.5 Hz, high dB
    axc.set(xlabel="frequency f [Hz]", ylabel="coherence [-]", ylim=(0.9, 1.005),
            title="Coherence of the simulated estimate (1: linear, noise free)")
    axc.grid(True, which="both", alpha=0.3)
    if any(e["sim"] is not None for e in result.values()):
        axc.legend(fontsize=7.5, loc="lower right")
    f = next(iter(result.values()))["f_hz"]
    ax.set_xlim(f[0], f[-1])
    fig.savefig(ensure_parent(path), dpi=110)
    return path


def _models(args) -> dict:
    terrains = ("rigid", "soft") if args.terrain == "both" else (args.terrain,)
    # The options `frf` does not offer keep the other commands' defaults: the exact
    # contact (the linearisation's own), one RK4 step per period.
    base = {**vars(args), "contact": "exact", "substeps": 1}
    return {t: model_from_args(argparse.Namespace(**{**base, "terrain": t})) for t in terrains}


def run(args) -> int:
    from ..frf import run_frf

    t0 = time.perf_counter()
    models = _models(args)
    result = run_frf(models, simulate_estimate=not args.no_sim, seed=args.seed,
                     n_roads=args.n_roads, duration=args.duration,
                     progress=not (args.json or args.no_progress))
    jpath = ensure_parent(os.path.join(args.out_dir, "frf.json"))
    obj = frf_json(result)
    with open(jpath, "w") as fh:
        json.dump(obj, fh)
    ppath = plot_frf(result, os.path.join(args.out_dir, "frf.png"))
    if args.json:
        print(json.dumps(obj))
        print(f"wrote {jpath}\nwrote {ppath}", file=sys.stderr)
        return 0
    sim = "" if args.no_sim else (f"; simulated H1 from {args.n_roads} road(s) x "
                                  f"{args.duration:g} s on {describe_devices()}")
    print(f"frequency response a_s / z_r of {args.controller}: linearisation about the static "
          f"equilibrium{sim}")
    print(frf_table(result))
    print(f"\nwrote {jpath}\nwrote {ppath}")
    print(f"done in {time.perf_counter() - t0:.1f} s")
    return 0


def register(sub) -> None:
    c = sub.add_parser("frf", help="frequency response road -> body acceleration, "
                       "linearised and simulated (paper Fig. 10)")
    c.add_argument("--terrain", default="both", choices=list(TERRAIN_CHOICES),
                   help="default both")
    add_soil(c)
    c.add_argument("--controller", default="passive", choices=list(CONTROLLERS))
    c.add_argument("--vic-params", help="VIC parameter JSON (keys M_base ... K_range, SI units)")
    c.add_argument("--lqr-weights", type=float, nargs=3, default=list(PAPER_WEIGHTS),
                   metavar=("Q1", "Q2", "Q3"),
                   help="LQR weights (default the paper's {:g} {:g} {:g})".format(*PAPER_WEIGHTS))
    c.add_argument("--skyhook-c", type=nonnegative_float("--skyhook-c"), default=DEFAULT_C_SKY,
                   help=f"skyhook damping, N s/m (default {DEFAULT_C_SKY:g})")
    add_dt(c)
    c.add_argument("--n-roads", type=positive_int("--n-roads"), default=DEFAULT_N_ROADS,
                   help=f"roads of the simulated estimate (default {DEFAULT_N_ROADS})")
    c.add_argument("--duration", type=positive_float("--duration"), default=DEFAULT_DURATION,
                   help=f"s per road (default {DEFAULT_DURATION:g})")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--no-sim", action="store_true", help="linearisation only")
    c.add_argument("--json", action="store_true", help="print one JSON object keyed by terrain")
    c.add_argument("--out", "--out-dir", dest="out_dir", default=DEFAULT_OUT_DIR,
                   help=f"folder for frf.json and frf.png (default {DEFAULT_OUT_DIR}; created "
                        "if missing)")
    c.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    c.set_defaults(func=run)
