"""`jaxsus paper`: every figure and table of the reproduction, in one run.

Orchestration only: each stage calls the library (identification, roads, `sweep`,
`frf`, `run_compare`, `simulate`) and draws or tabulates what it returns; no
physics lives here. The stages:

1. Table 1 / Fig 2: the WLS identification of the shipped plate data
   (`jaxsus/data/plate_test_example.csv`, synthetic), with bootstrap intervals.
2. Fig 3: an ISO C road at 20 m/s, its time history and its Welch spatial PSD
   against the ISO 8608 class lines A-D.
3. Figs 7-9: sweeps of K_base, M_base, C_base on soft soil, fixed impedance (the
   paper's setting) and adaptive (`jaxsus.sweep.sweep`, jvp slopes included).
4. Fig 10: the frequency response, rigid vs soft (`jaxsus.frf.run_frf`).
5. Figs 11-15: passive, LQR and VIC (`run_compare`), once with the untuned VIC
   defaults and once with the tuned file `jaxsus/data/vic_tuned.json`, on the same roads.
6. The summary table: every number of the paper (docs/model.md section 8) beside
   ours, mean and 95 % interval over the Monte Carlo roads of stage 5.

`jaxsus/data/vic_tuned.json` is the output of `jaxsus tune` with its defaults (gradient
method, seed 0, ISO C at 20 m/s on soft sandy_loam_15, 64 fresh roads x 10 s per
step, 100 steps, constraints by augmented Lagrangian), copied from
`experiments/out/tune_defaults/vic/vic_tuned.json` (`experiments/tune_defaults.py`); it
was tuned on its own training keys, none of which the roads here use.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
from dataclasses import dataclass

import jax
import numpy as np

from .._data import PLATE_TEST_EXAMPLE, TUNED_VIC, data_path
from .._io import ensure_parent
from .._stats import mean_ci
from .._validate import JaxsusError

# Package data, installed with the code (a repository path would not exist in a wheel).
PLATE_DATA = data_path(PLATE_TEST_EXAMPLE)
TUNED_VIC_FILE = data_path(TUNED_VIC)
TUNED_VIC_PROVENANCE = (
    "`jaxsus tune` with its defaults: gradient method, seed 0, ISO C at 20 m/s on soft "
    "sandy_loam_15, 64 fresh training roads x 10 s per step, 100 steps, constraints by "
    "augmented Lagrangian (copied from experiments/out/tune_defaults/vic/vic_tuned.json, "
    "experiments/tune_defaults.py)")
ROAD_CLASS, SPEED = "C", 20.0  # the paper's scenario (docs/model.md section 7)
ISO_LINES = "ABCD"  # the class lines drawn on Fig 3
SWEEP_RANGES = {  # inside the VIC's admissible ranges (docs/model.md section 4): no clip ties
    "K_base": (1500.0, 28500.0), "M_base": (500.0, 2900.0), "C_base": (250.0, 7750.0)}
FIG_OF_PARAM = {"K_base": "Fig 7 (K_d)", "M_base": "Fig 8 (M_d)", "C_base": "Fig 9 (C_d)"}
REL_KEYS = ("rms_body_acc", "rms_susp_defl", "rms_tire_defl")
CONTROLLERS = ("passive", "lqr", "vic", "vic_tuned")
N_STAGES = 6


@dataclass(frozen=True)
class PaperSettings:
    """Sizes of one `jaxsus paper` run (roads, values, durations in s)."""

    name: str
    n_roads: int  # Monte Carlo roads of Figs 11-15 and the summary table
    duration: float
    sweep_values: int
    sweep_roads: int
    sweep_duration: float
    frf_simulated: bool  # the simulated H1 estimate beside the linearisation
    frf_roads: int
    frf_duration: float
    road_fig_roads: int  # Fig 3's Welch average
    road_fig_duration: float
    bootstrap: int  # Table 1's bootstrap resamples
    seed: int = 0


PRESETS = {
    "quick": PaperSettings("quick", n_roads=4, duration=2.0, sweep_values=3, sweep_roads=2,
                           sweep_duration=2.0, frf_simulated=False, frf_roads=1,
                           frf_duration=8.0, road_fig_roads=2, road_fig_duration=20.0,
                           bootstrap=20),
    "default": PaperSettings("default", n_roads=64, duration=10.0, sweep_values=9,
                             sweep_roads=16, sweep_duration=10.0, frf_simulated=True,
                             frf_roads=4, frf_duration=65.536, road_fig_roads=8,
                             road_fig_duration=60.0, bootstrap=200),
    "full": PaperSettings("full", n_roads=128, duration=10.0, sweep_values=11, sweep_roads=32,
                          sweep_duration=10.0, frf_simulated=True, frf_roads=8,
                          frf_duration=131.072, road_fig_roads=32, road_fig_duration=120.0,
                          bootstrap=1000),
}

FIGURES = {  # file -> what it shows (the report's figure list)
    "fig02_plate_identification.png": "Table 1 / Fig 2: pressure-sinkage data and WLS fit",
    "fig03_road.png": "Fig 3: ISO C road, time history and spatial PSD vs ISO lines A-D",
    "fig07_K_base.png": "Fig 7: K_base sweep, fixed impedance and adaptive",
    "fig08_M_base.png": "Fig 8: M_base sweep, fixed impedance and adaptive",
    "fig09_C_base.png": "Fig 9: C_base sweep, fixed impedance and adaptive",
    "fig10_frf.png": "Fig 10: road -> body acceleration response, rigid vs soft",
    "fig11_15_compare.png": "Figs 11-15: passive, LQR, untuned VIC (time histories, bars)",
    "fig11_15_compare_tuned.png": "Figs 11-15 with the tuned VIC (jaxsus/data/vic_tuned.json)",
    "fig13_15_rattle_power.png": "Figs 13b/15a: deflection vs the +-30 mm bound, power vs "
                                 "relative velocity (untuned and tuned VIC)",
}


def _log(msg: str, enabled: bool) -> None:
    if enabled:
        print(msg, file=sys.stderr, flush=True)


def check_out_dir(out: str) -> str:
    """Create `out` if missing and check that a file can be written there (before any work)."""
    try:
        os.makedirs(out, exist_ok=True)
        probe = os.path.join(out, ".jaxsus_write_test")
        with open(probe, "w"):
            pass
        os.remove(probe)
    except OSError as e:
        raise JaxsusError(f"cannot write to --out {out}: {e.strerror or e}") from None
    return out


def _mean_ci(x) -> dict:
    """Mean and 95 % Student-t interval of the mean over roads (`_stats.mean_ci`, as `jaxsus
    tune` and `jaxsus montecarlo` report); NaN interval for one road."""
    mean, lo, hi = mean_ci(x)
    return {"mean": mean, "ci95": [lo, hi]}


# --- stage 1: Table 1 / Fig 2 -----------------------------------------------------------

def _identification(s: PaperSettings, out: str) -> dict:
    from ..identification import format_table1, identify, plot_identification, read_plate_test

    test = read_plate_test(str(PLATE_DATA))
    res = identify(test, "wls", bootstrap=s.bootstrap, seed=s.seed)
    plot_identification(test, res, os.path.join(out, "fig02_plate_identification.png"),
                        title=f"Fig 2: plate-sinkage data ({PLATE_DATA.name}, synthetic) and WLS "
                              f"fit, n = {res.n:.3f}")
    ci = res.ci or {}
    return {"method": "wls", "n": res.n, "k_c": res.k_c, "k_phi": res.k_phi,
            "ci95": {k: list(map(float, ci[k])) for k in ("n", "k_c", "k_phi") if k in ci},
            "n_boot": s.bootstrap, "table1": format_table1(res), "source": str(PLATE_DATA.name)}


# --- stage 2: Fig 3 ---------------------------------------------------------------------

def _log_bins(n, G, per_decade: int = 20):
    """Welch bins averaged in log-spaced bands (display only: the raw bins are noisy)."""
    edges = np.floor(np.log10(n) * per_decade)
    keys, idx = np.unique(edges, return_inverse=True)
    cnt = np.bincount(idx)
    return (np.exp(np.bincount(idx, np.log(n)) / cnt), np.bincount(idx, G) / cnt)


def _road_figure(s: PaperSettings, out: str, dt: float) -> dict:
    """Time history of road 0 and the Welch spatial PSD G_d(n) = v S(f) at n = f / v."""
    from jax.scipy.signal import welch
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from .._road import ISO_CLASSES, N0, generate_roads, iso_road, n_steps_for

    n_steps = n_steps_for(s.road_fig_duration, dt)
    nperseg = min(n_steps, int(round(16.384 / dt)))  # 0.06 Hz bins: n down to 0.003 c/m
    fig = Figure(figsize=(11, 4.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax_t, ax_p = fig.subplots(1, 2)
    est = {}
    for gain, ls, col in (("iso", "-", "k"), ("paper", "--", "0.5")):
        road = iso_road(ROAD_CLASS, SPEED, gain=gain)
        z = generate_roads(s.seed, road, s.road_fig_roads, n_steps, dt)
        f, S = welch(z, fs=1.0 / dt, nperseg=nperseg)
        f, S = np.asarray(f)[1:], np.asarray(S).mean(axis=0)[1:]
        n, G = f / SPEED, SPEED * S
        nb, Gb = _log_bins(n[n <= 10.0], G[n <= 10.0])
        label = "ISO 8608 gain (ours)" if gain == "iso" else "paper's literal gain (2x PSD)"
        ax_p.loglog(nb, Gb, ls, color=col, lw=1.3, label=f"ISO C, {label}: Welch, "
                    f"{s.road_fig_roads} roads x {s.road_fig_duration:g} s")
        if gain == "iso":
            t = np.arange(n_steps) * dt
            ax_t.plot(t, 1e3 * np.asarray(z[0]), lw=0.8, color="tab:blue",
                      label=f"road 0, ISO C, {SPEED:g} m/s")
        band = (n >= 0.05) & (n <= 2.0)  # above f_min / v, below the PSD's noise floor
        est[gain] = float(np.exp(np.mean(np.log(G[band] * (n[band] / N0) ** 2))))
    nn = np.geomspace(0.003, 10.0, 50)
    for c, col in zip(ISO_LINES, ("tab:green", "tab:olive", "tab:orange", "tab:red")):
        ax_p.loglog(nn, ISO_CLASSES[c] * (nn / N0) ** -2.0, ":", color=col, lw=1.4,
                    label=f"ISO 8608 class {c}: G_d(n0) = {ISO_CLASSES[c] * 1e6:g}e-6 m$^3$")
    ax_t.set(xlabel="time t [s]", ylabel="road elevation z_r [mm]",
             title=f"Fig 3a: ISO {ROAD_CLASS} road at {SPEED:g} m/s (seed {s.seed})")
    ax_t.legend(loc="upper right")
    ax_p.set(xlabel="spatial frequency n [cycles/m]", ylabel="G_d(n) [m$^3$]",
             title="Fig 3b: spatial PSD vs ISO 8608 classes A-D")
    ax_p.grid(True, which="both", alpha=0.3)
    ax_p.legend(fontsize=7, loc="lower left")
    fig.savefig(ensure_parent(os.path.join(out, "fig03_road.png")), dpi=110)
    return {"class": ROAD_CLASS, "speed_m_s": SPEED, "class_G_d_n0_m3": ISO_CLASSES[ROAD_CLASS],
            "estimated_G_d_n0_m3": est["iso"], "estimated_G_d_n0_paper_gain_m3": est["paper"]}


# --- stage 3: Figs 7-9 ------------------------------------------------------------------

BARELY_PTS = 3.0  # points of % of passive: a smaller total change "barely changes"
SUBSTANTIAL_PTS = 5.0  # a larger fall is "substantial"
LEVEL = 0.3  # an end slope below this share of the steepest "levels off"


def _trend(y: np.ndarray, slope: np.ndarray) -> str:
    """Our curve in words, from the jvp slopes of the mean curve (signs, not noisy points)."""
    span = float(y.max() - y.min())
    ends = f"{y[0]:.1f} -> {y[-1]:.1f} %"
    if span < BARELY_PTS:
        return f"barely changes ({ends}, range {span:.1f} points)"
    if np.all(slope > 0):
        return f"rises monotonically ({ends})"
    if np.all(slope < 0):
        return f"falls monotonically ({ends})"
    i_min, i_max = int(np.argmin(y)), int(np.argmax(y))
    if 0 < i_min < len(y) - 1:
        return f"minimum {y[i_min]:.1f} % inside the range ({ends})"
    if 0 < i_max < len(y) - 1:
        return f"maximum {y[i_max]:.1f} % inside the range ({ends})"
    return f"{'rises' if y[-1] > y[0] else 'falls'} overall, slope changes sign ({ends})"


def _reproduces(paper: str, y: np.ndarray, slope: np.ndarray) -> bool:
    """Whether our mean curve shows the paper's trend (its words, made tests)."""
    steepest = float(np.max(np.abs(slope)))
    level = steepest > 0 and abs(float(slope[-1])) < LEVEL * steepest
    i_min = int(np.argmin(y))
    return {"barely changes": float(y.max() - y.min()) < BARELY_PTS,
            "rises then levels off": bool(y[-1] > y[0] and level),
            "falls substantially": bool(y[0] - y[-1] > SUBSTANTIAL_PTS),
            "rises monotonically": bool(np.all(slope > 0)),
            "falls monotonically": bool(np.all(slope < 0)),
            "has a minimum": bool(0 < i_min < len(y) - 1 and slope[0] < 0 < slope[-1]),
            }[paper]


def _sweeps(s: PaperSettings, out: str, soil, log: bool) -> dict:
    from .. import VIC, Model, generate_roads, iso_road, n_steps_for
    from ..sweep import plot_sweep, sweep
    from .numbers import PAPER_SWEEP_TRENDS

    model = Model(terrain=soil, controller=VIC())
    dt = float(model.dt)
    roads = generate_roads(s.seed, iso_road(ROAD_CLASS, SPEED), s.sweep_roads,
                           n_steps_for(s.sweep_duration, dt), dt)
    res = {}
    for k, (param, (lo, hi)) in enumerate(SWEEP_RANGES.items()):
        vals = np.linspace(lo, hi, s.sweep_values)
        runs, entry = [], {"values": vals.tolist(), "unit": "", "n_roads": s.sweep_roads,
                           "duration_s": s.sweep_duration}
        for fixed in (True, False):
            _log(f"      sweep {param} ({'fixed impedance' if fixed else 'adaptive'}): "
                 f"{vals.size} values x {s.sweep_roads} roads", log)
            r = sweep(model, roads, param, vals, fixed=fixed)
            label = "fixed impedance" if fixed else "adaptive (default gains)"
            runs.append((label, r))
            mode = {}
            for name in ("rms_body_acc", "rms_susp_defl"):
                y = 100 * r.relative(name).mean(axis=1)
                sl = 100 * r.relative_gradient(name).mean(axis=1)
                mode[f"relative_{name}"] = (y / 100).tolist()
                mode[f"slope_relative_{name}_per_unit"] = (sl / 100).tolist()
                mode[f"trend_{name}"] = _trend(y, sl)
                mode[f"reproduces_paper_{name}"] = _reproduces(
                    PAPER_SWEEP_TRENDS[(param, name)], y, sl)
            entry["fixed_impedance" if fixed else "adaptive"] = mode
            entry["unit"] = r.unit
        plot_sweep(runs, os.path.join(out, f"fig{7 + k:02d}_{param}.png"), title=(
            f"{FIG_OF_PARAM[param]}: {param} swept, ISO {ROAD_CLASS} {SPEED:g} m/s, {soil.name}, "
            f"{s.sweep_roads} roads x {s.sweep_duration:g} s (mean, 5-95 % band, jvp tangents)"))
        res[param] = entry
    return res


# --- stage 4: Fig 10 --------------------------------------------------------------------

def _frf(s: PaperSettings, out: str, soil) -> dict:
    from .. import Model, Rigid
    from ..frf import body_and_wheel_peaks, frf_table, plot_frf, run_frf, simulated_near
    from .numbers import PAPER_FREQUENCY

    models = {"rigid": Model(terrain=Rigid(), contact="exact"),
              "soft": Model(terrain=soil, contact="exact")}
    result = run_frf(models, simulate_estimate=s.frf_simulated, seed=s.seed,
                     n_roads=s.frf_roads, duration=s.frf_duration)
    plot_frf(result, os.path.join(out, "fig10_frf.png"), reference=PAPER_FREQUENCY)
    hz, db, sim_db = {}, {}, {}
    for terr, e in result.items():
        pk = body_and_wheel_peaks(e)
        hz[terr] = [pk[k][0] if pk[k] else None for k in ("body", "wheel")]
        db[terr] = [pk[k][1] if pk[k] else None for k in ("body", "wheel")]
        sim_db[terr] = [None if (pk[k] is None or e["sim"] is None) else
                        simulated_near(e, pk[k][0]) for k in ("body", "wheel")]
    return {"resonance_hz": hz, "resonance_db": db, "simulated_db_at_peaks": sim_db,
            "k_eq_n_per_m": {t: float(e["lin"].k_eq) for t, e in result.items()},
            "table": frf_table(result, reference=PAPER_FREQUENCY), "simulated": s.frf_simulated}


# --- stage 5: Figs 11-15 and the Monte Carlo ---------------------------------------------

def _with_vic(result: dict, vic, soil, label: str) -> dict:
    """`result` of `run_compare` with its VIC rows rerun under `vic` on the same roads (the
    seed's roads are regenerated; passive and LQR do not depend on the VIC)."""
    from .. import Actuator, Model, Rigid, Vehicle, generate_roads, iso_road, n_steps_for, simulate

    cfg = result["config"]
    dt = cfg["dt_s"]
    roads = generate_roads(cfg["seed"], iso_road(cfg["road_class"], cfg["speed_m_s"]),
                           cfg["n_roads"], n_steps_for(cfg["duration_s"], dt), dt)
    out = {"metrics": {t: dict(m) for t, m in result["metrics"].items()},
           "traj": {t: dict(m) for t, m in result["traj"].items()},
           "t": result["t"], "config": dict(cfg)}
    # plot_compare titles its figure with config["soil"]: name the tuned VIC there too.
    out["config"]["soil"] = f"{cfg['soil']}, VIC {label}"
    for terr in ("rigid", "soft"):
        model = Model(vehicle=Vehicle(), terrain=Rigid() if terr == "rigid" else soil,
                      controller=vic, dt=dt, actuator=Actuator(**cfg["actuator"]))
        out["metrics"][terr]["vic"] = simulate(model, roads).metrics.as_dict()
        one = simulate(model, roads[0], trajectory=True)
        out["traj"][terr]["vic"] = jax.tree.map(np.asarray, one.trajectory)
    return out


def _rattle_power_figure(res: dict, tuned: dict, path: str) -> None:
    """Deflection histories against the paper's +-30 mm bound, and power against relative
    velocity (the paper's Figs 13b and 15a), untuned and tuned VIC, road 0, soft soil."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from .numbers import PAPER_PEAK_SUSP_DEFL_BOUND_M
    from .plots import COLORS, LABELS

    t = res["t"]
    sel = t <= 5.0
    traj = {**res["traj"]["soft"], "vic_tuned": tuned["traj"]["soft"]["vic"]}
    colors = {**COLORS, "vic_tuned": "tab:purple"}
    labels = {**LABELS, "vic": "VIC (untuned)", "vic_tuned": "VIC (tuned)"}
    fig = Figure(figsize=(12, 5.2), layout="constrained")
    FigureCanvasAgg(fig)
    ax_d, ax_p = fig.subplots(1, 2)
    for c in CONTROLLERS:
        o = traj[c]
        ax_d.plot(t[sel], 1e3 * (o.z_s - o.z_u)[sel], color=colors[c], lw=0.8, label=labels[c])
        if c != "passive":
            ax_p.plot(o.v_s - o.v_u, o.F * (o.v_s - o.v_u), ".", ms=1.5, alpha=0.4,
                      color=colors[c], label=labels[c])
    b = 1e3 * PAPER_PEAK_SUSP_DEFL_BOUND_M
    for sgn in (1, -1):
        ax_d.axhline(sgn * b, color="k", ls="--", lw=0.9,
                     label=f"paper: +-{b:.0f} mm (all peaks within)" if sgn > 0 else None)
    ax_d.set(xlabel="time t [s]", ylabel="suspension deflection z_s - z_u [mm]",
             title="Soft soil: rattle space, road 0 (cf. Fig 13b)")
    ax_d.legend(fontsize=7.5, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.14))
    ax_p.axhline(0, color="0.5", lw=0.7)
    ax_p.set(xlabel="relative velocity v_s - v_u [m/s]", ylabel="power F (v_s - v_u) [W]",
             title=f"Soft soil: power vs relative velocity, road 0, {t[-1] + t[1]:g} s "
                   "(cf. Fig 15a)")
    ax_p.legend(fontsize=7.5, markerscale=6, ncol=3, loc="upper center",
                bbox_to_anchor=(0.5, -0.14))
    fig.savefig(ensure_parent(path), dpi=110)


def _monte_carlo(res: dict, tuned: dict) -> dict:
    """Per terrain and controller: every metric's mean and interval, and the per-road
    ratio to passive (mean and interval), over the Monte Carlo roads."""
    out = {}
    for terr in ("rigid", "soft"):
        by = {**res["metrics"][terr], "vic_tuned": tuned["metrics"][terr]["vic"]}
        p = by["passive"]
        out[terr] = {}
        for c in CONTROLLERS:
            m = by[c]
            d = {k: _mean_ci(v) for k, v in m.items()}
            for k in m:
                if np.all(np.asarray(p[k]) > 0):
                    d[k]["relative_to_passive"] = _mean_ci(np.asarray(m[k]) / np.asarray(p[k]))
            d["max_peak_susp_defl_m"] = float(np.max(m["peak_susp_defl"]))
            out[terr][c] = d
        if terr == "soft":
            out["peaks_soft"] = {c: np.asarray(by[c]["peak_susp_defl"]).tolist()
                                 for c in CONTROLLERS}
        lqr_p = np.asarray(by["lqr"]["mean_abs_power"])
        for c in ("vic", "vic_tuned"):
            out[terr][c]["power_relative_to_lqr"] = _mean_ci(
                np.asarray(by[c]["mean_abs_power"]) / lqr_p)
    return out


# --- stage 6: the summary table ----------------------------------------------------------

def _fmt(x: dict, pct: bool = True, unit: str = "") -> str:
    f = 100.0 if pct else 1.0
    u = " %" if pct else unit
    lo, hi = x["ci95"]
    if math.isnan(lo):
        return f"{f * x['mean']:.1f}{u}"
    return f"{f * x['mean']:.1f}{u} [{f * lo:.1f}, {f * hi:.1f}]"


def summary_rows(mc: dict, frf: dict, ident: dict) -> list[dict]:
    """The paper's numbers (docs/model.md section 8) beside ours: rows of `quantity`,
    `paper`, `ours` (untuned VIC / LQR), `tuned` (the tuned VIC, or '-'), `why`."""
    from .._soil import DEFAULT_SOIL, get_soil
    from ..controllers import PAPER_WEIGHTS
    from .numbers import (PAPER_FREQUENCY as PF, PAPER_MEAN_POWER_W as PW,
                          PAPER_PEAK_SUSP_DEFL_BOUND_M as PB, PAPER_RELATIVE_TO_PASSIVE as PR,
                          PAPER_SOIL_N)

    soft = mc["soft"]
    mc_raw = mc["peaks_soft"]
    rel = {c: {k: soft[c][k]["relative_to_passive"] for k in REL_KEYS} for c in CONTROLLERS}
    rows = []

    def row(q, paper, ours, tuned, why):
        rows.append({"quantity": q, "paper": paper, "ours": ours, "tuned": tuned, "why": why})

    lqr_weights = (f"The paper's LQR weights {PAPER_WEIGHTS} are applied to our vehicle, "
                   "whose masses and stiffnesses (its Table 4 is missing) are our documented "
                   "defaults, so the same weights buy a different trade-off")
    row("RMS body acc., LQR / passive", f"{100 * PR['rms_body_acc']['lqr']:.1f} %",
        _fmt(rel["lqr"]["rms_body_acc"]), "-", lqr_weights + ".")
    row("RMS body acc., VIC / passive", f"{100 * PR['rms_body_acc']['vic']:.1f} %",
        _fmt(rel["vic"]["rms_body_acc"]), _fmt(rel["vic_tuned"]["rms_body_acc"]),
        "The paper gives no VIC gains and no admissible ranges (its Table 3 is missing): the "
        "untuned row uses our documented defaults, the tuned row minimises our own comfort "
        f"loss under rattle-space and road-holding penalties, neither aimed at "
        f"{100 * PR['rms_body_acc']['vic']:.1f} %.")
    row("RMS susp. defl., VIC / passive", f"{100 * PR['rms_susp_defl']['vic']:.1f} %",
        _fmt(rel["vic"]["rms_susp_defl"]), _fmt(rel["vic_tuned"]["rms_susp_defl"]),
        "K_d acts on the body's absolute displacement, so the deflection follows the road's "
        "low-frequency content, set by the road scaling and cut-off the paper does not state "
        "(its Table 2 is missing), and by gains we do not have.")
    def peak(c):
        return (f"{1e3 * soft[c]['max_peak_susp_defl_m']:.1f} (mean of road peaks "
                f"{1e3 * soft[c]['peak_susp_defl']['mean']:.1f})")
    n_over = ", ".join(f"{c} {int(np.sum(np.asarray(mc_raw[c]) > PB))}" for c in CONTROLLERS)
    row("peak susp. defl. over roads [mm]: largest (mean of road peaks)",
        f"within +-{1e3 * PB:.0f} (all three)",
        "; ".join(f"{c} {peak(c)}" for c in ("passive", "lqr", "vic")), peak("vic_tuned"),
        f"Roads over {1e3 * PB:.0f} mm: {n_over} of {len(mc_raw['passive'])}. Our ISO 8608 gain "
        "has half the PSD of the paper's literal formula, which would make the paper's peaks "
        "larger than ours, not smaller; a peak is an extreme that grows with the number and "
        "length of records and depends on the suspension of a vehicle we had to choose "
        "(Table 4).")
    row("RMS tire defl., LQR / passive", f"{100 * PR['rms_tire_defl']['lqr']:.1f} %",
        _fmt(rel["lqr"]["rms_tire_defl"]), "-", lqr_weights + " (road holding included).")
    row("RMS tire defl., VIC / passive", f"{100 * PR['rms_tire_defl']['vic']:.1f} %",
        _fmt(rel["vic"]["rms_tire_defl"]), _fmt(rel["vic_tuned"]["rms_tire_defl"]),
        "Tire deflection lives in the wheel-hop band, which an impedance acting on the body "
        "changes little, so both models stay near 100 %; the rest of the gap is the missing "
        "VIC gains and soil (Tables 1 and 3).")
    pw = {c: soft[c]["mean_abs_power"] for c in ("lqr", "vic", "vic_tuned")}
    row("mean actuator power, LQR [W]", f"{PW['lqr']:.1f}", _fmt(pw["lqr"], False, " W"), "-",
        f"The paper's literal road gain doubles the PSD, which would double a linear "
        f"controller's power, not cut it: the gap is its LQR weights on our vehicle (a far "
        f"firmer body control here, {100 * rel['lqr']['rms_body_acc']['mean']:.0f} % body "
        f"acceleration against its {100 * PR['rms_body_acc']['lqr']:.1f} %) and a mean power "
        "the paper does not define (ours is the mean of |F (v_s - v_u)|).")
    row("mean actuator power, VIC [W]", f"{PW['vic']:.1f}", _fmt(pw["vic"], False, " W"),
        _fmt(pw["vic_tuned"], False, " W"),
        "As for LQR, plus the VIC's unknown gains: a stiffer or more damped impedance "
        "(the tuned file) pushes harder on the body and spends more power.")
    row("VIC power / LQR power",
        f"{100 * PW['vic'] / PW['lqr']:.1f} % ({100 * (1 - PW['vic'] / PW['lqr']):.1f} % less)",
        _fmt(soft["vic"]["power_relative_to_lqr"]),
        _fmt(soft["vic_tuned"]["power_relative_to_lqr"]),
        "A ratio of two controllers whose gains both differ from the paper's (its LQR weights "
        "on our car; our VIC defaults or our tuning), so road scaling cancels but the gains do "
        "not.")
    hz, db = frf["resonance_hz"], frf["resonance_db"]

    def num(x, f="{:.2f}"):
        return "none" if x is None else f.format(x)
    row("body resonance, rigid road [Hz]", f"~{PF['body_resonance_hz']:g}", num(hz["rigid"][0]),
        "-", "Set by m_s, k_s and the tire of our default vehicle (Table 4 missing); the "
        "linearisation is exact for the passive car, so no interval (no road enters).")
    row("wheel-hop resonance, rigid road [Hz]", f"~{PF['wheel_hop_hz']:g}", num(hz["rigid"][1]),
        "-", "sqrt((k_s + k_t) / m_u) / 2 pi of our default wheel and tire (Table 4 missing).")
    row("wheel-hop peak, rigid road [dB re 1 s^-2]", f"~{PF['wheel_hop_peak_db_rigid']:g}",
        num(db["rigid"][1], "{:.1f}"), "-",
        "The peak height depends on the wheel's damping ratio, c_s / (2 sqrt((k_s + k_t) m_u)), "
        "of a vehicle we had to choose.")
    row("wheel-hop peak, soft soil [dB re 1 s^-2]", f"~{PF['wheel_hop_peak_db_soft']:g}",
        num(db["soft"][1], "{:.1f}"), "-",
        "The soil's tangent stiffness in series with the tire lowers k_eq; how far depends on "
        f"the identified soil of Table 1 (missing: only n = {PAPER_SOIL_N:g} survives) versus "
        "our default soil.")
    shift = [None if (a is None or b is None) else b - a for a, b in zip(hz["rigid"], hz["soft"])]
    row("soft soil shifts both resonances", "lower (both)",
        "body " + num(shift[0], "{:+.2f} Hz") + ", wheel " + num(shift[1], "{:+.2f} Hz"), "-",
        "Reproduced in sign by construction (a softer series spring lowers both modes); the "
        "size depends on the soil, which the paper's Table 1 would give.")
    ci = ident["ci95"].get("n")
    n_txt = f"{ident['n']:.3f}" + (f" [{ci[0]:.3f}, {ci[1]:.3f}]" if ci else "")
    row("Bekker exponent n (plate tests, WLS)", f"{PAPER_SOIL_N:g}", n_txt, "-",
        f"The shipped plate data are synthetic, drawn from our default soil {DEFAULT_SOIL} "
        f"(n = {get_soil(DEFAULT_SOIL).n:g}), because the paper's measurements (Table 1) are "
        "missing; the interval is the bootstrap's.")
    return rows


def summary_markdown(rows: list[dict]) -> str:
    lines = ["| quantity | paper | ours: LQR / untuned VIC (mean [95 % CI]) | ours: tuned VIC | "
             "why they differ |", "|---|---|---|---|---|"]
    lines += [f"| {r['quantity']} | {r['paper']} | {r['ours']} | {r['tuned']} | {r['why']} |"
              for r in rows]
    return "\n".join(lines)


# --- the run ----------------------------------------------------------------------------

def run_paper(out: str, preset: str = "default", *, progress: bool = True) -> dict:
    """Run every stage with the sizes of `PRESETS[preset]`; write the PNGs of `FIGURES`,
    `report.md` and `results.json` under `out`. Returns the results.json object.

    Progress lines go to stderr when `progress`. Roads are ISO C at 20 m/s from
    `generate_roads(seed, ...)` (seed 0), the soil is the default (docs/model.md section 7).
    """
    from .. import VIC, get_soil
    from .._model import DEFAULT_DT
    from .._soil import DEFAULT_SOIL
    from .compare import compare_table, run_compare
    from .plots import plot_compare

    if preset not in PRESETS:
        raise JaxsusError(f"preset must be one of {', '.join(PRESETS)}, got {preset!r}")
    s = PRESETS[preset]
    check_out_dir(out)
    if not TUNED_VIC_FILE.exists():
        raise JaxsusError(f"tuned VIC file missing: {TUNED_VIC_FILE}")
    if not PLATE_DATA.exists():
        raise JaxsusError(f"plate data missing: {PLATE_DATA}")
    soil = get_soil(DEFAULT_SOIL)
    tuned_vic = VIC.from_json(str(TUNED_VIC_FILE))
    t_all = time.perf_counter()
    times = {}

    def stage(i, name):
        _log(f"[{i}/{N_STAGES}] {name} ({time.perf_counter() - t_all:.0f} s so far)", progress)
        return time.perf_counter()

    t0 = stage(1, "Table 1 / Fig 2: plate identification")
    ident = _identification(s, out)
    times["identification"] = time.perf_counter() - t0

    t0 = stage(2, "Fig 3: ISO road and its PSD")
    road = _road_figure(s, out, DEFAULT_DT)
    times["road"] = time.perf_counter() - t0

    t0 = stage(3, f"Figs 7-9: sweeps of {', '.join(SWEEP_RANGES)} "
                  f"({s.sweep_values} values x {s.sweep_roads} roads x {s.sweep_duration:g} s)")
    sens = _sweeps(s, out, soil, progress)
    times["sweeps"] = time.perf_counter() - t0

    sim = (f"simulated H1 {s.frf_roads} roads x {s.frf_duration:g} s" if s.frf_simulated
           else "linearisation only")
    t0 = stage(4, f"Fig 10: frequency response, rigid vs soft ({sim})")
    frf = _frf(s, out, soil)
    times["frf"] = time.perf_counter() - t0

    t0 = stage(5, f"Figs 11-15: passive, LQR, VIC untuned and tuned ({s.n_roads} roads x "
                  f"{s.duration:g} s, rigid and soft)")
    res = run_compare(n_roads=s.n_roads, duration=s.duration, seed=s.seed, soil=soil,
                      vic=VIC(), progress=False)
    tuned = _with_vic(res, tuned_vic, soil, f"tuned ({TUNED_VIC_FILE.name})")
    plot_compare(res, os.path.join(out, "fig11_15_compare.png"))
    plot_compare(tuned, os.path.join(out, "fig11_15_compare_tuned.png"))
    _rattle_power_figure(res, tuned, os.path.join(out, "fig13_15_rattle_power.png"))
    mc = _monte_carlo(res, tuned)
    times["compare"] = time.perf_counter() - t0

    t0 = stage(6, "summary table, report.md, results.json")
    rows = summary_rows(mc, frf, ident)
    soft = mc["soft"]
    results = {
        "preset": s.name, "settings": dataclasses.asdict(s),
        "scenario": {"road_class": ROAD_CLASS, "speed_m_s": SPEED, "soil": soil.name,
                     "terrain_of_relative_metrics": "soft", "seed": s.seed,
                     "tuned_vic_file": f"jaxsus/data/{TUNED_VIC_FILE.name}",
                     # where this run read them: the installed package's own copies
                     "data_files": {"plate_test": str(PLATE_DATA),
                                    "tuned_vic": str(TUNED_VIC_FILE)},
                     "tuned_vic_provenance": TUNED_VIC_PROVENANCE,
                     "interval": "95 % Student-t interval of the mean over roads, "
                                 "t_0.975(n - 1) sd / sqrt(n)"},
        **{f"relative_{k}": {c: soft[c][k]["relative_to_passive"]["mean"] for c in CONTROLLERS}
           for k in REL_KEYS},
        "mean_abs_power_w": {c: soft[c]["mean_abs_power"]["mean"] for c in CONTROLLERS},
        "resonance_hz": frf["resonance_hz"], "resonance_db": frf["resonance_db"],
        "sensitivity": sens,
        "monte_carlo": mc,
        "frf": {k: v for k, v in frf.items() if k != "table"},
        "identification": {k: v for k, v in ident.items() if k != "table1"},
        "road": road, "summary": rows,
        "figures": sorted(FIGURES),
    }
    times["summary"] = time.perf_counter() - t0
    results["wall_s"] = {**times, "total": time.perf_counter() - t_all}
    with open(os.path.join(out, "results.json"), "w") as fh:
        json.dump(results, fh, indent=1)
    with open(os.path.join(out, "report.md"), "w") as fh:
        fh.write(_report_md(results, ident, frf, res, tuned, compare_table))
    _log(f"done in {results['wall_s']['total']:.0f} s", progress)
    return results


def _report_md(r: dict, ident: dict, frf: dict, res: dict, tuned: dict, compare_table) -> str:
    from .numbers import PAPER_SWEEP_TRENDS

    s = r["settings"]
    dev = jax.local_devices()
    md = [f"# jaxsus paper ({r['preset']} run)", "",
          f"ISO {ROAD_CLASS} at {SPEED:g} m/s on {r['scenario']['soil']} (soft) and rigid "
          f"ground; Monte Carlo {s['n_roads']} roads x {s['duration']:g} s (seed {s['seed']}, "
          f"`generate_roads`; no key of `jaxsus tune`'s training). Wall time "
          f"{r['wall_s']['total']:.0f} s on {len(dev)} {dev[0].platform.upper()} device(s).", "",
          "The paper's vehicle, soil, road classes and VIC ranges (its Tables 1-4) are missing "
          "and it gives no VIC gains: every number here comes from jaxsus's documented "
          "defaults (docs/model.md sections 4 and 7), never tuned to the paper's numbers.", "",
          f"The tuned VIC is `{r['scenario']['tuned_vic_file']}`: "
          f"{r['scenario']['tuned_vic_provenance']}.", "",
          "## Summary: the paper's numbers beside ours", "",
          "Soft soil, relative to the passive car on the same roads (mean of per-road ratios); "
          "brackets: 95 % interval of the mean over the Monte Carlo roads (Student t, "
          "t_0.975(n - 1) sd / sqrt(n)).",
          "", summary_markdown(r["summary"]), "",
          "## Table 1 (identification of the shipped plate data)", "", "```",
          ident["table1"], "```", "",
          "## Figs 7-9: trends of the sweeps (soft soil, relative to passive)", "",
          f"{s['sweep_values']} values x {s['sweep_roads']} roads x {s['sweep_duration']:g} s; "
          f"words from the jvp slope of the mean curve ('barely': range < {BARELY_PTS:g} "
          f"points; 'substantially': a fall > {SUBSTANTIAL_PTS:g} points; 'levels off': the "
          f"last slope < {LEVEL:g} x the steepest).", "",
          "| figure | metric | paper (fixed impedance) | ours, fixed impedance | reproduced | "
          "ours, adaptive | reproduced |", "|---|---|---|---|---|---|---|"]
    for param, e in r["sensitivity"].items():
        for name, word in (("rms_body_acc", "acceleration"), ("rms_susp_defl", "deflection")):
            cells = [f"{e[m]['trend_' + name]} | "
                     f"{'yes' if e[m]['reproduces_paper_' + name] else 'no'}"
                     for m in ("fixed_impedance", "adaptive")]
            md.append(f"| {FIG_OF_PARAM[param]} | {word} | {PAPER_SWEEP_TRENDS[(param, name)]} | "
                      + " | ".join(cells) + " |")
    md += ["", "Where the K_d deflection trend differs: K_d multiplies the body's displacement "
           "from its static position (a sky spring), so over the admissible range [0, 30000] "
           "N/m the deflection keeps rising with the road's slow elevation; it levels off only "
           "for K_d several times k_s (experiments/paper_sweeps.py widens the range). With the "
           "adaptation on, K_d = K_base + alpha d reaches the top of K_range for the larger "
           "K_base, so the adaptive curve's levelling there is that clip, not the paper's "
           "plateau. The paper's ranges (Table 3) and road cut-off are missing.", "",
           "## Fig 3: road", "",
           f"ISO {ROAD_CLASS} has G_d(n0) = {r['road']['class_G_d_n0_m3']:.3g} m^3; the Welch "
           f"estimate of our roads over 0.05-2 cycles/m gives "
           f"{r['road']['estimated_G_d_n0_m3']:.3g} m^3 (the paper's literal gain: "
           f"{r['road']['estimated_G_d_n0_paper_gain_m3']:.3g} m^3, twice the class value).", "",
           "## Fig 10: resonances", "",
           "Linearisation about the static equilibrium (exact contact; the soil's tangent "
           "stiffness in series with the tire)" + (", with the simulated H1 estimate at each "
                                                   "peak" if frf["simulated"] else "") + ".",
           "", "```", frf["table"], "```", "",
           "## Figs 11-15: `jaxsus compare` tables", "", "Untuned VIC defaults:", "", "```",
           compare_table(res), "```", "", "Tuned VIC (jaxsus/data/vic_tuned.json):", "", "```",
           compare_table(tuned), "```", "", "## Figures", ""]
    md += [f"- `{f}`: {d}" for f, d in FIGURES.items()]
    md += ["", "## Wall time per stage (s)", "",
           ", ".join(f"{k} {v:.0f}" for k, v in r["wall_s"].items()), ""]
    return "\n".join(md)
