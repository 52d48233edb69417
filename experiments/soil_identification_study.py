"""Monte Carlo study of the Bekker-parameter estimators: WLS (paper), OLS and NLS.

Synthetic Bevameter tests (`jaxsus.synthetic_plate_test`) of a known library soil
are identified by the three estimators of `jaxsus.identify_many`; for each scenario
we report, per parameter, the relative bias (mean estimate / true - 1), the relative
spread (std / true) and the relative RMSE, the share of replicates whose k_c is not
resolved (k_c < 0 from WLS/OLS, which is not a physical soil; k_c = 0, its bound, from
NLS, which is held to physical soils), the share of failed fits (NLS not converged; they
are left out of the statistics), and the same errors for the quantity the simulator uses:
the static rigid-wheel sinkage of the default vehicle (W_s = 475 kg * g, tire width
0.30 m, D 0.90 m, paper eq. 18, docs/model.md section 2.2) predicted with the
identified soil.

Noise model (jaxsus.identification.bevameter): sigma_meas = sigma (1 + e_r) + e_a,
z_meas = z + e_z, independent Gaussians with standard deviations rel, abs_pa, sinkage_m;
readings that come out <= 0 are dropped. Replicate r of a scenario uses seed
(scenario seed, r), so results do not depend on the number of replicates run before.

    python experiments/soil_identification_study.py            # full size (about a minute)
    python experiments/soil_identification_study.py --quick    # smoke run
    python experiments/soil_identification_study.py --out DIR

Writes DIR/soil_identification_study.{png,json,md} (default DIR experiments/out/).
Full size: 10000 replicates per scenario (5000 per soil); --quick: 200 (100).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

import numpy as np

import jaxsus
from jaxsus._io import ensure_parent

METHODS = ("wls", "ols", "nls")
COLORS = {"wls": "C0", "ols": "C3", "nls": "C2"}
STYLE = {"wls": "o-", "ols": "s-", "nls": "^--"}
MS = {"wls": 7, "ols": 5, "nls": 8}
PARAMS = ("n", "k_c", "k_phi", "z0")
PARAM_LABEL = {"n": "$n$", "k_c": "$k_c$", "k_phi": "$k_\\phi$",
               "z0": "static wheel sinkage $z_0$"}

BASE_SOIL = "sandy_loam_15"
RADII = (0.05, 0.10)
N_POINTS = 20

# name: (description, z_max m, BevameterNoise)
SCENARIOS = {
    "abs": ("absolute pressure noise 1 kPa, z <= 50 mm (sigma 24-200 kPa)", 0.05,
            jaxsus.BevameterNoise(abs_pa=1000.0)),
    "abs_low": ("absolute pressure noise 1 kPa, low-pressure regime z <= 10 mm "
                "(sigma 8-65 kPa)", 0.01, jaxsus.BevameterNoise(abs_pa=1000.0)),
    "rel": ("relative pressure noise 3 %, z <= 50 mm", 0.05, jaxsus.BevameterNoise(rel=0.03)),
    "sinkage": ("sinkage sensor noise 0.2 mm, z <= 50 mm", 0.05,
                jaxsus.BevameterNoise(sinkage_m=2e-4)),
    "mixed": ("default noise (2 % + 1 kPa + 0.2 mm), z <= 50 mm", 0.05,
              jaxsus.DEFAULT_BEVAMETER_NOISE),
    "mixed_low": ("default noise (2 % + 1 kPa + 0.2 mm), low-pressure regime z <= 10 mm",
                  0.01, jaxsus.DEFAULT_BEVAMETER_NOISE),
}
ABS_SWEEP_PA = (100.0, 300.0, 1000.0, 3000.0, 10000.0)  # z <= 50 mm, absolute noise only
SOIL_PANEL = ("sandy_loam_15", "sandy_loam_11", "lete_sand", "snow_sweden", "dry_sand")


def static_sinkage(n, k_c, k_phi, vehicle=None):
    """Rigid-wheel sinkage of the default vehicle at rest, m (paper eq. 18), vectorised."""
    vehicle = jaxsus.Vehicle() if vehicle is None else vehicle
    W = float(vehicle.static_load)
    b, D = float(vehicle.tire.width), float(vehicle.tire.diameter)
    with np.errstate(all="ignore"):
        mod = k_c / b + k_phi
        z = (3 * W / (b * (3 - n) * mod * math.sqrt(D))) ** (2 / (2 * n + 1))
        return np.where((mod > 0) & (n > 0) & (n < 3), z, np.nan)


def run_case(soil, z_max, noise, reps, seed, radii=RADII):
    t0 = time.time()
    tests = [jaxsus.synthetic_plate_test(soil, radii, z_max=z_max, n_points=N_POINTS,
                                         noise=noise, seed=(seed, r)) for r in range(reps)]
    dropped = sum(t.meta["dropped"] for t in tests)
    truth = {"n": float(soil.n), "k_c": float(soil.k_c), "k_phi": float(soil.k_phi)}
    truth["z0"] = float(static_sinkage(truth["n"], truth["k_c"], truth["k_phi"]))
    zt = np.array([z_max / N_POINTS, z_max])
    sig = [float(soil.pressure(zt[0], max(radii))), float(soil.pressure(zt[1], min(radii)))]
    out = {"truth": truth, "replicates": reps, "dropped_readings": int(dropped),
           "sigma_range_pa": sig,
           "readings_per_test": 2 * N_POINTS, "methods": {}}
    for m in METHODS:
        t1 = time.time()
        est = jaxsus.identify_many(tests, m)
        fit_seconds = time.time() - t1
        est["z0"] = static_sinkage(est["n"], est["k_c"], est["k_phi"])
        used = ~est["failed"]  # a failed fit (NLS not converged) is no estimate
        stats = {}
        for p in PARAMS:
            x = est[p] / truth[p] - 1.0
            ok = np.isfinite(x) & used
            x = x[ok]
            stats[p] = {"bias": float(np.mean(x)), "std": float(np.std(x, ddof=1)),
                        "rmse": float(np.sqrt(np.mean(x ** 2))),
                        "median_abs": float(np.median(np.abs(x))), "finite": int(ok.sum())}
        stats["kc_negative"] = float(np.mean(used & (est["k_c"] < 0)))
        stats["kc_zero"] = float(np.mean(used & (est["k_c"] == 0)))
        stats["failed"] = float(np.mean(est["failed"]))
        if "converged" in est:
            stats["converged"] = float(np.mean(est["converged"]))
            stats["status"] = {str(k): int(v) for k, v in
                               zip(*np.unique(est["status"], return_counts=True))}
        stats["fit_seconds"] = fit_seconds
        out["methods"][m] = stats
    out["seconds"] = time.time() - t0
    return out


def fmt_pct(v):
    return f"{100 * v:+.2f}" if abs(v) < 10 else f"{100 * v:+.0f}"


def markdown(res) -> str:
    L = ["# Soil identification estimator study (jaxsus)", "",
         f"Soil {res['base_soil']} (n = 0.7, k_c = 5.27 kN/m^(n+1), k_phi = 1515.04 kN/m^(n+2)), "
         f"plates of radius {RADII[0] * 1e3:g} and {RADII[1] * 1e3:g} mm, {N_POINTS} readings "
         f"per plate at equally spaced true sinkages z_max/20 ... z_max; "
         f"{res['replicates']} replicates per scenario. Entries are relative errors in % of the "
         "true value: bias (mean) / spread (std) / RMSE. z0 is the static sinkage of the default "
         "vehicle predicted from the identified soil. k_c <= 0: k_c not resolved (< 0 from "
         "WLS/OLS, not a physical soil; = 0, its bound, from NLS). Failed: NLS fits that did "
         "not converge, left out of the statistics.", ""]
    L.append("| scenario | method | n | k_c | k_phi | z0 | k_c <= 0 | failed |")
    L.append("|---|---|---|---|---|---|---|---|")
    for name, sc in res["scenarios"].items():
        for m in METHODS:
            s = sc["methods"][m]
            cells = [f"{fmt_pct(s[p]['bias'])} / {100 * s[p]['std']:.2f} / "
                     f"{100 * s[p]['rmse']:.2f}" for p in PARAMS]
            L.append(f"| {name} | {m.upper()} | " + " | ".join(cells)
                     + f" | {100 * (s['kc_negative'] + s['kc_zero']):.1f} % "
                     f"| {100 * s['failed']:.1f} % |")
    L += ["", "Scenarios:", ""]
    for name, sc in res["scenarios"].items():
        L.append(f"- `{name}`: {sc['description']} (dropped readings: {sc['dropped_readings']})")
    L += ["", "## RMSE (%) against the absolute pressure noise (z <= 50 mm, no other noise)", "",
          "| abs noise (kPa) | method | n | k_c | k_phi | z0 |", "|---|---|---|---|---|---|"]
    for lvl, sc in res["abs_sweep"].items():
        for m in METHODS:
            s = sc["methods"][m]
            L.append(f"| {float(lvl) / 1e3:g} | {m.upper()} | "
                     + " | ".join(f"{100 * s[p]['rmse']:.3g}" for p in PARAMS) + " |")
    L += ["", "## Soils under the default noise (z <= 50 mm): RMSE (%), and kappa_c", "",
          "kappa_c = plate_identifiability(soil, radii)['kappa_c']: first-order amplification "
          "of relative plate-modulus errors into k_c.", "",
          "| soil | kappa_c | true sigma (kPa) | dropped | method | n | k_c | k_c median abs | "
          "k_phi | z0 | k_c <= 0 | failed |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for soil, sc in res["soils"].items():
        lo, hi = sc["sigma_range_pa"]
        frac = sc["dropped_readings"] / (sc["replicates"] * sc["readings_per_test"])
        drop = f"{100 * frac:.1f} %"
        for m in METHODS:
            s = sc["methods"][m]
            L.append(f"| {soil} | {sc['kappa_c']:.3g} | {lo / 1e3:.3g}-{hi / 1e3:.3g} | {drop} | "
                     f"{m.upper()} | {100 * s['n']['rmse']:.3g} | {100 * s['k_c']['rmse']:.3g} | "
                     f"{100 * s['k_c']['median_abs']:.3g} | {100 * s['k_phi']['rmse']:.3g} | "
                     f"{100 * s['z0']['rmse']:.3g} | "
                     f"{100 * (s['kc_negative'] + s['kc_zero']):.1f} % | "
                     f"{100 * s['failed']:.1f} % |")
    return "\n".join(L) + "\n"


def figure(res, path):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(15, 8.2), dpi=110)
    FigureCanvasAgg(fig)
    names = list(res["scenarios"])
    x = np.arange(len(names))
    for k, p in enumerate(PARAMS):
        ax = fig.add_subplot(2, 4, k + 1)
        for i, m in enumerate(METHODS):
            b = np.array([res["scenarios"][s]["methods"][m][p]["bias"] for s in names]) * 100
            sd = np.array([res["scenarios"][s]["methods"][m][p]["std"] for s in names]) * 100
            ax.errorbar(x + (i - 1) * 0.22, b, yerr=sd, fmt="o", ms=4, capsize=3,
                        color=COLORS[m], label=m.upper())
        ax.axhline(0, color="k", lw=0.8)
        ax.set_xticks(x)
        ax.set_xticklabels(names, rotation=35, ha="right", fontsize=8)
        ax.set_title(f"{PARAM_LABEL[p]}: bias $\\pm$ std (% of true)", fontsize=9)
        ax.grid(True, alpha=0.3)
        if k == 0:
            ax.legend(fontsize=8)
    lv = np.array([float(v) for v in res["abs_sweep"]])
    for k, p in enumerate(PARAMS):
        ax = fig.add_subplot(2, 4, 5 + k)
        for m in METHODS:
            r = [res["abs_sweep"][key]["methods"][m][p]["rmse"] * 100 for key in res["abs_sweep"]]
            bias = [abs(res["abs_sweep"][key]["methods"][m][p]["bias"]) * 100
                    for key in res["abs_sweep"]]
            ax.loglog(lv / 1e3, r, STYLE[m], color=COLORS[m], ms=MS[m], mfc="none" if m == "nls"
                      else None, label=f"{m.upper()} RMSE")
            ax.loglog(lv / 1e3, bias, "x:", color=COLORS[m], alpha=0.7,
                      label=f"{m.upper()} |bias|")
        reps = res["replicates"]
        se2 = [2 * res["abs_sweep"][key]["methods"]["wls"][p]["std"] * 100 / math.sqrt(reps)
               for key in res["abs_sweep"]]
        ax.loglog(lv / 1e3, se2, "-", color="0.6", lw=3, alpha=0.5,
                  label="2 SE of a bias (MC resolution)")
        ax.set_xlabel("absolute pressure noise (kPa)")
        ax.set_title(f"{PARAM_LABEL[p]}: relative error (%) vs noise", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        if k == 0:
            ax.legend(fontsize=7)
    fig.suptitle(f"Bekker identification from two plates ({res['base_soil']}, "
                 f"{res['replicates']} replicates per case): WLS (paper) vs OLS vs NLS",
                 fontsize=11)
    fig.tight_layout()
    fig.savefig(path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                                  "out"))
    ap.add_argument("--quick", action="store_true", help="small smoke run (200 replicates)")
    ap.add_argument("--reps", type=int, default=None, help="replicates per scenario")
    ap.add_argument("--seed", type=int, default=2024)
    a = ap.parse_args(argv)
    reps = a.reps or (200 if a.quick else 10000)
    t0 = time.time()
    base = jaxsus.get_soil(BASE_SOIL)
    res = {"base_soil": BASE_SOIL, "radii_m": list(RADII), "points_per_plate": N_POINTS,
           "replicates": reps, "seed": a.seed,
           "noise_model": "sigma_meas = sigma (1 + N(0, rel^2)) + N(0, abs_pa^2); "
                          "z_meas = z + N(0, sinkage_m^2); readings <= 0 dropped",
           "scenarios": {}, "abs_sweep": {}, "soils": {}}
    for i, (name, (desc, z_max, noise)) in enumerate(SCENARIOS.items()):
        sc = run_case(base, z_max, noise, reps, seed=a.seed + i)
        sc.update(description=desc, z_max_m=z_max, noise=noise.as_dict())
        res["scenarios"][name] = sc
        print(f"{name:10s} {sc['seconds']:6.1f} s (NLS fits "
              f"{sc['methods']['nls']['fit_seconds']:.2f} s)  " + "  ".join(
            f"{m}: n {100 * sc['methods'][m]['n']['rmse']:.2f}% "
            f"k_c {100 * sc['methods'][m]['k_c']['rmse']:.1f}%" for m in METHODS), flush=True)
    for i, lvl in enumerate(ABS_SWEEP_PA):
        sc = run_case(base, 0.05, jaxsus.BevameterNoise(abs_pa=lvl), reps, seed=a.seed + 100 + i)
        res["abs_sweep"][str(lvl)] = sc
        print(f"abs {lvl:7.0f} Pa {sc['seconds']:5.1f} s", flush=True)
    for i, name in enumerate(SOIL_PANEL):
        soil = jaxsus.get_soil(name)
        sc = run_case(soil, 0.05, jaxsus.DEFAULT_BEVAMETER_NOISE, max(reps // 2, 100),
                      seed=a.seed + 200 + i)
        sc["kappa_c"] = jaxsus.plate_identifiability(soil, RADII)["kappa_c"]
        res["soils"][name] = sc
        print(f"soil {name:16s} kappa_c {sc['kappa_c']:7.1f}", flush=True)
    res["total_seconds"] = time.time() - t0
    stem = ensure_parent(os.path.join(a.out, "soil_identification_study"))
    with open(stem + ".json", "w") as fh:
        json.dump(res, fh, indent=1)
    with open(stem + ".md", "w") as fh:
        fh.write(markdown(res))
    figure(res, stem + ".png")
    print(f"wrote {stem}.png, .json, .md in {res['total_seconds']:.0f} s")


if __name__ == "__main__":
    main()
