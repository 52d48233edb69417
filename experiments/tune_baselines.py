"""Gradient tuning against random search and CMA-ES at equal simulation budget.

For the default scenario of `jaxsus tune` (ISO C, 20 m/s, soft sandy loam,
comfort-only loss with the rattle-space and road-holding constraints), each
method tunes the full VIC vector from the untuned defaults, several seeds each;
every 10 steps / generations / rounds its incumbent is scored on the seed's
held-out roads (keys no method trains on). The budget unit is controller
road-seconds simulated for training; wall time is reported beside it, because
a gradient road-second costs more than a forward one. The gradient gets
`jaxsus tune`'s default 100 steps (budget B) and, separately, 300 steps;
random search and CMA-ES get 10 B.

    python experiments/tune_baselines.py [--seeds 0 1 2 3 4] [--methods ...] [--report-only]
                                         [--out experiments/out]

Writes tune_baselines.json (every history, resumable: finished (method, seed)
runs are kept and skipped on a rerun), tune_baselines.md (the table) and
tune_baselines.png (held-out loss against road-seconds and against wall time).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import jaxsus  # noqa: E402

jaxsus.configure()  # as the CLI: float64, one XLA device per core (before any computation)

import jaxsus as js  # noqa: E402
from jaxsus.tuning import cma_es, random_search, tune  # noqa: E402

N_ROADS, DURATION = 64, 10.0  # training roads per step / candidate (jaxsus tune's defaults)
HELD_ROADS, HELD_DURATION = 64, 10.0
GRAD_STEPS = 100  # jaxsus tune's default: the gradient's budget B
BUDGET_FACTOR = 10  # random search and CMA-ES get 10 B
POPSIZE = 10  # CMA-ES's default for 8 parameters (4 + 3 ln 8); random search rounds alike
EVERY = 10
LONG_STEPS = 300  # a longer gradient run: does it reach CMA-ES's final loss at all?
METHODS = ("gradient", "gradient_300", "cma_es", "random_search")


def run_one(method: str, seed: int) -> list[dict]:
    model = js.Model(vehicle=js.Vehicle(), terrain=js.load_soil(js.DEFAULT_SOIL),
                     controller=js.VIC())
    road = js.iso_road(js.DEFAULT_ROAD_CLASS, js.DEFAULT_SPEED)
    common = dict(n_roads=N_ROADS, n_steps=js.n_steps_for(DURATION, model.dt), seed=seed,
                  heldout=(HELD_ROADS, js.n_steps_for(HELD_DURATION, model.dt)),
                  heldout_every=EVERY)
    evals = GRAD_STEPS * BUDGET_FACTOR
    if method == "gradient":
        res = tune(model, road, steps=GRAD_STEPS, **common)
    elif method == "gradient_300":
        res = tune(model, road, steps=LONG_STEPS, **common)
    elif method == "cma_es":
        res = cma_es(model, road, generations=evals // POPSIZE, popsize=POPSIZE, **common)
    else:
        res = random_search(model, road, evaluations=evals, batch=POPSIZE, **common)
    return [r for r in res.history if "heldout_loss" in r]


def first_reach(rows, target, key="road_s"):
    for r in rows:
        if r["heldout_loss"] <= target:
            return r[key]
    return None


def have(runs, m, seeds):
    return [s for s in seeds if f"{m}/{s}" in runs]


def summarise(runs: dict, seeds) -> tuple[str, dict]:
    lines = ["| method | final held-out loss (mean, min-max over seeds) | held-out RMS acc / "
             "passive | max held-out peak, mm | training road-s | wall s |",
             "|---|---|---|---|---|---|"]
    summary = {}
    for m in METHODS:
        fin = [runs[f"{m}/{s}"][-1] for s in have(runs, m, seeds)]
        if not fin:
            continue
        loss = np.array([r["heldout_loss"] for r in fin])
        acc = np.array([r["heldout_rel_rms_body_acc"] for r in fin])
        peak = np.array([r["heldout_max_peak_susp_defl_m"] for r in fin])
        wall = np.array([r["wall_s"] for r in fin])
        summary[m] = {"final_heldout_loss": loss.tolist(), "road_s": fin[0]["road_s"],
                      "wall_s": wall.tolist(), "seeds": have(runs, m, seeds)}
        lines.append(f"| {m} ({len(fin)} seeds) | {loss.mean():.4f} "
                     f"({loss.min():.4f}-{loss.max():.4f}) | "
                     f"{100 * acc.mean():.1f} % | {1e3 * peak.max():.1f} | "
                     f"{fin[0]['road_s']:,.0f} | {wall.mean():.1f} |")
    # Budget to reach CMA-ES's final held-out loss, seed by seed.
    lines += ["", "| seed | run | CMA-ES final loss | gradient reaches it at road-s | ratio to "
              "CMA-ES's road-s | gradient's wall s then / CMA-ES's |", "|---|---|---|---|---|---|"]
    ratios = []
    for s, g_name in ((s, g) for g in ("gradient", "gradient_300") for s in seeds
                      if f"{g}/{s}" in runs and f"cma_es/{s}" in runs):
        c = runs[f"cma_es/{s}"]
        g = runs[f"{g_name}/{s}"]
        target = c[-1]["heldout_loss"]
        rs, ws = first_reach(g, target), first_reach(g, target, "wall_s")
        ratio = None if rs is None else rs / c[-1]["road_s"]
        ratios.append(ratio)
        reach = "not reached" if rs is None else f"{rs:,.0f}"
        rtxt = "-" if ratio is None else f"{ratio:.3f}"
        wtxt = "-" if ws is None else f"{ws / c[-1]['wall_s']:.2f}"
        lines.append(f"| {s} | {g_name} | {target:.4f} | {reach} | {rtxt} | {wtxt} |")
    summary["gradient_to_cma_road_s_ratio"] = ratios
    # At the gradient's whole budget B: where each baseline stands after B road-seconds.
    budget = runs[f"gradient/{seeds[0]}"][-1]["road_s"]
    lines += ["", f"At the gradient's budget ({budget:,.0f} road-s), held-out loss (mean over "
              "seeds, min-max):", "", "| method | held-out loss at B | wall s to B |",
              "|---|---|---|"]
    summary["at_gradient_budget"] = {}
    for m in METHODS:
        at = [max((r for r in runs[f"{m}/{s}"] if r["road_s"] <= budget + 1e-9),
                  key=lambda r: r["road_s"]) for s in have(runs, m, seeds)]
        if not at:
            continue
        v = np.array([r["heldout_loss"] for r in at])
        w = np.array([r["wall_s"] for r in at])
        summary["at_gradient_budget"][m] = v.tolist()
        lines.append(f"| {m} | {v.mean():.4f} ({v.min():.4f}-{v.max():.4f}) | {w.mean():.1f} |")
    return "\n".join(lines), summary


def plot(runs, seeds, path):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.5), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2, sharey=True)
    colours = {"gradient": "C0", "gradient_300": "C3", "cma_es": "C1", "random_search": "C2"}
    for m in METHODS:
        for j, s in enumerate(have(runs, m, seeds)):
            rows = runs[f"{m}/{s}"]
            y = [r["heldout_loss"] for r in rows]
            for ax, key in zip(axes, ("road_s", "wall_s")):
                ax.plot([r[key] for r in rows], y, color=colours[m], alpha=0.8, lw=1.2,
                        marker=".", label=m.replace("_", " ") if j == 0 else None)
    axes[0].set(xscale="log", xlabel="training road-seconds simulated (controller), s",
                ylabel="held-out loss (RMS acc / passive + penalties)",
                title="held-out loss against simulation budget")
    axes[1].set(xscale="log", xlabel="wall time on this machine, s",
                title="... and against wall time")
    for ax in axes:
        ax.set_ylim(0.4, 0.8)
        ax.grid(alpha=0.3, which="both")
        ax.legend()
    fig.suptitle(f"VIC tuning, ISO {js.DEFAULT_ROAD_CLASS} at {js.DEFAULT_SPEED:g} m/s on "
                 f"{js.DEFAULT_SOIL}: one line per seed and method")
    fig.savefig(path, dpi=110)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS,
                   help="methods to run (the report covers every run in the JSON)")
    p.add_argument("--report-only", action="store_true", help="run nothing: re-render")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "out"))
    args = p.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "tune_baselines.json")
    runs = json.load(open(path))["runs"] if os.path.exists(path) else {}
    for s in [] if args.report_only else args.seeds:
        for m in args.methods:
            if f"{m}/{s}" in runs:
                continue
            print(f"{m}, seed {s}", file=sys.stderr)
            runs[f"{m}/{s}"] = run_one(m, s)
            with open(path + ".tmp", "w") as fh:  # after every run: a kill loses one run
                json.dump({"runs": runs}, fh)
            os.replace(path + ".tmp", path)
    table, summary = summarise(runs, args.seeds)
    with open(path, "w") as fh:
        json.dump({"settings": {"n_roads": N_ROADS, "duration_s": DURATION,
                                "heldout_roads": HELD_ROADS, "heldout_duration_s": HELD_DURATION,
                                "gradient_steps": GRAD_STEPS, "long_steps": LONG_STEPS,
                                "budget_factor": BUDGET_FACTOR,
                                "popsize": POPSIZE, "seeds": args.seeds},
                   "summary": summary, "runs": runs}, fh, indent=0)
    with open(os.path.join(args.out, "tune_baselines.md"), "w") as fh:
        fh.write(table + "\n")
    plot(runs, args.seeds, os.path.join(args.out, "tune_baselines.png"))
    print(table)


if __name__ == "__main__":
    main()
