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


HALF_FIGSIZE = (12, 14)  # in: the half car's compare figure (5 rows x 2 terrains)
FIG_DPI = 110


def plot_compare(result: dict, path: str, window_s: float = 5.0) -> str:
    """Time histories of road 0 (paper Figs 11-15 style) and relative RMS bars; for the
    half car (`plot_compare_half`) its heave, pitch and corners on both terrains."""
    if "vehicle" in result["config"]:
        return plot_compare_half(result, path, window_s)
    t = result["t"]
    sel = t <= window_s
    soft, rigid = result["traj"]["soft"], result["traj"]["rigid"]
    rut = result["traj"].get("rut")  # the soil with memory: one more row of panels
    fig = Figure(figsize=(12, 10 if rut is None else 13.3), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(3 if rut is None else 4, 2)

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
    if rut is not None:
        _rut_row(axes[3], result, t, sel, keys)
    cfg = result["config"]
    fig.suptitle(f"jaxsus compare: ISO {cfg['road_class']}, {cfg['speed_m_s']:g} m/s, "
                 f"soil {cfg['soil']}, road 0 of {cfg['n_roads']} (first {window_s:g} s)")
    fig.savefig(ensure_parent(path), dpi=FIG_DPI)
    return path


def _rut_row(axes, result, t, sel, keys) -> None:
    """The rut soil's row: passive's body acceleration on the soil with and without memory
    (road 0), and each controller's RMS relative to passive on both."""
    soft, rut = result["traj"]["soft"], result["traj"]["rut"]
    ax = axes[0]
    ax.plot(t[sel], soft["passive"].a_s[sel], color="tab:orange", lw=0.8,
            label="soft soil (memoryless)")
    ax.plot(t[sel], rut["passive"].a_s[sel], color="tab:brown", lw=0.8,
            label="rut soil (with memory)")
    ax.set(title="Passive: body acceleration, soil without and with memory",
           xlabel="time t [s]", ylabel="a_s [m/s$^2$]")
    ax.legend(loc="upper right")
    ax = axes[1]
    x, w = np.arange(len(keys)), 0.2
    for j, c in enumerate(("lqr", "vic")):
        for i, (terr, alpha) in enumerate((("soft", 0.35), ("rut", 1.0))):
            m = result["metrics"][terr]
            rel = [100 * np.mean(m[c][k] / m["passive"][k]) for k in keys]
            ax.bar(x + (2 * j + i - 1.5) * w, rel, w, color=COLORS[c], alpha=alpha,
                   label=f"{LABELS[c]} ({terr})")
    ax.axhline(100, color="k", lw=0.8)
    ax.set_xticks(x, ["RMS body acc.", "RMS susp. defl.", "RMS tire defl.", "Wk RMS body acc."])
    ax.set(title="Rut soil beside soft soil: relative to passive (mean over roads)",
           ylabel="% of passive")
    ax.legend(fontsize=8)


HALF_BARS = (("rms_acc_cg", "heave\nacc. CoM"), ("rms_acc_pitch", "pitch\nacc."),
             ("rms_susp_defl_front", "susp. defl.\nfront"),
             ("rms_susp_defl_rear", "susp. defl.\nrear"),
             ("rms_tire_defl_front", "tire defl.\nfront"),
             ("rms_tire_defl_rear", "tire defl.\nrear"))


def plot_compare_half(result: dict, path: str, window_s: float = 5.0) -> str:
    """The half car's comparison figure: per terrain (columns rigid, soft), road 0's heave
    acceleration at the centre of mass a_cg = (l_r a_s,f + l_f a_s,r) / L (m/s^2), pitch
    acceleration (a_s,f - a_s,r) / L (rad/s^2) and the front and rear suspension
    deflections (mm) of passive, LQR and VIC over the first `window_s` s, then the mean
    per-road RMS ratios to passive (heave, pitch, each corner's deflections)."""
    t = result["t"]
    sel = t <= window_s
    cfg = result["config"]
    l_f, l_r = cfg["arms_m"]  # the dynamics' (L_eff-scaled) arms, m
    L = l_f + l_r
    ctrls = ("passive", "lqr", "vic")
    rows = (
        ("heave acceleration at the CoM", "a_cg [m/s$^2$]", 1.0,
         lambda o: (l_r * o.a_s[:, 0] + l_f * o.a_s[:, 1]) / L),
        ("pitch acceleration", "alpha [rad/s$^2$]", 1.0,
         lambda o: (o.a_s[:, 0] - o.a_s[:, 1]) / L),
        ("front suspension deflection", "z_s,f - z_u,f [mm]", 1e3,
         lambda o: o.z_s[:, 0] - o.z_u[:, 0]),
        ("rear suspension deflection", "z_s,r - z_u,r [mm]", 1e3,
         lambda o: o.z_s[:, 1] - o.z_u[:, 1]),
    )
    terrains = tuple(result["traj"])  # rigid, soft and, if run, rut: a column each
    size = HALF_FIGSIZE if len(terrains) == 2 else (HALF_FIGSIZE[0] * 1.5, HALF_FIGSIZE[1])
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(rows) + 1, len(terrains))
    names = {"rigid": "Rigid road", "soft": "Soft soil", "rut": "Rut soil"}
    for j, terr in enumerate(terrains):
        traj = result["traj"][terr]
        name = names[terr]
        for i, (title, ylabel, scale, sig) in enumerate(rows):
            ax = axes[i, j]
            for c in ctrls:
                ax.plot(t[sel], scale * np.asarray(sig(traj[c]))[sel], color=COLORS[c],
                        lw=0.8, label=LABELS[c])
            ax.set(title=f"{name}: {title}", xlabel="time t [s]", ylabel=ylabel)
            ax.legend(loc="upper right", fontsize=8)
        ax = axes[len(rows), j]
        m = result["metrics"][terr]
        x = np.arange(len(HALF_BARS))
        w = 0.35
        for k, c in enumerate(("lqr", "vic")):
            rel = [100 * np.mean(np.asarray(m[c][key]) / np.asarray(m["passive"][key]))
                   for key, _ in HALF_BARS]
            ax.bar(x + (k - 0.5) * w, rel, w, color=COLORS[c], label=LABELS[c])
        ax.axhline(100, color="k", lw=0.8)
        ax.set_xticks(x, [label for _, label in HALF_BARS], fontsize=8)
        ax.set(title=f"{name}: RMS relative to passive (mean of road ratios)",
               ylabel="% of passive")
        ax.legend(fontsize=8)
    fig.suptitle(f"jaxsus compare --vehicle half: ISO {cfg['road_class']}, "
                 f"{cfg['speed_m_s']:g} m/s, soil {cfg['soil']}, road 0 of {cfg['n_roads']} "
                 f"(first {window_s:g} s)\n{cfg['vehicle']}")
    fig.savefig(ensure_parent(path), dpi=FIG_DPI)
    return path
