"""Controllers on compacting soil: tuned on the memoryless soil, on the rut soil, per pass.

    python experiments/rut_controllers.py [--quick] [--out experiments/out]

The default quarter car (`jaxsus.Vehicle()`), ISO C at 20 m/s, control period 1 ms:

1. The shipped tuned VIC (`jaxsus/data/vic_tuned.json`, tuned by `jaxsus tune` on the
   memoryless soil), the untuned VIC, the paper-weight LQR and passive on the same
   held-out roads (`jaxsus.tuning.heldout_roads`, seed 0) on the memoryless default soil
   and on the rut soil (`RutTerrain(RutSoil(), speed=20, dt=1e-3)`): RMS body acceleration
   and RMS tire deflection relative to passive on the same ground, the rattle peak and the
   mean |power|.
2. The VIC tuned on the rut soil (`jaxsus.tune` on a Model whose terrain is the
   RutTerrain, from the shipped tuned VIC, `jaxsus tune`'s objective and constraints, a
   small budget: the rut step costs over 100 x the memoryless one), on the same held-out
   roads; and the control: the same budget, start, seed and training roads on the
   memoryless soil. The rut-tuned VIC against that control is what tuning through the
   compacting soil changes (a small batch of short roads widens the constraints' margin by
   itself).
3. Per pass N of the soil bin (`jaxsus.multipass`), the equivalent memoryless soil of
   pass N (n_eff, k_eff; `jaxsus.multipass.equivalent_soil`); the VIC tuned on each from
   the shipped tuned VIC (same objective, seed and training roads); the drift of its 8
   parameters with N, and the cost of ignoring compaction: pass 1's gains against pass N's
   own on pass N's soil (held-out roads). A pass without an equivalent soil (n_eff outside
   (0, 3)) is reported and skipped.

Writes rut_controllers.json, rut_controllers.md (the tables) and rut_controllers.png;
`--quick` a tiny budget (2 passes, few short roads, 1-3 tuning steps), files with the
suffix `_quick`. The default run takes several minutes on two CPU cores.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import equinox as eqx
import numpy as np

import jaxsus as js
from jaxsus._stats import mean_ci
from jaxsus.controllers import make_controller
from jaxsus.multipass import equivalent_soil, multipass, multipass_json
from jaxsus.paper.report import TUNED_VIC_FILE
from jaxsus.tuning import Objective, default_space, heldout_roads, tune

CLASS, SPEED, DT, SEED = "C", 20.0, 1e-3, 0  # ISO class, m/s, s, the held-out/training seed
# (n_roads, duration s) per setting; the rut soil's sizes are what two cores afford
FULL = {"held_rut": (16, 5.0), "held_mem": (64, 10.0), "rut_train": (8, 2.0), "rut_steps": 40,
        "pass_train": (64, 5.0), "pass_steps": 60, "passes": 5}
QUICK = {"held_rut": (2, 0.5), "held_mem": (4, 1.0), "rut_train": (2, 0.3), "rut_steps": 1,
         "pass_train": (4, 0.5), "pass_steps": 3, "passes": 2}
METRICS = ("rms_body_acc", "rms_tire_defl", "rms_susp_defl", "peak_susp_defl",
           "mean_abs_power")
QUICK_CONTROLLERS = ("passive", "vic_tuned_memoryless", "vic_tuned_memoryless_same_budget",
                     "vic_tuned_rut")


def with_controller(model, controller):
    return eqx.tree_at(lambda m: m.controller, model, controller)


def metrics_on(model, controllers: dict, roads) -> dict:
    """Per-road metrics (lists, SI units) of each controller on `model`'s ground."""
    out = {}
    for name, c in controllers.items():
        m = js.simulate(with_controller(model, c), roads, metrics=METRICS).metrics
        out[name] = {k: np.asarray(getattr(m, k), np.float64).tolist() for k in METRICS}
    return out


def summary(m: dict, p: dict) -> dict:
    """Mean and 95 % interval of the per-road ratios to passive on the same roads (comfort,
    road holding), the largest and mean rattle peak (m), the mean |power| (W)."""
    out = {}
    for key, k in (("rel_acc", "rms_body_acc"), ("rel_tire", "rms_tire_defl"),
                   ("rel_defl", "rms_susp_defl")):
        mean, lo, hi = mean_ci(np.asarray(m[k]) / np.asarray(p[k]))
        out[key], out[key + "_ci95"] = mean, [lo, hi]
    out["max_peak_susp_defl_m"] = float(np.max(m["peak_susp_defl"]))
    out["mean_peak_susp_defl_m"] = float(np.mean(m["peak_susp_defl"]))
    out["mean_abs_power_w"] = float(np.mean(m["mean_abs_power"]))
    return out


def paired(m: dict, ref: dict, p: dict) -> dict:
    """Mean and 95 % interval over roads of the paired difference of comfort ratios,
    m / passive - ref / passive (the same roads: the road-to-road spread cancels)."""
    d = ((np.asarray(m["rms_body_acc"]) - np.asarray(ref["rms_body_acc"]))
         / np.asarray(p["rms_body_acc"]))
    mean, lo, hi = mean_ci(d)
    return {"mean": mean, "ci95": [lo, hi]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="a tiny budget: a smoke run")
    p.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                                 "out"))
    args = p.parse_args()
    js.configure()
    cfg = QUICK if args.quick else FULL
    stem = "rut_controllers" + ("_quick" if args.quick else "")
    t_all = time.perf_counter()
    vehicle = js.Vehicle()
    road = js.iso_road(CLASS, SPEED)
    objective = Objective()  # `jaxsus tune`'s default: comfort, rattle, road holding
    shipped = js.VIC.from_json(str(TUNED_VIC_FILE))
    memoryless = js.load_soil(js.DEFAULT_SOIL)
    rut = js.RutTerrain(js.RutSoil(), speed=SPEED, dt=DT)
    base = js.Model(vehicle=vehicle, terrain=memoryless, controller=shipped, dt=DT)
    rut_model = eqx.tree_at(lambda m: m.terrain, base, rut)

    # 2. tuned through the soil with memory, from the memoryless-tuned gains
    t0 = time.perf_counter()
    n_r, d_r = cfg["rut_train"]
    res_rut = tune(rut_model, road, space=default_space(rut_model), objective=objective,
                   n_roads=n_r, n_steps=js.n_steps_for(d_r, DT), steps=cfg["rut_steps"],
                   seed=SEED, progress=False)
    rut_tune_s = time.perf_counter() - t0
    print(f"tuned on the rut soil in {rut_tune_s:.0f} s", flush=True)
    # the control: the same budget, start, seed and training roads on the memoryless soil,
    # so that the difference is the soil's, not the small batch's (its wide constraint margin)
    res_same = tune(base, road, space=default_space(base), objective=objective,
                    n_roads=n_r, n_steps=js.n_steps_for(d_r, DT), steps=cfg["rut_steps"],
                    seed=SEED, progress=False)

    # 1. every controller on both grounds, the same held-out roads
    n_h, d_h = cfg["held_rut"]
    held = heldout_roads(SEED, road, n_h, js.n_steps_for(d_h, DT), DT)
    controllers = {"passive": make_controller("passive"),
                   "lqr_paper": make_controller("lqr", vehicle), "vic_untuned": js.VIC(),
                   "vic_tuned_memoryless": shipped,
                   "vic_tuned_memoryless_same_budget": res_same.vic,
                   "vic_tuned_rut": res_rut.vic}
    if args.quick:  # each controller type is one more rut-soil compile (10-15 s)
        controllers = {k: v for k, v in controllers.items() if k in QUICK_CONTROLLERS}
    grounds = {}
    for gname, model in (("memoryless", base), ("rut", rut_model)):
        ms = metrics_on(model, controllers, held)
        grounds[gname] = {"per_road": ms,
                          "summary": {c: summary(ms[c], ms["passive"]) for c in ms},
                          # what tuning on the rut soil buys (negative: more comfort)
                          "rut_tuned_minus_memoryless_tuned": paired(
                              ms["vic_tuned_rut"], ms["vic_tuned_memoryless"], ms["passive"]),
                          "rut_tuned_minus_same_budget": paired(
                              ms["vic_tuned_rut"], ms["vic_tuned_memoryless_same_budget"],
                              ms["passive"])}

    print(f"held-out runs done at {time.perf_counter() - t_all:.0f} s", flush=True)

    # 3. per pass: the equivalent memoryless soil, the VIC tuned on it
    t0 = time.perf_counter()
    mp = multipass(js.RutSoil(), vehicle.tire, float(vehicle.static_load), cfg["passes"])
    n_p, d_p = cfg["pass_train"]
    n_m, d_m = cfg["held_mem"]
    held_m = heldout_roads(SEED, road, n_m, js.n_steps_for(d_m, DT), DT)
    keys = default_space(base).keys
    passes, gains, soils = [], {}, {}
    for pr in mp.passes:
        soil = equivalent_soil(mp, pr.number)
        row = {"pass": pr.number, "n_eff": pr.n_eff, "k_eff": pr.k_eff}
        if soil is None:  # eq. 18 has no soil for n_eff outside (0, 3): reported, skipped
            row["skipped"] = f"n_eff {pr.n_eff:.3f} outside eq. 18's range (0, 3)"
            passes.append(row)
            continue
        model = eqx.tree_at(lambda m: m.terrain, base, soil)
        res = tune(model, road, space=default_space(model), objective=objective,
                   n_roads=n_p, n_steps=js.n_steps_for(d_p, DT), steps=cfg["pass_steps"],
                   seed=SEED, progress=False)
        gains[pr.number], soils[pr.number] = res.vic, soil
        row["soil"] = soil.to_dict()
        row["vic"] = res.vic.to_dict()
        row["final_train_loss"] = res.history[-1]["loss"]
        passes.append(row)
    for row in passes:
        if "skipped" in row:
            continue
        model = eqx.tree_at(lambda m: m.terrain, base, soils[row["pass"]])
        ctrl = {"passive": make_controller("passive"), "vic_shipped": shipped,
                "vic_pass1": gains[1], "vic_own": gains[row["pass"]]}
        ms = metrics_on(model, ctrl, held_m)
        row["heldout"] = {c: summary(ms[c], ms["passive"]) for c in ms}
        row["cost_of_ignoring_compaction"] = (row["heldout"]["vic_pass1"]["rel_acc"]
                                              - row["heldout"]["vic_own"]["rel_acc"])
        row["cost_ci95"] = paired(ms["vic_pass1"], ms["vic_own"], ms["passive"])["ci95"]
    pass_s = time.perf_counter() - t0

    out = {"settings": {"vehicle": "quarter (jaxsus.Vehicle())", "road_class": CLASS,
                        "speed_m_s": SPEED, "dt_s": DT, "seed": SEED,
                        "memoryless_soil": memoryless.name,
                        "rut_soil": {"soil": rut.rut.soil.name,
                                     "k_0_pa_per_m": float(rut.rut.k_0),
                                     "A_u_pa_per_m2": float(rut.rut.A_u),
                                     "cell_size_m": float(rut.cell_size), "n_sub": rut.n_sub},
                        "heldout_rut_and_memoryless": {"n_roads": n_h, "duration_s": d_h},
                        "heldout_pass_soils": {"n_roads": n_m, "duration_s": d_m},
                        "rut_tuning": {"n_roads": n_r, "duration_s": d_r,
                                       "steps": cfg["rut_steps"], "start": TUNED_VIC_FILE.name,
                                       "wall_s": rut_tune_s,
                                       "final_train_loss": res_rut.history[-1]["loss"]},
                        "pass_tuning": {"n_roads": n_p, "duration_s": d_p,
                                        "steps": cfg["pass_steps"],
                                        "start": TUNED_VIC_FILE.name, "wall_s": pass_s},
                        "objective": repr(objective), "tuned_keys": list(keys),
                        "quick": args.quick},
           "vic_tuned_memoryless": shipped.to_dict(),
           "vic_tuned_memoryless_same_budget": res_same.vic.to_dict(),
           "vic_tuned_rut": res_rut.vic.to_dict(),
           "grounds": grounds, "multipass": multipass_json(mp), "passes": passes}
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, stem + ".json"), "w") as fh:
        json.dump(js._io.json_safe(out), fh, indent=1)
    md = tables(out, args.quick)
    with open(os.path.join(args.out, stem + ".md"), "w") as fh:
        fh.write(md + "\n")
    plot(out, os.path.join(args.out, stem + ".png"))
    print(md)
    print(f"\ndone in {time.perf_counter() - t_all:.0f} s")


def _pct(x) -> str:
    return f"{100 * x:.1f}"


def tables(res, quick) -> str:
    s = res["settings"]
    nh, dh = s["heldout_rut_and_memoryless"].values()
    rt, pt = s["rut_tuning"], s["pass_tuning"]
    cmd = f"python experiments/rut_controllers.py{' --quick' if quick else ''}"
    lines = [f"Generated by `{cmd}`: the default quarter car, ISO {s['road_class']} at "
             f"{s['speed_m_s']:g} m/s, {nh} held-out roads x {dh:g} s (seed {s['seed']}), the "
             f"same roads on both grounds. Comfort and road holding are the mean per-road "
             "ratios of RMS body acceleration and RMS tire deflection to passive on the same "
             "ground [%], with the 95 % interval of the mean; peak: the largest suspension "
             "deflection over the roads [mm]; power: mean |actuator power| [W]. "
             f"vic_tuned_rut: `jaxsus tune`'s objective on the rut soil from "
             f"{rt['start']}, {rt['steps']} steps of {rt['n_roads']} roads x "
             f"{rt['duration_s']:g} s.", "",
             "| controller | ground | body acc. / passive [%] | tire defl. / passive [%] | "
             "peak [mm] | power [W] |", "|---|---|---|---|---|---|"]
    for c in res["grounds"]["rut"]["summary"]:
        for g in ("memoryless", "rut"):
            m = res["grounds"][g]["summary"][c]
            lo, hi = m["rel_acc_ci95"]
            tlo, thi = m["rel_tire_ci95"]
            lines.append(f"| {c} | {g} | {_pct(m['rel_acc'])} [{_pct(lo)}, {_pct(hi)}] | "
                         f"{_pct(m['rel_tire'])} [{_pct(tlo)}, {_pct(thi)}] | "
                         f"{1e3 * m['max_peak_susp_defl_m']:.1f} | "
                         f"{m['mean_abs_power_w']:.1f} |")
    lines += ["", "vic_tuned_memoryless is the shipped VIC (`jaxsus tune`'s defaults: 64 "
              "roads x 10 s, 100 steps); vic_tuned_memoryless_same_budget is tuned from it on "
              "the memoryless soil with vic_tuned_rut's budget, seed and training roads. "
              "Differences of comfort ratios, paired per road [percentage points, 95 % "
              "interval; negative: vic_tuned_rut more comfortable]:", "",
              "| ground | vic_tuned_rut - vic_tuned_memoryless | "
              "vic_tuned_rut - vic_tuned_memoryless_same_budget |", "|---|---|---|"]
    for g in ("memoryless", "rut"):
        cells = []
        for k in ("rut_tuned_minus_memoryless_tuned", "rut_tuned_minus_same_budget"):
            d = res["grounds"][g][k]
            cells.append(f"{100 * d['mean']:+.2f} [{100 * d['ci95'][0]:+.2f}, "
                         f"{100 * d['ci95'][1]:+.2f}]")
        lines.append(f"| {g} | " + " | ".join(cells) + " |")
    nm, dm = s["heldout_pass_soils"].values()
    keys = s["tuned_keys"]
    lines += ["", f"Per pass N: the equivalent memoryless soil of the soil bin's pass N "
              "(n_eff, k_eff [kN/m^(n+2)]) and the VIC tuned on it from "
              f"{pt['start']} ({pt['steps']} steps of {pt['n_roads']} roads x "
              f"{pt['duration_s']:g} s, seed {s['seed']}, the same training roads each pass); "
              "SI units (M kg, C N s/m, K N/m, the gains as the VIC's fields).", "",
              "| N | n_eff | k_eff | " + " | ".join(keys) + " |",
              "|---|---|---|" + "---|" * len(keys)]
    for row in res["passes"]:
        if "skipped" in row:
            lines.append(f"| {row['pass']} | {row['n_eff']:.3f} | - | "
                         + " | ".join("-" for _ in keys) + " |")
            continue
        lines.append(f"| {row['pass']} | {row['n_eff']:.3f} | {row['k_eff'] / 1e3:.0f} | "
                     + " | ".join(f"{row['vic'][k]:.4g}" for k in keys) + " |")
    skipped = [r for r in res["passes"] if "skipped" in r]
    if skipped:
        lines += ["", "Skipped: " + "; ".join(f"pass {r['pass']} ({r['skipped']})"
                                              for r in skipped) + "."]
    lines += ["", f"On pass N's equivalent soil, {nm} held-out roads x {dm:g} s: comfort "
              "(body acc. / passive [%]) and road holding (tire defl. / passive [%]) of the "
              "shipped memoryless-tuned VIC, pass 1's gains and pass N's own gains; cost of "
              "ignoring compaction = pass 1's comfort minus pass N's own [percentage points], "
              "paired per road with its 95 % interval.",
              "", "| N | shipped acc. | pass-1 gains acc. | own gains acc. | cost [pp] | "
              "shipped tire | pass-1 gains tire | own gains tire | own peak [mm] |",
              "|---|---|---|---|---|---|---|---|---|"]
    for row in res["passes"]:
        if "skipped" in row:
            continue
        h = row["heldout"]
        lines.append(f"| {row['pass']} | {_pct(h['vic_shipped']['rel_acc'])} | "
                     f"{_pct(h['vic_pass1']['rel_acc'])} | {_pct(h['vic_own']['rel_acc'])} | "
                     f"{100 * row['cost_of_ignoring_compaction']:+.2f} "
                     f"[{100 * row['cost_ci95'][0]:+.2f}, {100 * row['cost_ci95'][1]:+.2f}] | "
                     f"{_pct(h['vic_shipped']['rel_tire'])} | "
                     f"{_pct(h['vic_pass1']['rel_tire'])} | {_pct(h['vic_own']['rel_tire'])} | "
                     f"{1e3 * h['vic_own']['max_peak_susp_defl_m']:.1f} |")
    return "\n".join(lines)


def plot(res, path) -> str:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(17, 4.8), layout="constrained")
    FigureCanvasAgg(fig)
    ax, axg, axc, axt = fig.subplots(1, 4, width_ratios=(1.4, 1, 1, 1))
    names = [c for c in res["grounds"]["rut"]["summary"] if c != "passive"]
    x = np.arange(len(names))
    for j, (g, colour) in enumerate((("memoryless", "tab:orange"), ("rut", "tab:green"))):
        sm = res["grounds"][g]["summary"]
        v = np.array([100 * sm[c]["rel_acc"] for c in names])
        ci = np.array([[100 * sm[c]["rel_acc_ci95"][0], 100 * sm[c]["rel_acc_ci95"][1]]
                       for c in names])
        err = np.nan_to_num(np.abs(ci.T - v))  # one road (quick) has no interval
        ax.bar(x + (j - 0.5) * 0.38, v, 0.38, color=colour, yerr=err, capsize=3,
               label=f"{g} soil")
    ax.axhline(100, color="k", lw=1, ls="--")
    ax.set_xticks(x, [n.replace("vic_", "VIC ").replace("memoryless_same_budget", "same\nbudget")
                      .replace("_", " ") for n in names],
                  rotation=20, fontsize=7)
    ax.set(ylabel="RMS body acc. / passive, same ground [%]",
           title="held-out roads: comfort per controller and ground")
    ax.legend(fontsize=8)
    rows = [r for r in res["passes"] if "skipped" not in r]
    n = [r["pass"] for r in rows]
    keys = res["settings"]["tuned_keys"]
    colours = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
               "tab:pink", "tab:gray")
    for k, colour in zip(keys, colours):
        v0 = rows[0]["vic"][k]
        rel = [r["vic"][k] / v0 if v0 else np.nan for r in rows]
        axg.plot(n, rel, "o-", color=colour, label=k)
    axg.axhline(1, color="k", lw=0.8, ls=":")
    axg.set(xlabel="pass N", ylabel="tuned value / pass 1's", xticks=n,
            title="VIC tuned on pass N's equivalent soil")
    axg.legend(fontsize=7, ncol=2)
    for key, colour, label in (("vic_shipped", "tab:gray", "shipped (memoryless-tuned)"),
                               ("vic_pass1", "tab:red", "pass 1's gains"),
                               ("vic_own", "tab:blue", "pass N's own gains")):
        axc.plot(n, [100 * r["heldout"][key]["rel_acc"] for r in rows], "o-", color=colour,
                 label=label)
        axt.plot(n, [100 * r["heldout"][key]["rel_tire"] for r in rows], "o-", color=colour,
                 label=label)
    axc.set(xlabel="pass N", ylabel="RMS body acc. / passive [%]", xticks=n,
            title="comfort on pass N's equivalent soil")
    axc.legend(fontsize=8)
    axt.axhline(100, color="k", lw=1, ls="--", label="road-holding bound")
    axt.set(xlabel="pass N", ylabel="RMS tire defl. / passive [%]", xticks=n,
            title="road holding on pass N's equivalent soil")
    axt.legend(fontsize=8)
    for a in (ax, axg, axc, axt):
        a.grid(True, alpha=0.3)
    fig.savefig(path, dpi=110)
    return path


if __name__ == "__main__":
    main()
