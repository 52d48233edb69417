"""Tuning a 204-parameter preview law against its exact analytic optimum.

On a rigid road (ISO C, 20 m/s) with the LQ objective the LQ-optimal preview law
(`jaxsus.preview_lqr`, horizon 0.2 s at 1 ms: 4 + 200 gains) is the exact optimum
of the tuned loss, so a tuner's gap to it is measured, not guessed. Each method
starts from the no-preview LQR of the same weights (continuous design, every
preview gain 0) and gets the same wall-time budget:

- gradient: `jaxsus.tuning.tune` (Adam, fresh roads each step), its step count set
  from a timed warm-up so that the cosine schedule ends at the budget;
- CMA-ES and random search on the same 204-dimensional space and loss.

Every method's incumbent is scored on held-out roads (a key no method trains on)
along the way; the analytic law is scored on the same roads.

    python experiments/preview_vs_analytic.py [--budget 600] [--weights W ...] [--quick]
                                             [--stem NAME] [--out experiments/out]

The weight sets are "comfort" (1, 3e4, 3e4) and "road_holding" (1, 268, 2.15e4, the
best no-preview LQR under the tuning constraints of experiments/lqr_pareto.py).
`--stem` names the outputs (default preview_vs_analytic), so that one weight set's
run does not overwrite another's: the docs show preview_vs_analytic.* (comfort, 600 s
per method) and preview_vs_analytic_road_holding.* (`--weights road_holding --stem
preview_vs_analytic_road_holding`). Seeds: training and held-out keys from seed 0.

Writes preview_vs_analytic.json (every history), preview_vs_analytic.md (the
table) and preview_vs_analytic.png (held-out gap against wall time and against
road-seconds; the tuned preview kernel against the analytic one).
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

import jax.numpy as jnp  # noqa: E402

import jaxsus as js  # noqa: E402
from jaxsus.tuning import (LQObjective, PreviewSpace, batched_terms, cma_es,  # noqa: E402
                           heldout_roads, random_search, tune)

WEIGHTS = {"comfort": (1.0, 3e4, 3e4), "road_holding": (1.0, 268.0, 2.15e4)}
HORIZON, DT = 0.2, 1e-3
N_ROADS, DURATION = 64, 2.0  # training roads per step / candidate
HELD_ROADS, HELD_DURATION = 64, 10.0
LR = 0.1


def run(weights, budget: float, quick: bool, seed: int = 0) -> dict:
    q = WEIGHTS[weights]
    road = js.iso_road("C", 20.0)
    ana = js.preview_lqr(None, *q, horizon=HORIZON, dt=DT).controller()
    start = js.Preview(K=js.LQR.design(None, *q).K, K_preview=np.zeros(ana.preview_steps),
                       dt=DT)
    model = js.Model(terrain=js.Rigid(), controller=start)
    objective = LQObjective(*q)
    space = PreviewSpace.for_preview(start)
    n_roads, n_steps = (8, 500) if quick else (N_ROADS, js.n_steps_for(DURATION, DT))
    held_shape = (8, 1000) if quick else (HELD_ROADS, js.n_steps_for(HELD_DURATION, DT))
    held = (heldout_roads(seed, road, *held_shape, DT),)
    score = batched_terms(space, objective, model)
    J_ana = float(score(jnp.asarray(space.from_controller(ana))[None], held)["loss"][0])
    J_start = float(score(jnp.asarray(space.from_controller(start))[None], held)["loss"][0])
    common = dict(objective=objective, n_roads=n_roads, n_steps=n_steps, seed=seed,
                  heldout=held_shape, progress=False)
    # Time a few gradient steps (after compiling) to size the schedule to the budget.
    tune(model, road, steps=2, lr=LR, **common)
    t = time.perf_counter()
    tune(model, road, steps=3, lr=LR, **common)
    per_step = (time.perf_counter() - t) / 3
    steps = max(10, int(budget / per_step))
    every = max(1, steps // 20)
    out = {"weights": list(q), "analytic_heldout": J_ana, "start_heldout": J_start,
           "gradient_step_s": per_step, "budget_s": budget, "methods": {}}
    runs = {
        "gradient": lambda: tune(model, road, steps=steps, lr=LR, heldout_every=every,
                                 time_budget=budget * 1.05, **common),
        "cma_es": lambda: cma_es(model, road, generations=100000, sigma0=0.5,
                                 heldout_every=5, time_budget=budget, **common),
        "random_search": lambda: random_search(model, road, evaluations=10**7, batch=16,
                                               heldout_every=5, time_budget=budget, **common),
    }
    for name, f in runs.items():
        t = time.perf_counter()
        res = f()
        wall = time.perf_counter() - t
        rows = [r for r in res.history if "heldout_loss" in r]
        final = rows[-1]["heldout_loss"]
        out["methods"][name] = {
            "final_heldout": final, "gap": final / J_ana - 1, "wall_s": wall,
            "trace": [{"wall_s": r["wall_s"], "road_s": r["road_s"],
                       "heldout": r["heldout_loss"]} for r in rows],
            "K": np.asarray(res.vic.K).tolist(),
            "K_preview": np.asarray(res.vic.K_preview).tolist()}
        print(f"{weights}: {name} held-out {final:.4f}, gap {100 * (final / J_ana - 1):.2f} % "
              f"in {wall:.0f} s", flush=True)
    out["analytic"] = {"K": np.asarray(ana.K).tolist(),
                       "K_preview": np.asarray(ana.K_preview).tolist()}
    return out


def _plot(results: dict, path: str) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13, 4 * len(results)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(results), 3, squeeze=False)
    for (w, r), (a_t, a_r, a_k) in zip(results.items(), axes):
        for name, m in r["methods"].items():
            gap = [100 * (p["heldout"] / r["analytic_heldout"] - 1) for p in m["trace"]]
            a_t.semilogy([p["wall_s"] for p in m["trace"]], gap, "o-", ms=3, label=name)
            a_r.semilogy([p["road_s"] for p in m["trace"]], gap, "o-", ms=3, label=name)
        for a, xl in ((a_t, "training wall time [s]"), (a_r, "training road-seconds [s]")):
            a.axhline(2.0, color="k", ls=":", lw=0.8, label="2 % of the analytic optimum")
            a.set(xlabel=xl, ylabel="held-out LQ cost above the analytic law [%]",
                  title=f"weights {w} {tuple(r['weights'])}")
            a.grid(True, which="both", alpha=0.3)
            a.legend(fontsize=8)
        j = np.arange(1, len(r["analytic"]["K_preview"]) + 1) * DT
        a_k.plot(j, r["analytic"]["K_preview"], "k-", lw=2, label="analytic (preview_lqr)")
        for name, m in r["methods"].items():
            a_k.plot(j, m["K_preview"], lw=1, label=name)
        a_k.set(xlabel="preview time j dt [s]", ylabel="K_j [N/m]",
                title="preview kernel: tuned against analytic")
        a_k.grid(True, alpha=0.3)
        a_k.legend(fontsize=8)
    fig.savefig(path, dpi=100)


def _table(results: dict) -> str:
    lines = ["| weights | method | held-out LQ cost | gap to analytic | training wall s | "
             "first within 2 %, training s | total wall s (with held-out scoring) |",
             "|---|---|---|---|---|---|---|"]
    for w, r in results.items():
        J = r["analytic_heldout"]
        lines.append(f"| {w} | analytic (preview_lqr) | {J:.4f} | 0 | - | - | - |")
        lines.append(f"| {w} | start (LQR, no preview) | {r['start_heldout']:.4f} | "
                     f"{100 * (r['start_heldout'] / J - 1):.1f} % | - | - | - |")
        for name, m in r["methods"].items():
            first = next((p["wall_s"] for p in m["trace"] if p["heldout"] <= 1.02 * J), None)
            first = "not reached" if first is None else f"{first:.0f}"
            lines.append(f"| {w} | {name} | {m['final_heldout']:.4f} | {100 * m['gap']:.2f} % "
                         f"| {m['trace'][-1]['wall_s']:.0f} | {first} | {m['wall_s']:.0f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--budget", type=float, default=600.0, help="wall time per method, s")
    p.add_argument("--weights", nargs="+", default=list(WEIGHTS), choices=list(WEIGHTS))
    p.add_argument("--quick", action="store_true", help="tiny sizes, a smoke run")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "out"))
    p.add_argument("--stem", default="preview_vs_analytic",
                   help="output file name stem (default preview_vs_analytic)")
    p.add_argument("--report-only", action="store_true",
                   help="measure nothing: re-render the table and figure from the JSON")
    args = p.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    stem = os.path.join(args.out, args.stem + ("_quick" if args.quick else ""))
    if args.report_only:
        with open(stem + ".json") as fh:
            results = json.load(fh)
        args.budget = next(iter(results.values()))["budget_s"]
    else:
        results = {w: run(w, args.budget, args.quick) for w in args.weights}
        with open(stem + ".json", "w") as fh:
            json.dump(results, fh, indent=1)
    with open(stem + ".md", "w") as fh:
        cmd = f"--budget {args.budget:g}"
        if args.stem != "preview_vs_analytic":
            cmd += f" --weights {' '.join(results)} --stem {args.stem}"
        fh.write(f"Generated by `python experiments/preview_vs_analytic.py {cmd}`; rigid road, "
                 f"ISO C, 20 m/s, horizon {HORIZON} s, "
                 f"dt {DT} s.\n\n" + _table(results) + "\n")
    _plot(results, stem + ".png")
    print(_table(results))
    print(f"wrote {stem}.json, .md, .png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
