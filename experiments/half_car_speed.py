"""Speed and the half car's wheelbase filter: the nulls of heave and pitch, 10-30 m/s.

The default half car (l_f = l_r), passive, on a rigid road, linearised at each speed
(`jaxsus.frf.linearise`: the Jacobian of the vector field the step integrates). The road
reaches the rear wheel tau = L_eff / v after the front, L_eff = N_L v dt with
N_L = round(L / (v dt)); by the car's symmetry heave is H (1 + e^(-s tau)) and pitch
H' (1 - e^(-s tau)), so heave has nulls at (k + 1/2) v / L_eff and pitch at k v / L_eff
(k = 1, 2, ...), whatever the dynamic index. The nulls are read off the linearised
responses on a uniform frequency grid (the local minima of |H| up to --f-max) and set
beside that closed form.

    python experiments/half_car_speed.py [--speeds 10 15 20 25 30] [--df 0.002] [--quick]
                                         [--out experiments/out]

Writes half_car_speed.json (per speed: N_L, L_eff, the nulls from the linearisation and
from the closed form, the grid), half_car_speed.md (the table) and half_car_speed.png
(heave and pitch gain against frequency at the speeds).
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

F_MAX = 20.0  # Hz: the nulls tabulated (the body and wheel-hop band)
DEPTH_DB = 40.0  # a null: a local minimum at least this far below the response's maximum


def nulls(f_hz, H) -> list[float]:
    """The grid frequencies (Hz) of the local minima of |H| that are nulls (DEPTH_DB below
    the largest |H|): each within half a grid step of the true zero for a V-shaped |H|."""
    g = 20 * np.log10(np.abs(H))
    i = np.flatnonzero((g[1:-1] < g[:-2]) & (g[1:-1] <= g[2:])) + 1
    return [float(f_hz[j]) for j in i if g[j] < g.max() - DEPTH_DB]


def closed_form(offset: float, v: float, L_eff: float, f_max: float) -> list[float]:
    """(k + offset) v / L_eff for k = 0, 1, ... below f_max (Hz), the zero excluded."""
    f0 = v / L_eff
    return [(k + offset) * f0 for k in range(int(f_max / f0) + 2)
            if 0 < (k + offset) * f0 < f_max]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--speeds", type=float, nargs="+", default=[10.0, 15.0, 20.0, 25.0, 30.0])
    p.add_argument("--df", type=float, default=0.002, help="grid step, Hz")
    p.add_argument("--f-max", type=float, default=F_MAX, help="Hz")
    p.add_argument("--quick", action="store_true", help="a smoke run (two speeds, coarse grid)")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "out"))
    a = p.parse_args(argv)
    if a.quick:
        a.speeds, a.df = [10.0, 30.0], 0.01
    stem = "half_car_speed" + ("_quick" if a.quick else "")
    # Hz, uniform (resolution df), a few steps past f_max: a null just below it has both
    # neighbours on the grid
    f = np.arange(1, int(round(a.f_max / a.df)) + 4) * a.df
    rows, res = [], {"df_hz": a.df, "f_max_hz": a.f_max, "speeds": {}}
    gains = {}
    for v in a.speeds:
        hc = js.HalfCar(speed=v)
        lin = js.frf.linearise(js.Model(vehicle=hc, terrain=js.Rigid()))
        L_eff = hc.wheelbase_eff
        e = {"delay_steps": hc.delay_steps, "wheelbase_eff_m": L_eff, "delay_s": lin.delay}
        for out, offset in (("heave", 0.5), ("pitch", 0.0)):
            H = np.asarray(lin.response(f, out))
            gains[v, out] = 20 * np.log10(np.abs(H))
            e[f"{out}_nulls_hz"] = [x for x in nulls(f, H) if x < a.f_max]
            e[f"{out}_closed_form_hz"] = closed_form(offset, v, L_eff, a.f_max)
            n = min(len(e[f"{out}_nulls_hz"]), len(e[f"{out}_closed_form_hz"]))
            e[f"{out}_max_error_hz"] = float(np.max(np.abs(
                np.subtract(e[f"{out}_nulls_hz"][:n], e[f"{out}_closed_form_hz"][:n]))))
        res["speeds"][f"{v:g}"] = e
        fmt = lambda xs: ", ".join(f"{x:.2f}" for x in xs)  # noqa: E731
        rows.append(f"| {v:g} m/s | {hc.delay_steps} | {L_eff:.3f} m | "
                    f"{fmt(e['heave_nulls_hz'])} Hz | {fmt(e['heave_closed_form_hz'])} Hz | "
                    f"{fmt(e['pitch_nulls_hz'])} Hz | {fmt(e['pitch_closed_form_hz'])} Hz | "
                    f"{1e3 * max(e['heave_max_error_hz'], e['pitch_max_error_hz']):.1f} mHz |")
    os.makedirs(a.out, exist_ok=True)
    with open(os.path.join(a.out, f"{stem}.json"), "w") as fh:
        json.dump(res, fh, indent=1)
    head = ("| v | N_L | L_eff | heave nulls (linearised) | (k + 1/2) v / L_eff | pitch nulls "
            "(linearised) | k v / L_eff | largest difference |\n" + "|---" * 8 + "|\n")
    text = (f"The default half car (l_f = l_r), passive, rigid road, linearised at each speed; "
            f"nulls below {a.f_max:g} Hz: the local minima of |H| at least {DEPTH_DB:g} dB "
            f"below its maximum on a uniform grid of {1e3 * a.df:g} mHz "
            "(`python experiments/half_car_speed.py`).\n\n")
    with open(os.path.join(a.out, f"{stem}.md"), "w") as fh:
        fh.write(text + head + "\n".join(rows) + "\n")
    print(head + "\n".join(rows))

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 1, sharex=True)
    colours = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")
    for ax, out, unit in zip(axes, ("heave", "pitch"), ("dB re 1 s$^{-2}$",
                                                         "dB re 1 rad m$^{-1}$ s$^{-2}$")):
        top = float(np.max([gains[v, out].max() for v in a.speeds]))
        for v, c in zip(a.speeds, colours * 2):
            shown = f <= a.f_max
            ax.plot(f[shown], gains[v, out][shown], color=c, lw=0.9, label=f"{v:g} m/s")
        ax.set(ylabel=f"|{'a_cg' if out == 'heave' else 'alpha'} / z| [{unit}]",
               title=f"{out}: the wheelbase filter's nulls move with the speed",
               ylim=(top - 60, top + 12))  # room above the curves for the legend
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper center", ncol=len(a.speeds))
    axes[1].set(xlabel="frequency f [Hz]")
    fig.savefig(os.path.join(a.out, f"{stem}.png"), dpi=110)
    return 0


if __name__ == "__main__":
    sys.exit(main())
