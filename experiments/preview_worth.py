"""How much preview is worth: the LQ-optimal cost against the horizon, and sensor noise.

The preview experiment 2 of docs/tuning.md, on the rigid road (ISO C, 20 m/s), where
`jaxsus.preview_lqr`
is the exact optimum of the LQ cost q1 ms(a_s) + q2 ms(z_s - z_u) + q3 ms(tire):

- for each horizon T_p in 0 ... 0.5 s (dt 1 ms, so up to 500 previewed samples) and each
  weight set, the analytic design and two numbers for it: its closed-form stationary cost
  per period, sigma_w^2 P[-1, -1] (P the augmented Riccati solution, sigma_w^2 the road's
  one-period innovation variance: the road generator's Ornstein-Uhlenbeck step), and its
  LQ cost simulated on held-out roads (`jaxsus.simulate`, the law as the `Preview`
  controller runs it: the small gain on the absolute road level dropped);
- sensor noise: the same designs (made for a noise-free sensor) run with white noise of
  standard deviation sigma_p on every previewed sample (`Preview.sigma_p`, its own key),
  the held-out LQ cost against sigma_p and the horizon.

Every law of one noise level runs in one compiled batch: the shorter kernels are padded
with zero gains to the longest horizon (the same law).

    python experiments/preview_worth.py [--horizons 0 0.01 ... 0.5] [--sigmas 0 ...]
                                        [--weights comfort road_holding] [--quick]
                                        [--out experiments/out]

Seeds: held-out roads of `jaxsus tune`'s seed 0 (a key no tuning run trains on),
preview noise seed 0. Writes preview_worth.json, preview_worth.md and preview_worth.png
(`_quick` appended with --quick). SI units throughout (s, m, N/m).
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

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import jaxsus as js  # noqa: E402
from jaxsus._progress import Progress  # noqa: E402
from jaxsus._road import _ou_step  # noqa: E402
from jaxsus.tuning import LQObjective, heldout_roads  # noqa: E402

WEIGHTS = {"comfort": (1.0, 3e4, 3e4), "road_holding": (1.0, 268.0, 2.15e4)}
HORIZONS = (0.0, 0.01, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5)  # s
SIGMAS = (0.0, 5e-4, 1e-3, 2e-3, 5e-3)  # m
DT, SEED = 1e-3, 0
HELD_ROADS, HELD_DURATION = 64, 10.0


def closed_form_cost(design, road, dt) -> float:
    """The stationary LQ cost per period of the optimal law: sigma_w^2 P[-1, -1] (the road's
    innovation enters the last entry of the augmented state)."""
    _, step_sd = _ou_step(road, dt)
    return float(step_sd) ** 2 * float(design.P[-1, -1])


def run(weights: str, horizons, sigmas, n_roads: int, duration: float) -> dict:
    q = WEIGHTS[weights]
    road = js.iso_road("C", 20.0)
    objective = LQObjective(*q)
    designs = [js.preview_lqr(None, *q, horizon=h, dt=DT) for h in horizons]
    n_max = max(len(d.K_preview) for d in designs)
    K = jnp.asarray(np.stack([d.K for d in designs]))
    Kp = jnp.asarray(np.stack([np.pad(d.K_preview, (0, n_max - len(d.K_preview)))
                               for d in designs]))
    held = heldout_roads(SEED, road, n_roads, js.n_steps_for(duration, DT), DT)
    base = js.Model(terrain=js.Rigid(), controller=js.Passive(), dt=DT)

    def batch(sigma):
        def one(k, kp):
            ctrl = js.Preview(K=k, K_preview=kp, dt=DT, sigma_p=sigma, noise_seed=SEED)
            m = js.simulate(_with(base, ctrl), held).metrics
            return objective.terms(m)["loss"]
        return jax.jit(jax.vmap(one))(K, Kp)

    out = {"weights": list(q), "horizons_s": list(horizons), "sigmas_m": list(sigmas),
           "closed_form": [closed_form_cost(d, road, DT) for d in designs],
           "n_preview": [len(d.K_preview) for d in designs],
           "level_gain": [d.level_gain for d in designs], "simulated": {}, "wall_s": {}}
    bar = Progress(len(sigmas), f"{weights}: noise levels", "batches")
    for i, s in enumerate(sigmas):
        t = time.perf_counter()
        out["simulated"][f"{s:g}"] = np.asarray(batch(float(s))).tolist()
        out["wall_s"][f"{s:g}"] = time.perf_counter() - t
        bar.update(i + 1)
    bar.close()
    return out


def _with(model, ctrl):
    import equinox as eqx
    return eqx.tree_at(lambda m: m.controller, model, ctrl)


def _table(results: dict, n_roads: int, duration: float) -> str:
    lines = []
    for w, r in results.items():
        J0 = r["closed_form"][0]
        sim0 = r["simulated"]["0"]
        lines += [f"**Weights {w} {tuple(r['weights'])}** (LQ cost, closed form: the optimal "
                  f"law's stationary cost; simulated: the `Preview` law on {n_roads} held-out "
                  f"roads x {duration:g} s)", "",
                  "| horizon, s | previewed samples | closed-form cost | relative to no "
                  "preview | simulated cost, noise-free | " + " | ".join(
                      f"simulated, sigma_p {1e3 * float(s):g} mm" for s in r["simulated"]
                      if float(s) > 0) + " |",
                  "|---" * (5 + sum(float(s) > 0 for s in r["simulated"])) + "|"]
        for i, h in enumerate(r["horizons_s"]):
            cells = [f"{h:g}", str(r["n_preview"][i]), f"{r['closed_form'][i]:.4f}",
                     f"{100 * r['closed_form'][i] / J0:.1f} %", f"{sim0[i]:.4f}"]
            cells += [f"{v[i]:.4f}" for s, v in r["simulated"].items() if float(s) > 0]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def _plot(results: dict, path: str) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 4.2 * len(results)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(results), 2, squeeze=False)
    for (w, r), (a1, a2) in zip(results.items(), axes):
        h = np.asarray(r["horizons_s"])
        J0 = r["closed_form"][0]
        a1.plot(h, np.asarray(r["closed_form"]) / J0, "k-", lw=2,
                label="closed form (optimal law, stationary)")
        a1.plot(h, np.asarray(r["simulated"]["0"]) / J0, "o", color="C0",
                label="simulated on held-out roads (level gain dropped)")
        a1.set(xlabel="preview horizon T_p [s]", ylabel="LQ cost / cost without preview [-]",
               title=f"{w} weights ({', '.join(f'{x:g}' for x in r['weights'])}): "
               "value of preview", ylim=(0, None))
        a1.grid(alpha=0.3)
        a1.legend(fontsize=8)
        for i, (s, v) in enumerate(r["simulated"].items()):
            a2.plot(h, np.asarray(v) / J0, "o-", ms=3, color=f"C{i}",
                    label=f"sigma_p = {1e3 * float(s):g} mm")
        a2.axhline(r["simulated"]["0"][0] / J0, color="k", ls=":", lw=1,
                   label="no preview (simulated)")
        a2.set(xlabel="preview horizon T_p [s]",
               ylabel="simulated LQ cost / no-preview cost (closed form) [-]",
               title="preview sensor noise sigma_p (law designed noise-free)")
        a2.grid(alpha=0.3)
        a2.legend(fontsize=8)
    fig.savefig(path, dpi=100)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--horizons", type=float, nargs="+", default=list(HORIZONS),
                   help="preview horizons, s (whole numbers of 1 ms periods)")
    p.add_argument("--sigmas", type=float, nargs="+", default=list(SIGMAS),
                   help="preview sensor noise standard deviations, m (0 first: noise-free)")
    p.add_argument("--weights", nargs="+", default=list(WEIGHTS), choices=list(WEIGHTS))
    p.add_argument("--quick", action="store_true",
                   help="tiny sizes (3 short horizons, 2 noise levels, 4 roads x 1 s): a smoke run")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "out"))
    p.add_argument("--report-only", action="store_true",
                   help="measure nothing: re-render the table and figure from the JSON")
    args = p.parse_args(argv)
    if args.quick:
        args.horizons, args.sigmas = [0.0, 0.005, 0.01], [0.0, 1e-3]
        n_roads, duration = 4, 1.0
    else:
        n_roads, duration = HELD_ROADS, HELD_DURATION
    if 0.0 not in args.sigmas:
        args.sigmas = [0.0] + list(args.sigmas)
    args.sigmas = [0.0] + [s for s in args.sigmas if s != 0.0]
    if args.horizons[0] != 0.0:
        args.horizons = [0.0] + [h for h in args.horizons if h != 0.0]
    os.makedirs(args.out, exist_ok=True)
    stem = os.path.join(args.out, "preview_worth" + ("_quick" if args.quick else ""))
    if args.report_only:
        with open(stem + ".json") as fh:
            data = json.load(fh)
        results, wall = data["results"], data["wall_s"]
        n_roads, duration = data["held_roads"], data["held_duration_s"]
    else:
        t0 = time.perf_counter()
        results = {w: run(w, args.horizons, args.sigmas, n_roads, duration)
                   for w in args.weights}
        wall = time.perf_counter() - t0
        with open(stem + ".json", "w") as fh:
            json.dump({"results": results, "wall_s": wall, "held_roads": n_roads,
                       "held_duration_s": duration, "dt_s": DT, "seed": SEED}, fh, indent=1)
    table = _table(results, n_roads, duration)
    with open(stem + ".md", "w") as fh:
        fh.write(f"Generated by `python experiments/preview_worth.py"
                 f"{' --quick' if args.quick else ''}` in {wall:.0f} s; rigid road, ISO C, "
                 f"20 m/s, dt {DT:g} s, held-out seed {SEED}.\n\n" + table)
    _plot(results, stem + ".png")
    print(table)
    print(f"wrote {stem}.json, .md, .png ({wall:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
