"""Per-corner against coupled (pitch-aware) control of the half car on compacting soil.

    python experiments/rut_coupled.py [--quick] [--no-tune] [--plot-only]
                                      [--out experiments/out]

The default half car (`jaxsus.HalfCar()`), ISO C at 20 m/s, control period 1 ms, the same
held-out roads (`jaxsus.tuning.heldout_roads`, seed 0; N_L extra samples: the front wheel
runs ahead) on the memoryless default soil and on the rut soil (`RutTerrain(RutSoil(),
speed=20, dt=1e-3)`: the rear wheel rolls in the rut the front wheel left, deeper and on
soil the front already compacted).

1. The laws: passive; per-corner VIC (the default `VIC()` and the shipped quarter-car tuned
   VIC `jaxsus/data/vic_tuned.json`, both broadcast to the two corners, each corner with
   its own sprung mass); the per-corner LQR (`LQR.design(hc)`: each corner's quarter-car
   design); the coupled LQR without preview (`half_car_preview_lqr(hc, wheelbase=False)`:
   both corners' and the body's heave and pitch states); the coupled LQ law with the
   rear's wheelbase preview (`half_car_preview_lqr(hc)`); the modal VIC (`ModalVIC`: the
   impedance law on the body's heave and on its pitch) that the shipped tuned VIC amounts
   to (`ModalVIC.from_corner_vic`). Both LQ designs use the paper's
   weights on the rigid model (the coupled law minimises the sum of the two corners'
   quarter-car costs), so per-corner against coupled is at equal weights. Per law and
   ground: RMS heave acceleration at the centre of mass, RMS pitch acceleration, each
   corner's RMS tire and suspension deflection (each the mean per-road ratio to passive on
   the same ground with its 95 % interval, `jaxsus._stats.mean_ci`), the rattle peak, the
   mean |power| per corner, the mean sinkage per wheel and the half-car objective
   (`half_car_objective().terms`: relative heave + relative pitch, 2 for passive) with
   its per-corner constraints. The paired (same road) differences of the coupled laws
   against the per-corner ones on each ground, and how that difference changes from the
   memoryless soil to the rut soil (paired per road across the grounds: the same roads).
2. (Unless `--no-tune`.) A few Adam steps of `jaxsus.tuning.tune` with the half-car
   objective ON THE RUT SOIL: the per-corner VIC (16 gains) from the shipped tuned VIC
   the coupled law (2 x 8 state and 2 x N_L road gains) from the coupled LQR, and the
   modal VIC (2 x 8 gains) from its mapped start; and the control: the same budget,
   start, seed and training roads on the memoryless soil. All six are scored on the same
   held-out roads on both grounds. The budget is small
   (the rut step costs about 130 x the memoryless one, and the gradient more): read the
   tuned rows as the direction a short tuning through compacting soil moves each law,
   not as converged optima.

Passive runs as the coupled law with zero gains (F = 0: the same compiled program as the
coupled laws; tests/test_rut_coupled.py checks it against `Passive()`), and every VIC with
one value per corner (the tuned VICs' shape): each controller type costs one more rut-soil
compile (15-20 s on two cores).

Writes rut_coupled.json, rut_coupled.md (the tables) and rut_coupled.png; `--quick` (2
roads x 0.3 s, passive, the two coupled LQ laws and the mapped modal VIC only, no tuning:
the rut-soil gradient alone takes about 45 s to compile) writes them with the suffix
`_quick`; `--plot-only` writes the tables and the figure again from the JSON. The default
run takes about 10 minutes on two loaded CPU cores.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import equinox as eqx
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import jaxsus  # noqa: E402

jaxsus.configure()  # as the CLI: float64

import jaxsus as js  # noqa: E402
from jaxsus._stats import mean_ci  # noqa: E402
from jaxsus.paper.report import TUNED_VIC_FILE  # noqa: E402
from jaxsus.tuning import default_space, half_car_objective, heldout_roads, tune  # noqa: E402

CLASS, SEED = "C", 0  # ISO class; the held-out and training seed
GROUNDS = ("memoryless", "rut")
# (n_roads, duration s) of the held-out and training roads, tuning steps; the rut soil's
# sizes are what two cores afford in about 10 minutes
FULL = {"held": (8, 2.0), "train": (4, 1.0), "steps": 10, "lr": 0.05}
QUICK = {"held": (2, 0.3)}  # no tuning: its rut-soil gradient alone compiles for ~45 s
# each controller type is one more rut-soil compile: --quick keeps the coupled family only
QUICK_LAWS = ("passive", "coupled_lqr", "coupled_wheelbase", "modal_tuned_qc")
LABELS = {"passive": "passive", "vic_default": "VIC (default), per corner",
          "vic_tuned_qc": "VIC (shipped quarter-car tuning), per corner",
          "lqr_per_corner": "LQR, per corner", "coupled_lqr": "coupled LQR (no preview)",
          "coupled_wheelbase": "coupled LQ + wheelbase preview",
          "vic_tuned_rut": "VIC, tuned on the rut soil",
          "vic_same_budget_memoryless": "VIC, same budget on the memoryless soil",
          "coupled_tuned_rut": "coupled law, tuned on the rut soil",
          "coupled_same_budget_memoryless": "coupled law, same budget on the memoryless soil",
          "modal_tuned_qc": "modal VIC (the shipped tuning mapped onto heave and pitch)",
          "modal_tuned_rut": "modal VIC, tuned on the rut soil",
          "modal_same_budget_memoryless": "modal VIC, same budget on the memoryless soil"}
SHORT = {"passive": "passive", "vic_default": "VIC", "vic_tuned_qc": "VIC tuned\n(quarter)",
         "lqr_per_corner": "LQR\nper corner", "coupled_lqr": "coupled\nLQR",
         "coupled_wheelbase": "coupled\n+ wheelbase", "vic_tuned_rut": "VIC\ntuned rut",
         "vic_same_budget_memoryless": "VIC\ntuned mem.",
         "coupled_tuned_rut": "coupled\ntuned rut",
         "coupled_same_budget_memoryless": "coupled\ntuned mem.",
         "modal_tuned_qc": "modal VIC\n(mapped)", "modal_tuned_rut": "modal VIC\ntuned rut",
         "modal_same_budget_memoryless": "modal VIC\ntuned mem."}
# (law, reference): paired differences law - reference of the ratios to passive
COMPARISONS = (("coupled_lqr", "lqr_per_corner"), ("coupled_lqr", "vic_tuned_qc"),
               ("coupled_wheelbase", "coupled_lqr"), ("coupled_tuned_rut", "vic_tuned_rut"),
               ("vic_tuned_rut", "vic_same_budget_memoryless"),
               ("coupled_tuned_rut", "coupled_same_budget_memoryless"),
               ("modal_tuned_qc", "vic_tuned_qc"), ("modal_tuned_rut", "vic_tuned_rut"),
               ("modal_tuned_rut", "modal_same_budget_memoryless"))
# the metrics of every run: the objective's and the tables' (one list: one compile per law)
EXTRA = ("rms_acc_cg", "rms_acc_pitch", "rms_tire_defl", "rms_susp_defl", "peak_susp_defl",
         "mean_abs_power", "mean_sink")
RATIOS = (("rel_cg", "rms_acc_cg"), ("rel_pitch", "rms_acc_pitch"),
          ("rel_tire", "rms_tire_defl"), ("rel_susp", "rms_susp_defl"))


def metric_names(objective) -> tuple[str, ...]:
    return tuple(dict.fromkeys(objective.metric_names()[0] + EXTRA))


def with_controller(model, controller):
    return eqx.tree_at(lambda m: m.controller, model, controller)


def run(model, ctrl, roads, names):
    """The `Metrics` of `ctrl` on `model`'s ground and the per-road values (numpy, SI)."""
    m = js.simulate(with_controller(model, ctrl), roads, metrics=names).metrics
    return m, {k: np.asarray(getattr(m, k), np.float64) for k in names}


def ci(x) -> dict:
    mean, lo, hi = mean_ci(x)
    return {"mean": mean, "ci95": [lo, hi]}


def summary(m: dict, p: dict, terms: dict) -> dict:
    """Per-road ratios to passive (heave, pitch: one value; tire and suspension deflection:
    per corner) as mean and 95 % interval; the rattle peak (m), |power| (W), sinkage (m)
    per corner; the library's half-car objective and constraint values."""
    out = {}
    for key, k in RATIOS:
        r = m[k] / p[k]
        out[key] = ci(r) if r.ndim == 1 else [ci(r[:, c]) for c in range(r.shape[1])]
    out["max_peak_susp_defl_m"] = np.max(m["peak_susp_defl"], axis=0).tolist()
    out["mean_abs_power_w"] = np.mean(m["mean_abs_power"], axis=0).tolist()
    out["mean_sink_m"] = np.mean(m["mean_sink"], axis=0).tolist()
    out["objective"] = float(terms["objective"])  # rel. heave + rel. pitch, 2 for passive
    out["objective_per_road"] = ci(m["rms_acc_cg"] / p["rms_acc_cg"]
                                   + m["rms_acc_pitch"] / p["rms_acc_pitch"])
    out["g_rattle"] = float(terms["g_rattle"])
    out["g_road_holding"] = float(terms["g_road_holding"])  # with the tuner's 2-SE margin
    out["worst_rel_rms_tire_defl"] = float(terms["worst_rel_rms_tire_defl"])
    return out


def paired(a: dict, b: dict, p: dict) -> dict:
    """Per road: law a's ratio to passive minus law b's (heave, pitch, their sum)."""
    d = {k: a[m] / p[m] - b[m] / p[m] for k, m in (("cg", "rms_acc_cg"),
                                                     ("pitch", "rms_acc_pitch"))}
    d["objective"] = d["cg"] + d["pitch"]
    return d


def tune_law(model, ctrl, road, cfg, objective):
    m = with_controller(model, ctrl)
    n, d = cfg["train"]
    t0 = time.perf_counter()
    res = tune(m, road, space=default_space(m), objective=objective, n_roads=n,
               n_steps=js.n_steps_for(d, m.dt), steps=cfg["steps"], lr=cfg["lr"], seed=SEED,
               progress=False)
    return res, time.perf_counter() - t0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="a smoke run (tiny sizes)")
    p.add_argument("--no-tune", action="store_true", help="leave step 2 (tuning) out")
    p.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                                 "out"))
    p.add_argument("--plot-only", action="store_true",
                   help="write the tables and the figure again from the JSON")
    a = p.parse_args(argv)
    cfg = QUICK if a.quick else FULL
    stem = "rut_coupled" + ("_quick" if a.quick else "")
    if a.plot_only:
        with open(os.path.join(a.out, stem + ".json")) as fh:
            write(json.load(fh), a.out, stem, a.quick)
        return 0
    t_all = time.perf_counter()
    hc = js.HalfCar()
    dt, n_l = hc.dt, hc.delay_steps
    road = js.iso_road(CLASS, hc.speed)
    objective = half_car_objective()  # heave + pitch relative to passive, per-corner limits
    names = metric_names(objective)
    models = {"memoryless": js.Model(vehicle=hc, terrain=js.get_soil(js.DEFAULT_SOIL), dt=dt),
              "rut": js.Model(vehicle=hc, terrain=js.RutTerrain(js.RutSoil(), speed=hc.speed,
                                                                   dt=dt), dt=dt)}
    coupled = js.half_car_preview_lqr(hc, wheelbase=False).controller()
    # Each controller type is one more rut-soil compile (15-20 s here): passive is the
    # coupled law with zero gains (F = 0 exactly: the test checks it against `Passive()`)
    # and every VIC has one value per corner (the tuned ones' shape), so they share programs.
    vic_model = with_controller(models["memoryless"], js.VIC())
    space = default_space(vic_model)  # the half car's VIC space: each corner its own gains

    def per_corner(vic):
        return space.to_vic(jnp.asarray(space.from_vic(vic)), vic)
    laws = {"passive": eqx.tree_at(lambda c: (c.K_state, c.K_road), coupled,
                                   (0.0 * coupled.K_state, 0.0 * coupled.K_road)),
            "vic_default": per_corner(js.VIC()),
            "vic_tuned_qc": per_corner(js.VIC.from_json(str(TUNED_VIC_FILE))),
            "lqr_per_corner": js.LQR.design(hc),
            "coupled_lqr": coupled,
            "coupled_wheelbase": js.half_car_preview_lqr(hc).controller(),
            "modal_tuned_qc": js.ModalVIC.from_corner_vic(
                js.VIC.from_json(str(TUNED_VIC_FILE)), hc)}
    if a.quick:
        laws = {k: v for k, v in laws.items() if k in QUICK_LAWS}
    timing, tuned = {}, {}
    if not (a.no_tune or a.quick):  # 2. the rut-soil tuning and its memoryless control
        starts = {"vic": laws["vic_tuned_qc"], "coupled": laws["coupled_lqr"],
                  "modal": laws["modal_tuned_qc"]}
        for kind, start in starts.items():
            for gname, tag in (("rut", "tuned_rut"), ("memoryless", "same_budget_memoryless")):
                res, s = tune_law(models[gname], start, road, cfg, objective)
                laws[f"{kind}_{tag}"] = res.controller
                tuned[f"{kind}_{tag}"] = {"wall_s": s, "history": [
                    {k: float(v) for k, v in row.items() if np.ndim(v) == 0}
                    for row in res.history]}
                timing[f"tune {kind} on {gname}"] = s
                print(f"tuned {kind} on {gname} in {s:.0f} s", flush=True)
    n_h, d_h = cfg["held"]
    held = heldout_roads(SEED, road, n_h, js.n_steps_for(d_h, dt) + n_l, dt)
    grounds, raw = {}, {}
    for gname, model in models.items():
        t0 = time.perf_counter()
        mets, per_road = {}, {}
        for name, ctrl in laws.items():
            mets[name], per_road[name] = run(model, ctrl, held, names)
        p_m, p_r = mets["passive"], per_road["passive"]
        summ = {name: summary(per_road[name], p_r, objective.terms(mets[name], p_m))
                for name in laws}
        summ["passive"]["absolute"] = {k: float(np.mean(p_r[k]))
                                       for k in ("rms_acc_cg", "rms_acc_pitch")}
        summ["passive"]["absolute_per_corner"] = {
            k: np.mean(p_r[k], axis=0).tolist() for k in ("rms_tire_defl", "rms_susp_defl")}
        raw[gname] = per_road
        grounds[gname] = {"per_road": {n: {k: v.tolist() for k, v in d.items()}
                                       for n, d in per_road.items()}, "summary": summ}
        timing[f"held-out runs on {gname}"] = time.perf_counter() - t0
        print(f"held-out runs on {gname} in {timing[f'held-out runs on {gname}']:.0f} s",
              flush=True)
    comps = {}
    for law, ref in COMPARISONS:
        if law not in laws or ref not in laws:
            continue
        d = {g: paired(raw[g][law], raw[g][ref], raw[g]["passive"]) for g in GROUNDS}
        comps[f"{law} - {ref}"] = {
            **{g: {k: ci(v) for k, v in d[g].items()} for g in GROUNDS},
            # the same roads on both grounds: the change of the advantage, paired per road
            "rut - memoryless": {k: ci(d["rut"][k] - d["memoryless"][k]) for k in d["rut"]}}
    timing["total"] = time.perf_counter() - t_all
    out = {"settings": {"vehicle": "jaxsus.HalfCar()", "road_class": CLASS,
                        "speed_m_s": hc.speed, "dt_s": dt, "delay_steps": n_l,
                        "wheelbase_eff_m": hc.wheelbase_eff, "seed": SEED,
                        "memoryless_soil": models["memoryless"].terrain.name,
                        "rut_soil": {"soil": models["rut"].terrain.rut.soil.name,
                                     "k_0_pa_per_m": float(models["rut"].terrain.rut.k_0),
                                     "cell_size_m": float(models["rut"].terrain.cell_size)},
                        "heldout": {"n_roads": n_h, "duration_s": d_h},
                        "tuning": None if (a.no_tune or a.quick) else {
                            "n_roads": cfg["train"][0], "duration_s": cfg["train"][1],
                            "steps": cfg["steps"], "lr": cfg["lr"], "seed": SEED},
                        "objective": repr(objective), "metrics": list(names),
                        "laws": list(laws), "quick": a.quick},
           "controllers": {k: v.to_dict() for k, v in laws.items() if hasattr(v, "to_dict")},
           "grounds": grounds, "comparisons": comps, "tuning": tuned, "timing_s": timing}
    os.makedirs(a.out, exist_ok=True)
    with open(os.path.join(a.out, stem + ".json"), "w") as fh:
        json.dump(js._io.json_safe(out), fh, indent=1)
    write(out, a.out, stem, a.quick)
    print(f"\ndone in {timing['total']:.0f} s")
    return 0


def write(res: dict, out: str, stem: str, quick: bool) -> None:
    md = tables(res, quick)
    with open(os.path.join(out, stem + ".md"), "w") as fh:
        fh.write(md + "\n")
    plot(res, os.path.join(out, stem + ".png"))
    print(md)


def _pct(c: dict) -> str:
    lo, hi = c["ci95"]
    return f"{100 * c['mean']:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"


def _pp(c: dict) -> str:
    lo, hi = c["ci95"]
    return f"{100 * c['mean']:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}]"


def tables(res: dict, quick: bool) -> str:
    s = res["settings"]
    h = s["heldout"]
    cmd = "python experiments/rut_coupled.py" + (" --quick" if quick else "")
    tun = s["tuning"]
    L = [f"Generated by `{cmd}`: the default half car, ISO {s['road_class']} at "
         f"{s['speed_m_s']:g} m/s, {h['n_roads']} held-out roads x {h['duration_s']:g} s "
         f"(seed {s['seed']}), the same roads on the memoryless soil ({s['memoryless_soil']}) "
         f"and on the rut soil (k_0 = {s['rut_soil']['k_0_pa_per_m']:g} Pa/m; the rear wheel "
         "rolls in the front's rut). Ratios: the mean over roads of the per-road ratio to "
         "passive on the same ground [%], with the 95 % interval of the mean; passive's "
         "rows give its absolute values. Objective: the half-car tuning objective "
         "(`half_car_objective`), relative heave + relative pitch acceleration (2 = "
         "passive). Both LQ laws use the paper's weights on the rigid model."
         + ("" if tun is None else
            f" Tuned laws: `jaxsus.tuning.tune`, the half-car objective, {tun['steps']} "
            f"steps of {tun['n_roads']} roads x {tun['duration_s']:g} s (seed {tun['seed']}), "
            "the VIC from the shipped quarter-car tuning, the coupled law from the coupled "
            "LQR, the modal VIC from the shipped tuning mapped onto heave and pitch."), "",
         "| law | ground | heave acc. (CoM) / passive [%] | pitch acc. / passive [%] | "
         "objective (2 = passive) | peak susp. defl. F / R [mm] | mean abs power F / R [W] | "
         "constraints (rattle 75 mm, road holding) |", "|---|---|---|---|---|---|---|---|"]
    laws = s["laws"]
    for law in laws:
        for g in GROUNDS:
            m = res["grounds"][g]["summary"][law]
            pk = " / ".join(f"{1e3 * x:.1f}" for x in m["max_peak_susp_defl_m"])
            pw = " / ".join(f"{x:.0f}" for x in m["mean_abs_power_w"])
            if law == "passive":
                ab = m["absolute"]
                cells = [f"{ab['rms_acc_cg']:.3f} m/s^2", f"{ab['rms_acc_pitch']:.3f} rad/s^2",
                         "2"]
            else:
                cells = [_pct(m["rel_cg"]), _pct(m["rel_pitch"]), f"{m['objective']:.3f}"]
            ok = ("rattle " + ("ok" if m["g_rattle"] <= 0 else "exceeded") + ", tire "
                  + ("ok" if m["worst_rel_rms_tire_defl"] <= 1 else "worse than passive"))
            L.append(f"| {LABELS[law]} | {g} | " + " | ".join(cells) + f" | {pk} | {pw} | "
                     + ("-" if law == "passive" else ok) + " |")
    L += ["", "**Per corner** (front F, rear R): RMS tire and suspension deflection / passive "
          "[%, 95 % interval], passive's rows in mm; mean sinkage of each wheel [mm].", "",
          "| law | ground | tire defl. F | tire defl. R | susp. defl. F | susp. defl. R | "
          "mean sinkage F / R [mm] |", "|---|---|---|---|---|---|---|"]
    for law in laws:
        for g in GROUNDS:
            m = res["grounds"][g]["summary"][law]
            if law == "passive":
                ab = m["absolute_per_corner"]
                cells = [f"{1e3 * x:.2f} mm" for k in ("rms_tire_defl", "rms_susp_defl")
                         for x in ab[k]]
            else:
                cells = [_pct(c) for k in ("rel_tire", "rel_susp") for c in m[k]]
            sink = " / ".join(f"{1e3 * x:.2f}" for x in m["mean_sink_m"])
            L.append(f"| {LABELS[law]} | {g} | " + " | ".join(cells) + f" | {sink} |")
    L += ["", "**Paired differences** (the same roads): law minus reference of the ratios to "
          "passive [percentage points, 95 % interval; negative: the law gives the smaller "
          "acceleration]; the row 'rut - memoryless' is the change of that difference "
          "from the memoryless soil to the rut soil, paired per road (positive: the law's "
          "advantage shrinks on the rut soil).", "",
          "| law - reference | ground | heave | pitch | heave + pitch (objective) |",
          "|---|---|---|---|---|"]
    for key, c in res["comparisons"].items():
        law, ref = key.split(" - ")
        for g in (*GROUNDS, "rut - memoryless"):
            L.append(f"| {LABELS[law]} - {LABELS[ref]} | {g} | {_pp(c[g]['cg'])} | "
                     f"{_pp(c[g]['pitch'])} | {_pp(c[g]['objective'])} |")
    t = res["timing_s"]
    L += ["", "Wall time [s]: " + ", ".join(f"{k} {v:.0f}" for k, v in t.items()) + "."]
    return "\n".join(L)


MEM, RUT, MEM_R, RUT_R = "tab:blue", "tab:red", "tab:cyan", "tab:orange"
FIGSIZE, DPI = (17, 14), 100


def plot(res: dict, path: str) -> str:
    """Top: heave, pitch and the objective relative to passive per law, memoryless against
    rut; bottom: each corner's tire and suspension deflection, and the paired advantage of
    each coupled law over its per-corner reference on each ground."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=FIGSIZE, layout="constrained")
    FigureCanvasAgg(fig)
    # two panels a row: each law's labels need the width
    axes = fig.subplot_mosaic([["cg", "pitch"], ["tire", "susp"], ["obj", "paired"]])
    laws = [k for k in res["settings"]["laws"] if k != "passive"]
    x = np.arange(len(laws))
    S = {g: res["grounds"][g]["summary"] for g in GROUNDS}

    def bars(ax, series, width):  # series: (label, colour, values, (lo, hi) or None)
        n = len(series)
        for i, (lab, col, v, err) in enumerate(series):
            off = (i - (n - 1) / 2) * width
            yerr = None if err is None else np.abs(np.asarray(err) - np.asarray(v)[None])
            ax.bar(x + off, v, width, color=col, label=lab, yerr=yerr, capsize=2,
                   error_kw={"elinewidth": 0.8})
        ax.set_xticks(x, [SHORT[k] for k in laws], fontsize=6.5)
        ax.grid(axis="y", alpha=0.3)

    def rel(g, key, c=None):
        cs = [S[g][k][key] if c is None else S[g][k][key][c] for k in laws]
        return ([100 * z["mean"] for z in cs],
                np.array([[100 * z["ci95"][0] for z in cs], [100 * z["ci95"][1] for z in cs]]))

    for ax, key, title in ((axes["cg"], "rel_cg", "RMS heave acc. (CoM) / passive [%]"),
                           (axes["pitch"], "rel_pitch", "RMS pitch acc. / passive [%]")):
        bars(ax, [(g, col, *rel(g, key)) for g, col in (("memoryless", MEM), ("rut", RUT))],
             0.38)
        ax.axhline(100, color="k", lw=0.8)
        ax.set_title(title, fontsize=10)
    ax = axes["obj"]
    bars(ax, [(g, col, [S[g][k]["objective"] for k in laws], None)
              for g, col in (("memoryless", MEM), ("rut", RUT))], 0.38)
    ax.axhline(2, color="k", lw=0.8)
    ax.set_title("half-car objective: rel. heave + rel. pitch (2 = passive)", fontsize=10)
    axes["cg"].legend(fontsize=8)
    for ax, key, title in ((axes["tire"], "rel_tire", "RMS tire deflection / passive [%]"),
                           (axes["susp"], "rel_susp", "RMS suspension deflection / passive [%]")):
        bars(ax, [(f"{g}, {c}", col, *rel(g, key, i))
                  for g, cols in (("memoryless", (MEM, MEM_R)), ("rut", (RUT, RUT_R)))
                  for i, (c, col) in enumerate(zip(("front", "rear"), cols))], 0.2)
        ax.axhline(100, color="k", lw=0.8)
        ax.set_title(title, fontsize=10)
    axes["tire"].legend(fontsize=7)
    ax = axes["paired"]
    comps = res["comparisons"]
    keys = list(comps)
    xc = np.arange(len(keys))
    series = [("heave, memoryless", MEM, "memoryless", "cg"), ("heave, rut", RUT, "rut", "cg"),
              ("pitch, memoryless", MEM_R, "memoryless", "pitch"),
              ("pitch, rut", RUT_R, "rut", "pitch")]
    for i, (lab, col, g, k) in enumerate(series):
        v = np.array([100 * comps[c][g][k]["mean"] for c in keys])
        lohi = np.array([[100 * comps[c][g][k]["ci95"][j] for c in keys] for j in (0, 1)])
        ax.bar(xc + (i - 1.5) * 0.2, v, 0.2, color=col, label=lab,
               yerr=np.abs(lohi - v[None]), capsize=2, error_kw={"elinewidth": 0.8})
    flat = {k: v.replace("\n", " ") for k, v in SHORT.items()}
    ax.set_xticks(xc, ["{}\n- {}".format(*(flat[n] for n in c.split(" - "))) for c in keys],
                  fontsize=6.5, rotation=25, ha="right")
    ax.axhline(0, color="k", lw=0.8)
    ax.set_title("paired difference, law - reference [pp of passive]\n(negative: the law "
                 "is better)", fontsize=10)
    ax.legend(fontsize=7)
    ax.grid(axis="y", alpha=0.3)
    s = res["settings"]
    fig.suptitle(f"half car, per-corner against coupled control: ISO {s['road_class']} at "
                 f"{s['speed_m_s']:g} m/s, {s['heldout']['n_roads']} held-out roads x "
                 f"{s['heldout']['duration_s']:g} s, memoryless soil against rut soil (bars: "
                 "mean, whiskers: 95 % interval over roads)", fontsize=11)
    fig.savefig(path, dpi=DPI)
    return path


if __name__ == "__main__":
    sys.exit(main())
