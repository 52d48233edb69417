"""Figures of the reproduction, with matplotlib's object-oriented API.

A `Figure` drawn on its own Agg canvas: no pyplot state and no global backend
switch, so importing jaxsus never changes the user's matplotlib setup.
"""

from __future__ import annotations

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .._io import ensure_parent
from .._plots import CONTROLLER_COLORS, CONTROLLER_LABELS
from .numbers import PAPER_RELATIVE_TO_PASSIVE

COLORS, LABELS = CONTROLLER_COLORS, CONTROLLER_LABELS  # the library's, for every figure


def plot_compare(result: dict, path: str, window_s: float = 5.0) -> str:
    """Time histories of road 0 (paper Figs 11-15 style) and relative RMS bars."""
    t = result["t"]
    sel = t <= window_s
    soft, rigid = result["traj"]["soft"], result["traj"]["rigid"]
    fig = Figure(figsize=(12, 10), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(3, 2)

    ax = axes[0, 0]
    ax.plot(t[sel], rigid["passive"].a_s[sel], color="tab:blue", lw=0.8, label="rigid road")
    ax.plot(t[sel], soft["passive"].a_s[sel], color="tab:orange", lw=0.8, label="soft soil")
    ax.set(title="Passive: body acceleration, rigid vs soft (cf. Fig 11a)",
           xlabel="time t [s]", ylabel="a_s [m/s$^2$]")
    ax.legend(loc="upper right")

    def hist(ax, key, title, ylabel, scale=1.0, ctrls=("passive", "lqr", "vic")):
        for c in ctrls:
            obs = soft[c]
            y = key(obs)
            ax.plot(t[sel], scale * y[sel], color=COLORS[c], lw=0.8, label=LABELS[c])
        ax.set(title=title, xlabel="time t [s]", ylabel=ylabel)
        ax.legend(loc="upper right")

    hist(axes[0, 1], lambda o: o.a_s, "Soft soil: body acceleration (cf. Fig 12a)",
         "a_s [m/s$^2$]")
    hist(axes[1, 0], lambda o: o.z_s - o.z_u, "Soft soil: suspension deflection (cf. Fig 13a)",
         "z_s - z_u [mm]", 1e3)
    W_s, k_t = result["config"]["W_s"], result["config"]["k_t"]
    hist(axes[1, 1], lambda o: (o.W - W_s) / k_t,
         "Soft soil: dynamic tire deflection (W - W_s)/k_t (cf. Fig 14a)", "[mm]", 1e3)
    hist(axes[2, 0], lambda o: o.F * (o.v_s - o.v_u),
         "Soft soil: actuator power F (v_s - v_u) (cf. Fig 15b)", "power [W]",
         ctrls=("lqr", "vic"))

    ax = axes[2, 1]
    m = result["metrics"]["soft"]
    keys = ("rms_body_acc", "rms_susp_defl", "rms_tire_defl", "wk_rms_body_acc")
    x = np.arange(len(keys))
    w = 0.2
    for j, c in enumerate(("lqr", "vic")):
        ours = [100 * np.mean(m[c][k] / m["passive"][k]) for k in keys]
        paper = [100 * PAPER_RELATIVE_TO_PASSIVE.get(k, {}).get(c, np.nan) for k in keys]
        ax.bar(x + (2 * j - 1.5) * w, ours, w, color=COLORS[c], label=f"{LABELS[c]} (jaxsus)")
        ax.bar(x + (2 * j - 0.5) * w, paper, w, color=COLORS[c], alpha=0.35,
               label=f"{LABELS[c]} (paper)")
    ax.axhline(100, color="k", lw=0.8)
    # The paper reports no ISO 2631-1 figure: its Wk bars are NaN, so not drawn.
    ax.set_xticks(x, ["RMS body acc.", "RMS susp. defl.", "RMS tire defl.", "Wk RMS body acc."])
    ax.set(title="Soft soil: relative to passive (mean over roads)", ylabel="% of passive")
    ax.legend(fontsize=8)
    cfg = result["config"]
    fig.suptitle(f"jaxsus compare: ISO {cfg['road_class']}, {cfg['speed_m_s']:g} m/s, "
                 f"soil {cfg['soil']}, road 0 of {cfg['n_roads']} (first {window_s:g} s)")
    fig.savefig(ensure_parent(path), dpi=110)
    return path
