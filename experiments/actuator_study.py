"""How much of each controller's gain survives a real actuator, and how much tuning recovers.

On `jaxsus tune`'s held-out roads (ISO C, 20 m/s, sandy loam, 64 roads x 10 s):
passive, the paper-weight LQR, the untuned VIC and the tuned VIC (ideal
actuator) against actuator bandwidth (2-100 Hz, no force limit) and against
force limit (200-5000 N, no lag). Then the VIC is tuned with a realistic
actuator (REAL below) and compared, on that actuator, with the ideal-actuator
tune and with the LQR.

    python experiments/actuator_study.py [--out experiments/out]

Writes actuator_study.json, actuator_study.md and actuator_study.png.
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

import equinox as eqx  # noqa: E402
from common import default_model, heldout, relative, tuned_vic, with_controller  # noqa: E402

import jaxsus as js  # noqa: E402
from jaxsus._progress import Progress  # noqa: E402

BANDWIDTHS_HZ = np.geomspace(2.0, 100.0, 9)
FORCE_LIMITS_N = np.geomspace(200.0, 5000.0, 9)
# A realistic actuator for a 420 kg quarter car: 10 Hz is the bandwidth of a good
# electro-hydraulic or ball-screw suspension actuator; 1.5 kN is about a third of the
# static corner load (4.7 kN), enough for the untuned VIC's typical force but not for
# the paper-weight LQR's.
REAL = dict(bandwidth_hz=10.0, force_limit=1500.0)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "out"))
    args = p.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    model = default_model()
    held = heldout(model)
    controllers = {"passive": js.Passive(), "LQR paper weights": js.LQR.design(model.vehicle),
                   "VIC untuned": js.VIC(), "VIC tuned (ideal actuator)": tuned_vic(args.out)}

    def run(controller, actuator):
        m = eqx.tree_at(lambda m: m.actuator, with_controller(model, controller), actuator)
        return js.simulate(m, held).metrics

    passive = run(js.Passive(), js.Actuator())  # the reference: no force, no actuator effect
    ideal = {name: relative(run(c, js.Actuator()), passive) for name, c in controllers.items()}
    sweeps = {"bandwidth_hz": {}, "force_limit": {}}
    bar = Progress(len(controllers) * (len(BANDWIDTHS_HZ) + len(FORCE_LIMITS_N)), "actuator",
                   "runs")
    done = 0
    for name, c in controllers.items():
        for key, values in (("bandwidth_hz", BANDWIDTHS_HZ), ("force_limit", FORCE_LIMITS_N)):
            rows = []
            for v in values:
                rows.append(relative(run(c, js.Actuator(**{key: float(v)})), passive))
                done += 1
                bar.update(done)
            sweeps[key][name] = rows
    bar.close()

    # Tune with the real actuator; compare on it with the ideal-actuator tune.
    real = js.Actuator(**REAL)
    vic_real = tuned_vic(args.out, actuator=real, tag="_real_actuator")
    on_real = {name: relative(run(c, real), passive) for name, c in
               {**controllers, "VIC tuned (real actuator)": vic_real}.items()}

    lines = [f"Held-out: 64 roads x 10 s; real actuator: {real.describe()}.", "",
             "| controller | actuator | RMS acc / passive | RMS tire / passive | "
             "RMS defl / passive | power, W | RMS force, N | saturated periods | max peak, mm |",
             "|---|---|---|---|---|---|---|---|---|"]
    for label, table in (("ideal", ideal), ("real", on_real)):
        for name, r in table.items():
            if name == "passive":
                continue
            lines.append(f"| {name} | {label} | {100 * r['rel_acc']:.1f} % | "
                         f"{100 * r['rel_tire']:.1f} % | {100 * r['rel_defl']:.1f} % | "
                         f"{r['power_w']:.1f} | {r.get('rms_force', float('nan')):.0f} | "
                         f"{100 * r.get('saturation_fraction', 0.0):.1f} % | "
                         f"{1e3 * r['max_peak_m']:.1f} |")
    a_id = ideal["VIC tuned (ideal actuator)"]["rel_acc"]
    a_lost = on_real["VIC tuned (ideal actuator)"]["rel_acc"]
    a_re = on_real["VIC tuned (real actuator)"]["rel_acc"]
    lost = a_lost - a_id
    frac = (a_lost - a_re) / lost if lost > 0 else float("nan")
    lines.append(f"\nThe real actuator costs the ideal-actuator tune {100 * lost:.1f} points of "
                 f"RMS acceleration ({100 * a_id:.1f} -> {100 * a_lost:.1f} % of passive); "
                 f"tuning on the real actuator gets {100 * a_re:.1f} %, recovering "
                 f"{100 * frac:.0f} % of the loss.")
    table = "\n".join(lines)

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import NullFormatter

    fig = Figure(figsize=(14, 8), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 3)
    cols = (("rel_acc", "RMS body acceleration / passive"),
            ("rel_tire", "RMS tire deflection / passive"), ("power_w", "mean |power|, W"))
    for row, (key, values, xlab) in enumerate((
            ("bandwidth_hz", BANDWIDTHS_HZ, "actuator bandwidth, Hz (no force limit)"),
            ("force_limit", FORCE_LIMITS_N, "actuator force limit, N (no lag)"))):
        for col, (mk, ylab) in enumerate(cols):
            ax = axes[row, col]
            for i, name in enumerate(controllers):
                if name == "passive":
                    continue
                y = [r[mk] for r in sweeps[key][name]]
                ax.plot(values, y, marker="o", color=f"C{i}", label=name)
                ax.axhline(ideal[name][mk], color=f"C{i}", ls=":", lw=1)
            if mk != "power_w":
                ax.axhline(1.0, color="grey", ls="--", lw=1, label="passive")
            ax.set(xscale="log", xlabel=xlab, ylabel=ylab)
            ax.xaxis.set_minor_formatter(NullFormatter())  # log minor labels overlap
            ax.yaxis.set_minor_formatter(NullFormatter())
            if mk == "power_w":
                ax.set_yscale("log")
                ax.yaxis.set_minor_formatter(NullFormatter())
                ax.set_yticks([20, 50, 100, 200], labels=["20", "50", "100", "200"])
            ticks = [2, 5, 10, 20, 50, 100] if key == "bandwidth_hz" else [200, 500, 1000,
                                                                           2000, 5000]
            ax.set_xticks(ticks, labels=[f"{t:g}" for t in ticks])
            ax.grid(alpha=0.3, which="both")
    axes[0, 0].legend(fontsize=8, title="dotted: ideal actuator", title_fontsize=8)
    fig.suptitle(f"Real actuator: ISO {js.DEFAULT_ROAD_CLASS}, {js.DEFAULT_SPEED:g} m/s, "
                 f"{js.DEFAULT_SOIL}, 64 held-out roads x 10 s")
    fig.savefig(os.path.join(args.out, "actuator_study.png"), dpi=100)
    with open(os.path.join(args.out, "actuator_study.json"), "w") as fh:
        json.dump({"bandwidths_hz": BANDWIDTHS_HZ.tolist(),
                   "force_limits_n": FORCE_LIMITS_N.tolist(), "ideal": ideal, "sweeps": sweeps,
                   "real_actuator": real.to_dict(), "on_real_actuator": on_real}, fh, indent=0)
    with open(os.path.join(args.out, "actuator_study.md"), "w") as fh:
        fh.write(table + "\n")
    print(table)


if __name__ == "__main__":
    main()
