"""What the half car's wheelbase preview is worth, rigid and soft, at equal constraints.

ISO C at 20 m/s, the default half car (N_L = 169). On each terrain (rigid; the default
soil sandy_loam_15) the laws are scored on the same held-out roads:

- the coupled half-car LQR without preview (`half_car_preview_lqr(..., wheelbase=False)`)
  and the coupled LQ law with the rear's free wheelbase preview (no sensor), designed on
  the rigid model on rigid ground and on the linearised soft model on the soil (the tire
  in series with the soil, k_t = k_eq of `jaxsus.frf.linearise`); each family's weights
  q = (1, q2, q3) are the grid point with the lowest body objective (RMS heave
  acceleration at the centre of mass / passive + RMS pitch acceleration / passive) that
  keeps both per-corner constraints on separate selection roads: rattle (peak |z_s -
  z_u| <= 75 mm at each corner) and road holding (each corner's RMS tire deflection no
  worse than passive's, with 2 standard errors to spare as the tuner holds it). The
  wheelbase law is also shown at the no-preview law's weights (the preview alone) and,
  on the soil, designed on the rigid model;
- two laws tuned with `jaxsus tune --vehicle half --preview-horizon 0` (the default
  half-car objective above, the same two per-corner constraints by the augmented
  Lagrangian, 50 steps of 8 fresh 5 s roads): the coupled law (`--controller coupled`,
  2 x 8 state and 2 x 169 road gains) from the no-preview coupled LQR, and the per-corner
  wheelbase law (`--controller wheelbase`: each corner's 4 state gains, the rear's 169
  road gains between the axles) from the per-corner LQR at the same weights.

    python experiments/half_car_wheelbase.py [--steps 50] [--quick] [--out experiments/out]

Writes half_car_wheelbase.json (every law's held-out means and the grid), half_car_wheelbase.md
(the table), half_car_wheelbase.png (comfort and constraints per ground) and the tuning
runs' folders half_car_wheelbase/GROUND/coupled and .../wheelbase (heldout.json,
coupled_tuned.json or wheelbase_tuned.json, ...). --quick: tiny sizes, outputs with the
suffix _quick.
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

jaxsus.configure()  # as the CLI: float64, one XLA device per core

import jaxsus as js  # noqa: E402
from jaxsus.tuning import heldout_roads, train_roads  # noqa: E402

RATTLE = 0.075  # m: the tuner's default rattle space (per corner)
SELECTION_SEED = 99  # the selection roads: train_roads(99, 0, ...), no tuning step's
Q2_GRID = (268.0, 3e3, 3e4)  # 1/m^2
Q3_GRID = (2.15e4, 1e5, 2e5, 3e5, 4e5, 6e5, 1e6)  # 1/m^2
CORNER = {"front": 0, "rear": 1}
MARGIN_SE = 2.0  # the selection keeps road holding with 2 standard errors to spare (the tuner's)


def summarise(m: dict, p: dict, margin_se: float = 0.0) -> dict:
    """Means over roads (SI units): body and corner comfort, the constraints' values;
    `holds`: both constraints, road holding with `margin_se` standard errors to spare."""
    def rel(k):  # mean over roads of the per-road ratio to passive, per corner or body
        return np.mean(np.asarray(m[k]) / np.asarray(p[k]), axis=0)
    r = np.asarray(m["rms_tire_defl"]) / np.asarray(p["rms_tire_defl"])
    se = np.std(r, axis=0, ddof=1) / np.sqrt(r.shape[0]) if r.shape[0] > 1 else 0.0 * r[0]
    out = {k: float(np.mean(m[k])) for k in ("rms_acc_cg", "rms_acc_pitch")}
    for c, i in CORNER.items():
        out[f"rms_body_acc_{c}"] = float(np.mean(np.asarray(m["rms_body_acc"])[:, i]))
        out[f"peak_susp_defl_{c}_m"] = float(np.max(np.asarray(m["peak_susp_defl"])[:, i]))
        out[f"rel_rms_tire_defl_{c}"] = float(rel("rms_tire_defl")[i])
        out[f"mean_abs_power_{c}_w"] = float(np.mean(np.asarray(m["mean_abs_power"])[:, i]))
    out["objective"] = float(rel("rms_acc_cg") + rel("rms_acc_pitch"))
    out["holds"] = bool(max(out["peak_susp_defl_front_m"], out["peak_susp_defl_rear_m"])
                        <= RATTLE and np.all(r.mean(axis=0) + margin_se * se <= 1.0))
    return out


FIGSIZE = (12, 8)  # in, at 110 dpi
COMFORT = (("rms_acc_cg", "heave acc.\nCoM"), ("rms_acc_pitch", "pitch acc."),
           ("rms_body_acc_rear", "rear body\nacc."), ("rms_body_acc_front", "front body\nacc."))


def law_colour(name: str) -> str:
    """One colour per kind of law (the same on both grounds)."""
    if name.startswith("tuned"):
        return "tab:red" if "coupled" in name else "tab:purple"
    if "rigid-model" in name:
        return "tab:orange"
    if "at the no-preview q" in name:
        return "tab:blue"
    return "tab:cyan" if "wheelbase" in name else "0.35"


def plot(res: dict, path: str) -> str:
    """Per ground: comfort relative to the no-preview coupled LQR (top) and each
    per-corner constraint's held-out value as a share of its bound (bottom)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=FIGSIZE, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 2)
    cons = [(f"peak_susp_defl_{c}_m", f"rattle\n{c}", 1 / RATTLE) for c in CORNER] + [
        (f"rel_rms_tire_defl_{c}", f"road holding\n{c}", 1.0) for c in CORNER]
    for j, (terr, r) in enumerate(res["terrains"].items()):
        laws = r["laws"]
        base = laws["coupled LQR, no preview"]
        w = 0.8 / len(laws)
        for k, (name, s) in enumerate(laws.items()):
            x = np.arange(len(COMFORT)) + (k - (len(laws) - 1) / 2) * w
            label = name.removeprefix("coupled ").replace(" (also its own best)", "")
            axes[0, j].bar(x, [100 * s[key] / base[key] for key, _ in COMFORT], w,
                           color=law_colour(name), label=label)
            x = np.arange(len(cons)) + (k - (len(laws) - 1) / 2) * w
            axes[1, j].bar(x, [100 * s[key] * scale for key, _, scale in cons], w,
                           color=law_colour(name), label=label)
        axes[0, j].set_xticks(np.arange(len(COMFORT)), [lab for _, lab in COMFORT])
        axes[0, j].set(title=f"{terr} ground: RMS comfort (held-out mean)",
                       ylabel="% of the no-preview coupled LQR")
        axes[1, j].set_xticks(np.arange(len(cons)), [c[1] for c in cons])
        axes[1, j].set(title=f"{terr} ground: per-corner constraints (held-out)",
                       ylabel="% of the bound (75 mm; passive's RMS)")
        for ax in axes[:, j]:
            ax.axhline(100, color="k", lw=0.8)
            ax.grid(alpha=0.3, axis="y")
    handles, labels = axes[0, -1].get_legend_handles_labels()  # the soil's: every law
    fig.legend(handles, labels, loc="outside lower center", ncol=3, fontsize=8)
    fig.suptitle("half car, ISO C at 20 m/s: what the rear's free wheelbase preview is worth")
    fig.savefig(path, dpi=110)
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=50, help="tuning steps per terrain")
    p.add_argument("--n-roads", type=int, default=8, help="training roads per step")
    p.add_argument("--duration", type=float, default=5.0, help="s per training road")
    p.add_argument("--select-roads", type=int, default=8)
    p.add_argument("--held-roads", type=int, default=8)
    p.add_argument("--held-duration", type=float, default=5.0, help="s (also selection roads)")
    p.add_argument("--quick", action="store_true", help="a smoke run (tiny sizes)")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "out"))
    a = p.parse_args(argv)
    q2_grid, q3_grid = Q2_GRID, Q3_GRID
    if a.quick:
        a.steps, a.n_roads, a.duration = 2, 1, 0.2
        a.select_roads, a.held_roads, a.held_duration = 2, 2, 0.5
        q2_grid, q3_grid = Q2_GRID[-1:], Q3_GRID[:2]
    stem = "half_car_wheelbase" + ("_quick" if a.quick else "")
    os.makedirs(a.out, exist_ok=True)
    hc = js.HalfCar()
    n_l, dt = hc.delay_steps, hc.dt
    road = js.iso_road("C", hc.speed)
    n_held = js.n_steps_for(a.held_duration, dt)
    select = train_roads(SELECTION_SEED, 0, road, a.select_roads, n_held + n_l, dt)
    held = heldout_roads(0, road, a.held_roads, n_held + n_l, dt)  # jaxsus tune's, seed 0
    soil = js.get_soil(js.DEFAULT_SOIL)
    t0 = time.perf_counter()
    res = {"settings": {"road": "ISO C", "speed_m_s": hc.speed, "delay_steps": n_l,
                        "wheelbase_eff_m": hc.wheelbase_eff, "soil": soil.name,
                        "rattle_m": RATTLE, "q1": 1.0, "q2_grid": list(q2_grid),
                        "q3_grid": list(q3_grid), "select_roads": a.select_roads,
                        "held_roads": a.held_roads, "held_duration_s": a.held_duration,
                        "steps": a.steps, "n_roads": a.n_roads, "duration_s": a.duration},
           "terrains": {}}
    rows = []
    for terr_name, terrain in (("rigid", js.Rigid()), ("soft", soil)):
        model = js.Model(vehicle=hc, terrain=terrain)

        def metrics(ctrl, roads, model=model):
            return js.simulate(js.Model(vehicle=hc, terrain=model.terrain, controller=ctrl),
                               roads).metrics.as_dict()
        k_eq = None if terr_name == "rigid" else np.asarray(js.frf.linearise(model).k_eq)
        p_sel, p_held = metrics(js.Passive(), select), metrics(js.Passive(), held)

        def design(q, wheelbase, k_t=k_eq):
            return js.half_car_preview_lqr(hc, *q, wheelbase=wheelbase, k_t=k_t).controller()
        grid, best = [], {}
        for wb in (False, True):
            for q2 in q2_grid:
                for q3 in q3_grid:
                    q = (1.0, q2, q3)
                    s = summarise(metrics(design(q, wb), select), p_sel, MARGIN_SE)
                    grid.append({"wheelbase": wb, "q": q, **s})
            fam = [g for g in grid if g["wheelbase"] == wb]
            ok = [g for g in fam if g["holds"]] or fam  # none holds: the best overall (flagged)
            best[wb] = min(ok, key=lambda g: g["objective"])["q"]
        print(f"{terr_name}: grid done ({time.perf_counter() - t0:.0f} s); no preview q = "
              f"{best[False]}, wheelbase q = {best[True]}", flush=True)
        own = best[True] == best[False]
        laws = {"coupled LQR, no preview": (design(best[False], False), best[False]),
                "coupled LQ + wheelbase preview, at the no-preview q"
                + (" (also its own best)" if own else ""):
                    (design(best[False], True), best[False])}
        if not own:
            laws["coupled LQ + wheelbase preview, its own best q"] = (
                design(best[True], True), best[True])
        if k_eq is not None:
            laws["coupled LQ + wheelbase preview, rigid-model design, at the no-preview q"] = (
                js.half_car_preview_lqr(hc, *best[False]).controller(), best[False])
        # the tuned laws: jaxsus tune on this terrain, the coupled law from the no-preview
        # coupled LQR, the per-corner wheelbase law from the per-corner LQR (same weights)
        tune_argv, tune_s = {}, {}
        for ctrl in ("coupled", "wheelbase"):
            folder = os.path.join(a.out, stem, terr_name, ctrl)
            os.makedirs(folder, exist_ok=True)
            argv_tune = ["tune", "--vehicle", "half", "--controller", ctrl,
                         "--preview-horizon", "0", "--terrain", terr_name, "--soil", soil.name,
                         "--lq-weights", *(f"{q:g}" for q in best[False])]
            if ctrl == "coupled":
                init = os.path.join(a.out, stem, f"{terr_name}_start.json")
                with open(init, "w") as fh:
                    json.dump(laws["coupled LQR, no preview"][0].to_dict(), fh, indent=1)
                argv_tune += ["--init", init]
            argv_tune += ["--steps", str(a.steps), "--n-roads", str(a.n_roads),
                          "--duration", f"{a.duration:g}", "--rattle", f"{RATTLE:g}",
                          "--n-heldout", str(a.held_roads), "--heldout-duration",
                          f"{a.held_duration:g}", "--heldout-every", "0", "--seed", "0",
                          "--out", folder, "--no-progress"]
            if os.path.exists(os.path.join(folder, "checkpoint.npz")):
                os.remove(os.path.join(folder, "checkpoint.npz"))  # a fresh run each time
            t1 = time.perf_counter()
            from jaxsus.cli import main as cli
            if cli(argv_tune) != 0:
                raise SystemExit(f"jaxsus {' '.join(argv_tune)} failed")
            tune_s[ctrl] = time.perf_counter() - t1
            os.remove(os.path.join(folder, "checkpoint.npz"))  # the run is done: no resume
            tuned_file = os.path.join(folder, f"{ctrl}_tuned.json")
            if ctrl == "coupled":
                laws[f"tuned coupled law (jaxsus tune, {a.steps} steps)"] = (
                    js.CoupledPreview.from_json(tuned_file), None)
            else:
                laws[f"tuned per-corner wheelbase law (jaxsus tune, {a.steps} steps)"] = (
                    js.Preview.from_json(tuned_file), None)
            tune_argv[ctrl] = [os.path.relpath(x, a.out) if x.startswith(a.out) else x
                               for x in argv_tune[:-3]] + ["..."]
        scores = {name: {"q": q, **summarise(metrics(c, held), p_held)}
                  for name, (c, q) in laws.items()}
        res["terrains"][terr_name] = {"k_eq_n_per_m": None if k_eq is None else k_eq.tolist(),
                                      "grid": grid, "best_q": {"no_preview": best[False],
                                                               "wheelbase": best[True]},
                                      "laws": scores,
                                      "tune_argv": tune_argv,  # paths relative to --out
                                      "tune_wall_s": tune_s}
        base = scores["coupled LQR, no preview"]
        for name, s in scores.items():
            q = "tuned" if s["q"] is None else "(1, {:g}, {:g})".format(*s["q"][1:])
            cells = [f"{100 * s[k] / base[k]:.1f} %" for k in ("rms_acc_cg", "rms_acc_pitch",
                                                        "rms_body_acc_rear",
                                                        "rms_body_acc_front")]
            if s is base:
                cells = [f"{base['rms_acc_cg']:.3f} m/s^2", f"{base['rms_acc_pitch']:.3f} rad/s^2",
                         f"{base['rms_body_acc_rear']:.3f} m/s^2",
                         f"{base['rms_body_acc_front']:.3f} m/s^2"]
            rows.append(
                f"| {terr_name} | {name} | {q} | " + " | ".join(cells)
                + f" | {1e3 * s['peak_susp_defl_front_m']:.1f} / "
                f"{1e3 * s['peak_susp_defl_rear_m']:.1f} | "
                f"{100 * s['rel_rms_tire_defl_front']:.1f} / "
                f"{100 * s['rel_rms_tire_defl_rear']:.1f} | "
                f"{s['mean_abs_power_front_w']:.0f} / {s['mean_abs_power_rear_w']:.0f} | "
                f"{'yes' if s['holds'] else 'no'} | {s['objective']:.3f} |")
        print(f"{terr_name} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    res["wall_s"] = time.perf_counter() - t0
    with open(os.path.join(a.out, f"{stem}.json"), "w") as fh:
        json.dump(res, fh, indent=1)
    head = ("| ground | law | q = (q1, q2, q3) | rms_acc_cg | rms_acc_pitch | rear rms_body_acc "
            "| front rms_body_acc | peak susp. defl. front / rear (mm, bound 75) | RMS tire "
            "defl. / passive front / rear (%, bound 100) | mean abs power front / rear (W) "
            "| both constraints hold | heave + pitch objective (vs passive, 2 = passive) |\n"
            + "|---" * 12 + "|\n")
    text = (f"ISO C at {hc.speed:g} m/s, the default half car (N_L = {n_l}, L_eff = "
            f"{hc.wheelbase_eff:.3f} m), rigid ground and {soil.name}; {a.held_roads} "
            f"held-out roads of {a.held_duration:g} s (jaxsus tune's, seed 0). The comfort "
            "columns are means over the roads relative to the no-preview coupled LQR on the "
            "same ground (its row: absolute values); the constraints are per corner, the "
            "peak over the roads and the mean of the per-road ratio to passive. The LQ "
            f"weights are the best of the grid q2 in {{{', '.join(f'{q:g}' for q in q2_grid)}}}"
            f" x q3 in {{{', '.join(f'{q:g}' for q in q3_grid)}}} (q1 = 1) keeping both "
            f"constraints on {a.select_roads} other roads (road holding with "
            f"{MARGIN_SE:g} standard errors to spare, as the tuner); the tuned laws: "
            f"{a.steps} steps "
            f"of {a.n_roads} fresh {a.duration:g} s roads each, the coupled law from the "
            "no-preview coupled LQR, the per-corner wheelbase law from the per-corner LQR "
            "at the same q "
            "(`python experiments/half_car_wheelbase.py`).\n\n")
    with open(os.path.join(a.out, f"{stem}.md"), "w") as fh:
        fh.write(text + head + "\n".join(rows) + "\n")
    print(head + "\n".join(rows))
    plot(res, os.path.join(a.out, f"{stem}.png"))
    print(f"done in {res['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
