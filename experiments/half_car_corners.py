"""The half car's front and rear corners on soft soil: comfort, road holding, sinkage, pitch.

Passive, per-corner LQR and per-corner VIC on ISO C at 20 m/s, the default soil
(sandy_loam_15) and the default half car (l_f = l_r) and its HMMWV-like variant
(l_f = 1.633 m, l_r = 1.745 m: the front carries more), the same roads for every law.

    python experiments/half_car_corners.py [--n-roads 8] [--duration 10] [--quick]
                                          [--out experiments/out]

Writes half_car_corners.json (every metric's mean per corner), half_car_corners.md
(the table) and half_car_corners.png (front against rear, per law and car).
`--plot-only` draws the figure again from the JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import jaxsus  # noqa: E402

jaxsus.configure()  # as the CLI: float64, one XLA device per core

import jaxsus as js  # noqa: E402

PLOTTED = (("rms_body_acc", 1.0, "RMS body acc. at the corner, m/s^2"),
           ("rms_tire_defl", 1e3, "RMS tire deflection, mm"),
           ("mean_sink", 1e3, "mean sinkage, mm"),
           ("rms_dyn_sink", 1e3, "RMS dynamic sinkage, mm"))
SHOWN = ("rms_body_acc", "rms_tire_defl", "rms_susp_defl", "mean_sink", "rms_dyn_sink",
         "damper_power", "mean_abs_power")


def plot(data: dict, path: str) -> None:
    """Front and rear bars per law and car, one panel per metric."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = list(data["means"])
    fig, axes = plt.subplots(1, len(PLOTTED), figsize=(14, 4.2), dpi=110)
    x = np.arange(len(runs))
    for ax, (k, scale, label) in zip(axes, PLOTTED, strict=True):
        vals = np.array([data["means"][r][k] for r in runs]) * scale
        ax.bar(x - 0.2, vals[:, 0], 0.4, color="tab:blue", label="front")
        ax.bar(x + 0.2, vals[:, 1], 0.4, color="tab:orange", label="rear")
        ax.set_xticks(x, [r.replace("HMMWV-like l_f < l_r", "HMMWV").replace("l_f = l_r", "even")
                          .replace(" / ", "\n") for r in runs], fontsize=7)
        ax.set_title(label, fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"half car, front against rear corner: ISO C at 20 m/s on {data['soil']}, "
                 f"{data['n_roads']} roads x {data['duration_s']:g} s (means; even: l_f = l_r, "
                 "HMMWV: l_f < l_r)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n-roads", type=int, default=8)
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--plot-only", action="store_true", help="redraw the figure from the JSON")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "out"))
    a = p.parse_args(argv)
    if a.plot_only:
        with open(os.path.join(a.out, "half_car_corners.json")) as fh:
            plot(json.load(fh), os.path.join(a.out, "half_car_corners.png"))
        return 0
    if a.quick:
        a.n_roads, a.duration = 2, 0.5
    soil = js.get_soil(js.DEFAULT_SOIL)
    cars = {"l_f = l_r": js.HalfCar(), "HMMWV-like l_f < l_r": js.HalfCar(l_f=1.633, l_r=1.745)}
    res, rows = {}, []
    for car_name, hc in cars.items():
        n = js.n_steps_for(a.duration, hc.dt) + hc.delay_steps
        roads = js.generate_roads(0, js.iso_road("C", hc.speed), a.n_roads, n, hc.dt)
        for ctrl_name, ctrl in (("passive", js.Passive()), ("lqr", js.LQR.design(hc)),
                                ("vic", js.VIC())):
            m = js.simulate(js.Model(vehicle=hc, terrain=soil, controller=ctrl), roads).metrics
            d = {k: np.asarray(v).mean(axis=0).tolist() for k, v in m.as_dict().items()}
            res[f"{car_name} / {ctrl_name}"] = d
            cells = [f"{d[k][0]:.4g} / {d[k][1]:.4g}" for k in SHOWN]
            rows.append(f"| {car_name} | {ctrl_name} | " + " | ".join(cells)
                        + f" | {d['rms_acc_cg']:.3f} | {d['rms_acc_pitch']:.3f} |")
    units = {**js.METRIC_UNITS, **js.HALF_CAR_UNITS}
    head = ("| car | law | " + " | ".join(f"{k} ({units[k]}) front / rear"
                                         for k in SHOWN)
            + " | rms_acc_cg (m/s^2) | rms_acc_pitch (rad/s^2) |\n"
            + "|---" * (len(SHOWN) + 4) + "|\n")
    table = head + "\n".join(rows) + "\n"
    os.makedirs(a.out, exist_ok=True)
    with open(os.path.join(a.out, "half_car_corners.json"), "w") as fh:
        json.dump({"n_roads": a.n_roads, "duration_s": a.duration, "soil": soil.name,
                   "means": res}, fh, indent=1)
    with open(os.path.join(a.out, "half_car_corners.md"), "w") as fh:
        fh.write(f"ISO C at 20 m/s on {soil.name}, {a.n_roads} roads of {a.duration:g} s; "
                 "means over roads.\n\n" + table)
    with open(os.path.join(a.out, "half_car_corners.json")) as fh:
        plot(json.load(fh), os.path.join(a.out, "half_car_corners.png"))
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
