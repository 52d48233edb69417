"""What the rut soil's enveloping contact changes against the point road, on rough roads and
on long waves.

    python experiments/rut_enveloping.py [--quick] [--out experiments/out]

The passive default quarter car at 20 m/s (dt 1 ms) on the default rut soil, run twice on
the same roads: `RutTerrain(enveloping=False)` (every cell of the contact window at the road
height under the wheel's bottom dead centre, the point road) and `enveloping=True` (each
cell at the height of the road sample held while the wheel crosses it). ISO 8608 class C
and D roads (`generate_roads`, seed 0): the rut metrics and the ride metrics, per road
and their enveloped / point ratio. Sinusoids of 2 mm amplitude and wavelengths 1-16 m: the
relative difference of the tire force's amplitude at the road frequency (a least-squares
fit over the run's second half). Writes rut_enveloping.json, rut_enveloping.md (the tables
the docs include) and rut_enveloping.png; `--quick`: 2 roads per class, 0.8 s, two
wavelengths, files with the suffix `_quick`.
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np

import jaxsus as js

V, DT = 20.0, 1e-3
CLASSES = ("C", "D")
SEED = 0
AMPLITUDE = 2e-3  # m
WAVELENGTHS = (1.0, 2.0, 4.0, 8.0, 16.0)  # m
QUICK_WAVELENGTHS = (2.0, 4.0)
METRICS = ("vertical_hysteresis_power", "compaction_power", "rut_depth", "mean_sink",
           "rms_dyn_sink", "rms_tire_defl", "rms_body_acc")


def roads_for(n_roads: int, n_steps: int, wavelengths) -> tuple[np.ndarray, list]:
    """One batch (one compiled program per terrain): n_roads per ISO class, then the
    sinusoids; with a label per row."""
    rows, labels = [], []
    for c in CLASSES:
        rows.append(np.asarray(js.generate_roads(SEED, js.iso_road(c, V), n_roads, n_steps, DT)))
        labels += [f"ISO {c}"] * n_roads
    x = V * DT * np.arange(n_steps)
    rows.append(np.stack([AMPLITUDE * np.sin(2 * np.pi * x / lam) for lam in wavelengths]))
    labels += [f"sine {lam:g} m" for lam in wavelengths]
    return np.concatenate(rows), labels


def first_harmonic(W, lam: float) -> complex:
    """The tire force's complex amplitude at v / lam (N), fitted over the second half."""
    n = W.shape[-1]
    t = DT * np.arange(n)[n // 2:]
    w = 2 * np.pi * V / lam
    X = np.column_stack([np.cos(w * t), np.sin(w * t), np.ones_like(t)])
    c = np.linalg.lstsq(X, W[n // 2:], rcond=None)[0]
    return complex(c[0], c[1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="2 roads per class, 0.8 s")
    p.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                                 "out"))
    args = p.parse_args()
    js.configure()
    n_roads, n_steps = (2, 800) if args.quick else (8, 2000)
    lams = QUICK_WAVELENGTHS if args.quick else WAVELENGTHS
    roads, labels = roads_for(n_roads, n_steps, lams)
    runs = {}
    for name, env in (("point", False), ("enveloping", True)):
        model = js.Model(terrain=js.RutTerrain(speed=V, dt=DT, enveloping=env))
        runs[name] = js.simulate(model, roads, trajectory=True)
    res = {"speed_m_s": V, "dt_s": DT, "seed": SEED, "n_roads": n_roads,
           "duration_s": n_steps * DT, "classes": list(CLASSES),
           "amplitude_m": AMPLITUDE, "wavelengths_m": list(lams), "roads": {}, "sines": []}
    for c in CLASSES:
        rows = [i for i, lab in enumerate(labels) if lab == f"ISO {c}"]
        out = {}
        for k in METRICS:
            a = np.asarray(getattr(runs["point"].metrics, k))[rows]
            b = np.asarray(getattr(runs["enveloping"].metrics, k))[rows]
            out[k] = {"point": a.tolist(), "enveloping": b.tolist(), "ratio": (b / a).tolist()}
        res["roads"][c] = out
    W_p = np.asarray(runs["point"].trajectory.W)
    W_e = np.asarray(runs["enveloping"].trajectory.W)
    for lam in lams:
        i = labels.index(f"sine {lam:g} m")
        hp, he = first_harmonic(W_p[i], lam), first_harmonic(W_e[i], lam)
        res["sines"].append({"wavelength_m": lam, "point_amplitude_n": abs(hp),
                             "enveloping_amplitude_n": abs(he),
                             "relative_difference": abs(he) / abs(hp) - 1.0,
                             "phase_rad": float(np.angle(he / hp))})
    os.makedirs(args.out, exist_ok=True)
    stem = "rut_enveloping" + ("_quick" if args.quick else "")
    with open(os.path.join(args.out, stem + ".json"), "w") as fh:
        json.dump(res, fh, indent=1)
    md = table(res, args.quick)
    with open(os.path.join(args.out, stem + ".md"), "w") as fh:
        fh.write(md + "\n")
    plot(res, os.path.join(args.out, stem + ".png"))
    print(md)


NAMES = {"vertical_hysteresis_power": "vertical hysteresis [W]",
         "compaction_power": "compaction power [W]", "rut_depth": "rut depth [mm]",
         "mean_sink": "mean sinkage [mm]", "rms_dyn_sink": "rms dynamic sinkage [mm]",
         "rms_tire_defl": "rms tire deflection [mm]", "rms_body_acc": "rms body acc. [m/s^2]"}
SCALE = {"rut_depth": 1e3, "mean_sink": 1e3, "rms_dyn_sink": 1e3, "rms_tire_defl": 1e3}


def table(res, quick) -> str:
    cmd = f"python experiments/rut_enveloping.py{' --quick' if quick else ''}"
    lines = [f"Generated by `{cmd}`: the passive quarter car at {res['speed_m_s']:g} m/s on the "
             f"default rut soil, {res['n_roads']} roads per ISO class x "
             f"{res['duration_s']:g} s (seed {res['seed']}), the point road and the "
             "enveloping contact on the same roads; the mean of each and the range of the "
             "per-road ratio enveloping / point.", "",
             "| class | metric | point | enveloping | ratio (min-max) |", "|---|---|---|---|---|"]
    for c, out in res["roads"].items():
        for k in METRICS:
            s = SCALE.get(k, 1.0)
            r = np.asarray(out[k]["ratio"])
            lines.append(f"| {c} | {NAMES[k]} | {s * np.mean(out[k]['point']):.4g} | "
                         f"{s * np.mean(out[k]['enveloping']):.4g} | {np.mean(r):.3f} "
                         f"({r.min():.3f}-{r.max():.3f}) |")
    lines += ["", f"Sinusoids of {1e3 * res['amplitude_m']:g} mm: the tire force's amplitude at "
              "the road frequency, enveloping against point (fitted over the second half "
              "of the run).", "",
              "| wavelength [m] | frequency [Hz] | point [N] | enveloping [N] | relative "
              "difference | phase [rad] |", "|---|---|---|---|---|---|"]
    for s in res["sines"]:
        lines.append(f"| {s['wavelength_m']:g} | {res['speed_m_s'] / s['wavelength_m']:g} | "
                     f"{s['point_amplitude_n']:.1f} | {s['enveloping_amplitude_n']:.1f} | "
                     f"{s['relative_difference']:+.4f} | {s['phase_rad']:+.4f} |")
    return "\n".join(lines)


def plot(res, path) -> str:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax, axs = fig.subplots(1, 2)
    keys = ("vertical_hysteresis_power", "compaction_power", "rms_tire_defl", "rms_body_acc")
    colours = ("tab:red", "tab:blue", "tab:green", "tab:purple")
    for j, c in enumerate(res["roads"]):
        for i, (k, col) in enumerate(zip(keys, colours)):
            r = res["roads"][c][k]["ratio"]
            x = j * (len(keys) + 1) + i + np.linspace(-0.25, 0.25, len(r))
            ax.plot(x, r, "o", color=col, ms=5,
                    label=NAMES[k].split(" [")[0] if j == 0 else None)  # a ratio: no unit
    ax.axhline(1.0, color="0.5", lw=1, ls="--")
    ax.set_xticks([j * (len(keys) + 1) + 1.5 for j in range(len(res["roads"]))],
                  [f"ISO {c}" for c in res["roads"]])
    ax.set(ylabel="enveloping / point (per road)", title="rough roads")
    ax.legend(fontsize=8)
    lam = np.asarray([s["wavelength_m"] for s in res["sines"]])
    rel = np.abs([s["relative_difference"] for s in res["sines"]])
    axs.loglog(lam, rel, "o-", color="tab:orange", lw=1.6, label="|relative difference|")
    # the reference line through the longest wave (the short ones are past the asymptote)
    axs.loglog(lam, rel[-1] * lam[-1] / lam, color="0.4", lw=1, ls="--",
               label="~ 1 / wavelength")
    axs.set(xlabel="wavelength [m]", ylabel="tire-force amplitude, |enveloping / point - 1|",
            title=f"sinusoids, {1e3 * res['amplitude_m']:g} mm")
    for a in (ax, axs):
        a.grid(True, which="both", alpha=0.3)
    axs.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    return path


if __name__ == "__main__":
    main()
