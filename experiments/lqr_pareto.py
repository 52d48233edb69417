"""The LQR family's comfort / road-holding / power front on held-out roads, with the VICs on it.

The paper's LQR cost is q1 a_s^2 + q2 (z_s - z_u)^2 + q3 (z_u - z_r)^2 with
R = q1 D'D (no separate effort weight), so scaling all three weights leaves
the gain unchanged: the family is two-dimensional (q2/q1, q3/q1) and a dense
log grid covers it exhaustively (no gradient search is needed to find its
best member). Every design is simulated on the held-out roads of `jaxsus
tune`'s seed 0 (ISO C, 20 m/s, sandy loam, 64 roads x 10 s) beside the
untuned VIC, the gradient-tuned VIC and the fixed-impedance tune (both tuned
here with `jaxsus.tuning.tune`'s defaults, cached in the output folder).

    python experiments/lqr_pareto.py [--n-grid 22] [--out experiments/out]

Writes lqr_pareto.json, lqr_pareto.md and lqr_pareto.png.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, os.path.dirname(__file__))

import jaxsus  # noqa: E402

jaxsus.configure()  # as the CLI: float64, one XLA device per core (before any computation)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from common import (HELD_DURATION, HELD_ROADS, default_model, heldout, relative,  # noqa: E402
                    tuned_vic, with_controller)

import jaxsus as js  # noqa: E402
from jaxsus._progress import Progress  # noqa: E402
from jaxsus.tuning import DEFAULT_RATTLE  # noqa: E402

RATIO_RANGE = (1e-1, 1e7)  # q2/q1 and q3/q1, s^-4 (paper: 1000/0.8 = 1250 for both)


def front_2d(x, y):
    """Indices of the lower-left (both minimised) non-dominated points, sorted by x."""
    idx = np.argsort(x)
    keep, best = [], np.inf
    for i in idx:
        if y[i] < best:
            keep.append(i)
            best = y[i]
    return np.array(keep, int)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--n-grid", type=int, default=22, help="grid points per weight ratio")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "out"))
    args = p.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    model = default_model()
    vehicle = model.vehicle
    held = heldout(model)
    with_c = lambda c: with_controller(model, c)
    passive = js.simulate(with_c(js.Passive()), held).metrics

    points = {"VIC untuned": js.VIC(), "VIC tuned": tuned_vic(args.out),
              "VIC fixed impedance (tuned)": tuned_vic(args.out, fixed=True),
              "LQR paper weights": js.LQR.design(vehicle)}
    marked = {name: relative(js.simulate(with_c(c), held).metrics, passive)
              for name, c in points.items()}

    ratios = np.geomspace(*RATIO_RANGE, args.n_grid)
    designs, gains = [], []
    for r2 in ratios:
        for r3 in ratios:
            try:
                gains.append(np.asarray(js.LQR.design(vehicle, 1.0, r2, r3).K))
                designs.append((float(r2), float(r3)))
            except js.JaxsusError:  # no stabilising gain for these weights: not in the family
                pass
    # All designs of a grid row in one compiled batch (vmap over gains, then roads).
    sim = jax.jit(jax.vmap(lambda K: js.simulate(with_c(js.LQR(K=K)), held).metrics))
    rows = []
    bar = Progress(len(gains), "LQR grid", "designs")
    for i in range(0, len(gains), args.n_grid):
        ms = sim(jnp.asarray(np.stack(gains[i:i + args.n_grid])))
        for j in range(len(gains[i:i + args.n_grid])):
            rows.append(relative(jax.tree.map(lambda x, j=j: x[j], ms), passive))
        bar.update(min(i + args.n_grid, len(gains)))
    bar.close()
    for (r2, r3), r in zip(designs, rows):
        r.update({"q2_over_q1": r2, "q3_over_q1": r3})
    acc, tire, power, peak = (np.array([r[k] for r in rows]) for k in
                              ("rel_acc", "rel_tire", "power_w", "max_peak_m"))
    feasible = (tire <= 1.0) & (peak <= DEFAULT_RATTLE)

    # The tuning problem's answer within the LQR family: lowest acceleration under the
    # tuning constraints (road holding, rattle space), and at the tuned VIC's power.
    def best(mask):
        if not mask.any():
            return None
        i = np.flatnonzero(mask)[np.argmin(acc[mask])]
        return rows[i]
    vt = marked["VIC tuned"]
    picks = {"LQR best under the tuning constraints": best(feasible),
             "LQR best within the tuned VIC's power": best(feasible & (power <= vt["power_w"])),
             "LQR best within the untuned VIC's power":
                 best(feasible & (power <= marked["VIC untuned"]["power_w"]))}

    lines = ["| controller | RMS acc / passive | RMS tire / passive | RMS defl / passive | "
             "power, W | max peak, mm | q2/q1, q3/q1 |", "|---|---|---|---|---|---|---|"]
    for name, r in list(marked.items()) + list(picks.items()):
        if r is None:
            lines.append(f"| {name} | none feasible | | | | | |")
            continue
        q = (f"{r['q2_over_q1']:.3g}, {r['q3_over_q1']:.3g}" if "q2_over_q1" in r
             else ("1250, 1250" if name == "LQR paper weights" else "-"))
        lines.append(f"| {name} | {100 * r['rel_acc']:.1f} % | {100 * r['rel_tire']:.1f} % | "
                     f"{100 * r['rel_defl']:.1f} % | {r['power_w']:.1f} | "
                     f"{1e3 * r['max_peak_m']:.1f} | {q} |")
    lines.append(f"\n{len(rows)} stabilising LQR designs ({args.n_grid}^2 grid, q2/q1 and "
                 f"q3/q1 in [{RATIO_RANGE[0]:g}, {RATIO_RANGE[1]:g}] s^-4), "
                 f"{int(feasible.sum())} within both constraints.")
    table = "\n".join(lines)

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import LogNorm
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 5), layout="constrained")
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(1, 2)
    for ax, y, ylab, c, clab, norm in (
            (ax1, tire, "RMS tire deflection / passive", power, "mean |power|, W", LogNorm()),
            (ax2, power, "mean |power|, W", tire, "RMS tire deflection / passive", None)):
        ax.scatter(acc[~feasible], y[~feasible], c=c[~feasible], norm=norm, s=10, marker="x",
                   cmap="viridis", alpha=0.5, label="LQR, violates a constraint")
        sc = ax.scatter(acc[feasible], y[feasible], c=c[feasible], norm=norm, s=14,
                        cmap="viridis", label="LQR, within both constraints")
        fig.colorbar(sc, ax=ax, label=clab)
        f = front_2d(acc, y)
        ax.plot(acc[f], y[f], "k-", lw=1, label="LQR front (all designs)")
        for (name, r), mk in zip(marked.items(), ("o", "*", "D", "s")):
            ax.scatter(r["rel_acc"], r["rel_tire"] if y is tire else r["power_w"], s=140,
                       marker=mk, facecolor="none" if mk != "*" else "red", edgecolor="red",
                       lw=1.8, label=name, zorder=5)
        ax.set(xlabel="RMS body acceleration / passive", ylabel=ylab)
        ax.grid(alpha=0.3, which="both")
    # Zoom on the region that beats passive on comfort (designs far worse are off-axis).
    for ax in (ax1, ax2):
        ax.set_xlim(0.0, 1.2)
    ax1.set_ylim(0.4, 2.5)
    ax2.set_ylim(10.0, 3000.0)
    ax1.axhline(1.0, color="grey", ls="--", lw=1)
    ax2.set_yscale("log")
    ax1.set_title("comfort against road holding")
    ax2.set_title("comfort against power")
    ax1.legend(fontsize=8, loc="upper right")
    fig.suptitle(f"LQR weight sweep on held-out roads (ISO {js.DEFAULT_ROAD_CLASS}, "
                 f"{js.DEFAULT_SPEED:g} m/s, {js.DEFAULT_SOIL}, {HELD_ROADS} roads x "
                 f"{HELD_DURATION:g} s) with the VICs marked")
    fig.savefig(os.path.join(args.out, "lqr_pareto.png"), dpi=110)
    with open(os.path.join(args.out, "lqr_pareto.json"), "w") as fh:
        json.dump({"marked": marked, "picks": picks, "lqr": rows}, fh, indent=0)
    with open(os.path.join(args.out, "lqr_pareto.md"), "w") as fh:
        fh.write(table + "\n")
    print(table)


if __name__ == "__main__":
    main()
