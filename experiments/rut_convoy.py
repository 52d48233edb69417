"""A convoy of half cars on the rut soil: ride, sinkage and compaction per vehicle.

Three default half cars (passive) in line at a 10 m gap (last axle to next front axle) on
ISO C at 20 m/s, the default rut soil (sandy_loam_15, memory on), every vehicle in the
rut of the one ahead (`jaxsus.Convoy`, one scan): per vehicle the ride (rms_acc_cg,
rms_acc_pitch) and per wheel the mean sinkage, rut depth and compaction resistance, beside
the steady soil bin's passes on flat ground (`jaxsus.multipass`: vehicle k's front wheel
is pass 2k - 1, its rear pass 2k).

    python experiments/rut_convoy.py [--n-roads 8] [--duration 2.5] [--vehicles 3]
                                    [--gap 10] [--quick] [--out experiments/out]

Writes rut_convoy.json (per vehicle: means and standard deviations over the roads),
rut_convoy.md (the table) and rut_convoy.png; `--quick` (1 road x 0.3 s, 2 vehicles)
writes them with the suffix `_quick`. `--plot-only` draws the figure again from the JSON.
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

METRICS = ("rms_acc_cg", "rms_acc_pitch", "rms_body_acc", "mean_sink", "rms_dyn_sink",
           "rut_depth", "compaction_resistance", "compaction_power")
PER_WHEEL = {"mean_sink": "mean_sink_m", "rms_dyn_sink": "rms_dyn_sink_m",
             "rut_depth": "rut_depth_m", "compaction_resistance": "compaction_resistance_n",
             "rms_body_acc": "rms_body_acc_m_s2", "compaction_power": "compaction_power_w"}


def plot(data: dict, path: str) -> None:
    """Against vehicle number: the ride, and each wheel's sinkage and compaction resistance
    with the steady flat-ground passes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = data["vehicles"]
    k = np.array([r["vehicle"] for r in rows])
    fig, axes = plt.subplots(1, 3, figsize=(13, 4), dpi=110)
    ax = axes[0]
    for name, colour, marker in (("rms_acc_cg", "tab:blue", "o"),
                                 ("rms_acc_pitch", "tab:red", "s")):
        ax.errorbar(k, [r[f"{name}_vs_lead"]["mean"] for r in rows],
                    [r[f"{name}_vs_lead"]["std"] for r in rows], color=colour, marker=marker,
                    capsize=3, label=name)
    ax.axhline(1.0, color="0.5", lw=0.8)
    ax.set_title("ride relative to the lead on the same road (mean +- sd)", fontsize=9)
    for ax, key, scale, label in ((axes[1], "mean_sink_m", 1e3, "mean sinkage, mm"),
                                  (axes[2], "compaction_resistance_n", 1.0,
                                   "compaction resistance, N")):
        steady = "sinkage_m" if key == "mean_sink_m" else "compaction_resistance_n"
        for c, colour, dx in (("front", "tab:blue", -0.08), ("rear", "tab:orange", 0.08)):
            ax.plot(k + dx, [r[key][c] * scale for r in rows], "o-", color=colour,
                    label=f"{c}, ISO C")
            ax.plot(k + dx, [r["steady"][c][steady] * scale for r in rows], "x--",
                    color=colour, alpha=0.7, label=f"{c}, steady pass (flat)")
        ax.set_title(label, fontsize=9)
    for ax in axes:
        ax.set_xticks(k)
        ax.set_xlabel("vehicle (1 = lead)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"{len(rows)} half cars in convoy, gap {data['gap_m']:g} m, ISO C at "
                 f"{data['speed_m_s']:g} m/s on {data['soil']} (rut soil), passive, "
                 f"{data['n_roads']} road(s) x {data['duration_s']:g} s", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def table(data: dict, command: str) -> str:
    rows = data["vehicles"]
    head = ("| vehicle | rms_acc_cg (m/s^2) | rms_acc_pitch (rad/s^2) | "
            "rms_acc_cg / lead's | rms_acc_pitch / lead's | "
            "mean_sink front / rear (mm) | steady pass front / rear (mm) | "
            "rut_depth front / rear (mm) | compaction_resistance front / rear (N) | "
            "steady pass front / rear (N) |\n" + "|---" * 10 + "|\n")
    lines = []
    for r in rows:
        s = r["steady"]
        lines.append(
            f"| {r['vehicle']} | {r['rms_acc_cg_m_s2']['mean']:.3f} +- "
            f"{r['rms_acc_cg_m_s2']['std']:.3f} | {r['rms_acc_pitch_rad_s2']['mean']:.3f} +- "
            f"{r['rms_acc_pitch_rad_s2']['std']:.3f} | "
            f"{r['rms_acc_cg_vs_lead']['mean']:.3f} +- {r['rms_acc_cg_vs_lead']['std']:.3f} | "
            f"{r['rms_acc_pitch_vs_lead']['mean']:.3f} +- "
            f"{r['rms_acc_pitch_vs_lead']['std']:.3f} | "
            f"{1e3 * r['mean_sink_m']['front']:.2f} / {1e3 * r['mean_sink_m']['rear']:.2f} | "
            f"{1e3 * s['front']['sinkage_m']:.2f} / {1e3 * s['rear']['sinkage_m']:.2f} | "
            f"{1e3 * r['rut_depth_m']['front']:.2f} / {1e3 * r['rut_depth_m']['rear']:.2f} | "
            f"{r['compaction_resistance_n']['front']:.1f} / "
            f"{r['compaction_resistance_n']['rear']:.1f} | "
            f"{s['front']['compaction_resistance_n']:.1f} / "
            f"{s['rear']['compaction_resistance_n']:.1f} |")
    return (f"{len(rows)} half cars in convoy (gap {data['gap_m']:g} m), passive, ISO C at "
            f"{data['speed_m_s']:g} m/s on the rut soil ({data['soil']}), {data['n_roads']} "
            f"road(s) x {data['duration_s']:g} s; means over roads (ride: +- the standard "
            "deviation over roads; / lead's: the per-road ratio to the lead on the same "
            "road, mean +- sd); steady pass: the soil bin's pass on flat ground at the "
            "static wheel load (front: pass 2k - 1, rear: pass 2k). Regenerate with "
            f"`{command}`.\n\n" + head + "\n".join(lines) + "\n")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n-roads", type=int, default=8)
    p.add_argument("--duration", type=float, default=2.5, help="s per road")
    p.add_argument("--vehicles", type=int, default=3)
    p.add_argument("--gap", type=float, default=10.0, help="m, last axle to next front axle")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="1 road x 0.3 s, 2 vehicles")
    p.add_argument("--plot-only", action="store_true", help="redraw the figure from the JSON")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "out"))
    a = p.parse_args(argv)
    suffix = "_quick" if a.quick else ""
    base = os.path.join(a.out, "rut_convoy" + suffix)
    if a.plot_only:
        with open(base + ".json") as fh:
            plot(json.load(fh), base + ".png")
        return 0
    if a.quick:
        a.n_roads, a.duration, a.vehicles = 1, 0.3, 2
    command = "python experiments/rut_convoy.py" + (" --quick" if a.quick else "")
    car, terrain = js.HalfCar(), js.RutTerrain()
    model = js.Model(vehicle=js.Convoy(car, n=a.vehicles, gap=a.gap), terrain=terrain)
    cv = model.vehicle
    n = js.n_steps_for(a.duration, car.dt) + cv.delay_steps  # the whole convoy's length
    roads = js.generate_roads(a.seed, js.iso_road("C", car.speed), a.n_roads, n, car.dt)
    t0 = time.perf_counter()
    m = js.simulate(model, roads, metrics=METRICS).metrics
    wall = time.perf_counter() - t0
    # the steady passes at each corner's static load (the default half car: equal corners)
    load = float(np.asarray(car.static_load)[0])
    steady = js.multipass.multipass(terrain.rut, car.corner(0).tire, load,
                                    2 * a.vehicles).passes
    rows = []
    for k in range(a.vehicles):
        row = {"vehicle": k + 1}
        for name, unit in (("rms_acc_cg", "m_s2"), ("rms_acc_pitch", "rad_s2")):
            v = np.asarray(getattr(m, name))[:, k]
            row[f"{name}_{unit}"] = {"mean": float(v.mean()), "std": float(v.std())}
            ratio = v / np.asarray(getattr(m, name))[:, 0]  # paired: the same road
            row[f"{name}_vs_lead"] = {"mean": float(ratio.mean()), "std": float(ratio.std())}
        for name, key in PER_WHEEL.items():  # per wheel: the mean over roads
            v = np.asarray(getattr(m, name))[:, k].mean(axis=0)
            row[key] = {"front": float(v[0]), "rear": float(v[1])}
        row["steady"] = {c: {"pass": s.number, "sinkage_m": s.sinkage_m,
                             "compaction_resistance_n": s.compaction_resistance_n}
                         for c, s in zip(("front", "rear"), steady[2 * k:2 * k + 2],
                                         strict=True)}
        rows.append(row)
    data = {"n_roads": a.n_roads, "duration_s": a.duration, "speed_m_s": car.speed,
            "gap_m": a.gap, "gap_eff_m": cv.gap_steps * cv.speed * cv.dt, "soil": terrain.name,
            "seed": a.seed, "road_samples": n, "wall_s": wall, "vehicles": rows}
    os.makedirs(a.out, exist_ok=True)
    with open(base + ".json", "w") as fh:
        json.dump(data, fh, indent=1)
    text = table(data, command)
    with open(base + ".md", "w") as fh:
        fh.write(text)
    plot(data, base + ".png")
    print(text)
    print(f"simulate: {wall:.1f} s wall; wrote {base}.json, .md, .png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
