"""The paper's Figs 7-9: sweeps of K_base, M_base and C_base, fixed impedance and adaptive.

Fixed impedance is the paper's setting: every adaptation gain (alpha, beta, gamma,
lambda, epsilon) 0, so K_d, M_d, C_d are the base values. The same sweeps are
repeated with the adaptation laws on (the untuned default gains of
docs/model.md section 4). ISO C, 20 m/s, sandy loam 15 %, the default vehicle;
each value x road runs in one compiled `jaxsus.sweep.sweep` batch whose jvp gives
the slope of every curve, which classifies the trends below (signs of the
derivative, not differences of noisy points).

    python experiments/paper_sweeps.py [--n-roads 32] [--duration 10] [--out experiments/out]

Writes sweeps_K_base.png, sweeps_M_base.png, sweeps_C_base.png, sweeps_table.md and
sweeps_results.json. About a minute on 2 CPU cores.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import jaxsus  # noqa: E402

jaxsus.configure()  # as the CLI: float64, one XLA device per core (before any computation)

import jaxsus as js  # noqa: E402
from jaxsus.cli._args import describe_devices  # noqa: E402
from jaxsus.sweep import PARAM_UNITS, plot_sweep, sweep  # noqa: E402

SEED = 0
# Inside the admissible ranges of docs/model.md section 4 (K_range [0, 30000], M_range
# [m_s, 3000], C_range [0, 8000]): on a bound, clip makes the derivative one-sided.
VALUES = {"K_base": np.linspace(1500.0, 28500.0, 10),
          "M_base": np.linspace(500.0, 2900.0, 9),
          "C_base": np.linspace(250.0, 7750.0, 11)}
# Past the default K_range, to see where the deflection levels off (the wheel lifts off
# the ground beyond about 4e5 N/m: not a suspension any more).
WIDE_K = np.linspace(1e4, 2.5e5, 9)
WIDE_K_MAX = 3e5  # N/m: the widened K_range's top, above every value (no clip tie)
FIG = {"K_base": "Fig 7 (K_d)", "M_base": "Fig 8 (M_d)", "C_base": "Fig 9 (C_d)"}
METRICS = {"rms_body_acc": "acceleration", "rms_susp_defl": "deflection"}
# The paper's text (sec. 4): the trend of each fixed-impedance curve.
PAPER = {("K_base", "rms_body_acc"): "barely changes",
         ("K_base", "rms_susp_defl"): "rises then levels off",
         ("M_base", "rms_body_acc"): "falls substantially",
         ("M_base", "rms_susp_defl"): "rises monotonically",
         ("C_base", "rms_body_acc"): "falls monotonically",
         ("C_base", "rms_susp_defl"): "has a minimum"}
NOTES = [
    "- Fig 7, deflection, fixed impedance: K_d multiplies x_e = z_s - z_s0, the body's "
    "displacement from its static position in space (a 'sky spring'), not a deflection. "
    "The ISO road (f_min = 0.01 Hz) carries most of its elevation at very low frequency "
    "(several cm over 10 s, against a passive RMS deflection near 1 cm), and a sky spring "
    "makes the suspension absorb that slow elevation: over the default K_range [0, 30000] "
    "N/m (below k_s = 40 kN/m) the deflection still rises almost linearly. It levels off "
    "only once K_d is several times k_s, as the deflection approaches the road's own "
    "elevation (the widened sweep, sweeps_K_base_wide.png). The paper's ranges (its "
    "Table 3) and road cut-off are missing, so where its plateau starts cannot be "
    "compared.",
    "- Fig 7, acceleration, adaptive: K_d = K_base + alpha d with alpha = 1e5 N/m^2 "
    "reaches the top of K_range for the larger K_base, so the adaptive curves also show "
    "the clip (the deflection's apparent levelling there is the clip at 30000 N/m). The "
    "paper's Figs 7-9 are the fixed-impedance setting; the adaptive rows are ours.",
    "- Fig 8 and Fig 9 reproduce the paper's words in both modes: M_d lowers the body's "
    "apparent natural frequency (acceleration falls, deflection rises); C_d is a skyhook "
    "damper on the body (acceleration falls; deflection first falls as the body resonance "
    "is damped, then rises as the body is held still against the road).",
]
BARELY = 3.0  # % of passive: a smaller total change "barely changes"
SUBSTANTIAL = 5.0  # % of passive: a larger fall is "substantial"
LEVEL = 0.3  # end slope below this share of the steepest: "levels off"


def curve(res, name):
    """Mean over roads of metric / passive (%) and its jvp slope (% per unit)."""
    return (100 * res.relative(name).mean(axis=1),
            100 * res.relative_gradient(name).mean(axis=1))


def describe(x, y, s) -> tuple[str, dict]:
    """Our trend in words, and the tests each paper trend needs."""
    span = float(y.max() - y.min())
    up, down = bool(np.all(s > 0)), bool(np.all(s < 0))
    i_min = int(np.argmin(y))
    interior_min = 0 < i_min < len(y) - 1 and s[0] < 0 < s[-1]
    steepest = float(np.max(np.abs(s)))
    level = steepest > 0 and abs(float(s[-1])) < LEVEL * steepest
    tests = {
        "barely changes": span < BARELY,
        "rises then levels off": bool(y[-1] > y[0] and np.all(s[len(s) // 2:] > -LEVEL
                                      * steepest) and level),
        "falls substantially": bool(y[0] - y[-1] > SUBSTANTIAL),
        "rises monotonically": up,
        "falls monotonically": down,
        "has a minimum": bool(interior_min),
    }
    if span < BARELY:
        words = f"barely changes (range {span:.1f} points)"
    elif up:
        words = f"rises monotonically ({y[0]:.1f} -> {y[-1]:.1f} %)"
    elif down:
        words = f"falls monotonically ({y[0]:.1f} -> {y[-1]:.1f} %)"
    elif interior_min:
        words = f"minimum {y[i_min]:.1f} % at {x[i_min]:g} ({y[0]:.1f} / {y[-1]:.1f} % at ends)"
    else:
        i_max = int(np.argmax(y))
        words = f"non-monotonic: {y[0]:.1f} -> max {y[i_max]:.1f} at {x[i_max]:g} -> {y[-1]:.1f} %"
    if level and (up or down) and span >= BARELY:
        words += f", levels off (end slope {100 * abs(s[-1]) / steepest:.0f} % of the steepest)"
    return words, tests


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-roads", type=int, default=32)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "out"))
    a = ap.parse_args()
    t0 = time.perf_counter()
    soil = js.get_soil("sandy_loam_15")
    model = js.Model(terrain=soil, controller=js.VIC())
    dt = float(model.dt)
    roads = js.generate_roads(SEED, js.iso_road("C", 20.0), a.n_roads,
                              js.n_steps_for(a.duration, dt), dt)
    results, rows, table = {}, [], {}
    for param, vals in VALUES.items():
        runs = []
        for fixed in (True, False):
            res = sweep(model, roads, param, vals, fixed=fixed, progress=True)
            label = "fixed impedance" if fixed else "adaptive (default gains)"
            runs.append((label, res))
            for name in METRICS:
                y, s = curve(res, name)
                words, tests = describe(vals, y, s)
                results.setdefault(param, {}).setdefault(label, {})[name] = {
                    "values": vals.tolist(), "mean_relative_pct": y.tolist(),
                    "slope_pct_per_unit": s.tolist(),
                    "p05_pct": np.percentile(100 * res.relative(name), 5, axis=1).tolist(),
                    "p95_pct": np.percentile(100 * res.relative(name), 95, axis=1).tolist(),
                    "trend": words}
                paper = PAPER[(param, name)]
                rows.append((FIG[param], METRICS[name], label, paper, words,
                             "yes" if tests[paper] else "no"))
                table[(param, label, name)] = (y, s)
        path = os.path.join(a.out, f"sweeps_{param}.png")
        plot_sweep(runs, path, title=(
            f"{FIG[param]}: {param} swept, ISO C 20 m/s, {soil.name}, {a.n_roads} roads x "
            f"{a.duration:g} s (jaxsus; mean, 5-95 % band, jvp tangents)"))
        print(f"wrote {path}")

    # K_d past its admissible range: does the deflection level off once K_d >> k_s?
    wide = js.Model(terrain=soil, controller=js.VIC(K_range=(0.0, WIDE_K_MAX)))
    res = sweep(wide, roads, "K_base", WIDE_K, fixed=True, progress=True)
    y, s = curve(res, "rms_susp_defl")
    wide_words, wide_tests = describe(WIDE_K, y, s)
    results["K_base_wide"] = {"values": WIDE_K.tolist(), "K_range": [0.0, WIDE_K_MAX],
                              "mean_relative_pct": y.tolist(), "slope_pct_per_unit": s.tolist(),
                              "trend": wide_words}
    rows.append((FIG["K_base"], "deflection", "fixed, K_range widened to "
                 f"[0, {WIDE_K_MAX:g}]", PAPER[("K_base", "rms_susp_defl")], wide_words,
                 "yes" if wide_tests[PAPER[("K_base", "rms_susp_defl")]] else "no"))
    path = os.path.join(a.out, "sweeps_K_base_wide.png")
    plot_sweep([("fixed impedance, K_range widened", res)], path, title=(
        f"Fig 7 extended: K_base past its default range [0, 30000] N/m, ISO C 20 m/s, "
        f"{soil.name}, {a.n_roads} roads x {a.duration:g} s"))
    print(f"wrote {path}")
    elapsed = time.perf_counter() - t0

    md = [f"# Figs 7-9: impedance sweeps (`python experiments/paper_sweeps.py`, "
          f"{elapsed:.0f} s on {describe_devices()})", "",
          f"ISO C, 20 m/s, {soil.name}, default vehicle, {a.n_roads} roads x {a.duration:g} s "
          f"(seed {SEED}); values relative to the passive car on the same roads, mean over "
          f"roads. Trend words use the jvp slope of the mean curve (monotone: every slope of "
          f"one sign; 'barely': range < {BARELY:g} points; 'substantial': a fall > "
          f"{SUBSTANTIAL:g} points; 'levels off': last slope < {LEVEL:g} x the steepest).", "",
          "| paper figure | metric | mode | paper's trend | ours | reproduced |",
          "|---|---|---|---|---|---|"]
    md += ["| " + " | ".join(r) + " |" for r in rows]
    for param, vals in VALUES.items():
        md += ["", f"## {param} ({PARAM_UNITS[param]})", "",
               "| " + param + " | acc fixed % | defl fixed % | acc adaptive % | "
               "defl adaptive % |", "|---|---|---|---|---|"]
        for i, v in enumerate(vals):
            cells = [f"{table[(param, lab, n)][0][i]:.1f}" for lab in
                     ("fixed impedance", "adaptive (default gains)") for n in METRICS]
            md.append(f"| {v:g} | " + " | ".join(cells) + " |")
    md += ["", "## Why, where ours differ", "", *NOTES]
    mpath = os.path.join(a.out, "sweeps_table.md")
    with open(mpath, "w") as fh:
        fh.write("\n".join(md) + "\n")
    jpath = os.path.join(a.out, "sweeps_results.json")
    with open(jpath, "w") as fh:
        json.dump({"n_roads": a.n_roads, "duration_s": a.duration, "seed": SEED,
                   "soil": soil.name, "wall_s": elapsed, "sweeps": results}, fh, indent=1)
    print("\n".join(md))
    print(f"wrote {mpath}\nwrote {jpath}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
