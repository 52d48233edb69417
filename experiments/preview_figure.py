"""Every tuned law on the LQR Pareto front, and the tuned preview kernels against the analytic.

The preview experiments' figure (docs/tuning.md, experiment 5): measures nothing, it
draws what experiments 1, 3 and 4 wrote
(experiments/out/preview_soft.json, preview_soft_actuator.json, preview_vs_analytic*.json):

- top: the LQR family on soft soil (comfort against road holding, held-out roads), ideal
  actuator and 10 Hz / 1.5 kN actuator, with the tuned VIC, the tuned linear preview law,
  the tuned MLP policy, the best no-preview LQR and the analytic preview design marked;
- bottom: the preview kernel K_j (N/m against the preview time, s): on the rigid road
  (experiment 1, where the analytic law is the optimum) and on soft soil (experiments 3
  and 4, where it is the rigid-model design, not an optimum).

    python experiments/preview_figure.py [--quick] [--out experiments/out]

`--quick` reads the `_quick` outputs of the other scripts. Writes preview_figure.png
and preview_figure.md (the files it drew from).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))


def _load(path):
    if not os.path.exists(path):
        return None
    with open(path) as fh:
        return json.load(fh)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="draw the other scripts' --quick outputs")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "out"))
    args = p.parse_args(argv)
    q = "_quick" if args.quick else ""
    soft = [(name, _load(os.path.join(args.out, f"{name}{q}.json")))
            for name in ("preview_soft", "preview_soft_actuator")]
    soft = [(n, r) for n, r in soft if r is not None]
    rigid = [(name, _load(os.path.join(args.out, f"{name}{q}.json")))
             for name in ("preview_vs_analytic", "preview_vs_analytic_road_holding")]
    rigid = [(n, r) for n, r in rigid if r is not None]
    if not soft and not rigid:
        raise SystemExit(f"nothing to draw in {args.out}: run experiments/preview_soft.py "
                         "and experiments/preview_vs_analytic.py first")

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from preview_soft import plot_pareto  # after --help: it starts JAX

    ncol = max(2, len(soft))
    fig = Figure(figsize=(6.5 * ncol, 10), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, ncol, squeeze=False)
    for ax, (_, r) in zip(axes[0], soft):
        plot_pareto(ax, r)
    for ax in axes[0][len(soft):]:
        ax.set_visible(False)
    # Bottom row: the rigid-road kernels (all weight sets on one axis), then soft soil.
    ax = axes[1][0]
    for (_name, r), ls in zip(rigid, ("-", "--")):
        for w, res in r.items():
            j = np.arange(1, len(res["analytic"]["K_preview"]) + 1) * 1e-3
            ax.plot(j, res["analytic"]["K_preview"], "k", ls=ls, lw=2,
                    label=f"analytic optimum, weights {w} "
                          f"({', '.join(f'{x:g}' for x in res['weights'])})")
            if "gradient" in res["methods"]:
                ax.plot(j, res["methods"]["gradient"]["K_preview"], "C3", ls=ls, lw=1.8,
                        label=f"gradient-tuned, weights {w}")
    ax.axhline(0, color="grey", lw=0.6, zorder=1)  # under the kernels, which often sit near 0
    ax.set(xlabel="preview time j dt [s]", ylabel="preview gain K_j [N/m]",
           title="rigid road, LQ objective (experiment 1)")
    ax.grid(alpha=0.3)
    if rigid:
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, f"no rigid-road run in {args.out}:\n"
                "run experiments/preview_vs_analytic.py", ha="center", va="center",
                transform=ax.transAxes)
    ax = axes[1][1]
    for (_, r), ls, c in zip(soft, ("-", "--"), ("C3", "C0")):
        run = r["runs"].get("preview")
        if not run:
            continue
        j = np.arange(1, len(run["tuned_K_preview"]) + 1) * run["dt"]
        w = r["lqr_weights_used"]
        ax.plot(j, run["analytic_K_preview"], "k", ls=ls, lw=2,
                label=f"analytic, rigid model, weights (1, {w[0]:.3g}, {w[1]:.3g}): "
                      + r["title"].split(", ")[-1])
        ax.plot(j, run["tuned_K_preview"], c, ls=ls, lw=1.8,
                label="tuned on soft soil (start 0): " + r["title"].split(", ")[-1])
    ax.axhline(0, color="grey", lw=0.6, zorder=1)
    ax.set(xlabel="preview time j dt [s]", ylabel="preview gain K_j [N/m]",
           title="sandy loam 15 %, relative objective (experiments 3, 4)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    for extra in axes[1][2:]:
        extra.set_visible(False)
    fig.suptitle("Tuned laws on the LQR front (held-out roads) and preview kernels")
    path = os.path.join(args.out, f"preview_figure{q}.png")
    fig.savefig(path, dpi=100)
    with open(os.path.join(args.out, f"preview_figure{q}.md"), "w") as fh:
        fh.write("Drawn by `python experiments/preview_figure.py` from "
                 + ", ".join(f"`experiments/out/{n}{q}.json`" for n, _ in soft + rigid) + ".\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
