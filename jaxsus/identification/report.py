"""Presentation of an identification: the paper's Table 1 (`format_table1`) and Fig. 2
(`plot_identification`, matplotlib's object-oriented API only: no pyplot state)."""

from __future__ import annotations

import numpy as np

from .._io import ensure_parent
from .._validate import JaxsusError
from .plate_test import PlateTest
from .result import Identification

_METHOD_LABEL = {
    "wls": "WLS: log-linear weighted least squares, W_i = sigma_i^2 (paper)",
    "ols": "OLS: log-linear ordinary least squares, W_i = 1",
    "nls": "NLS: nonlinear least squares on sigma, Levenberg-Marquardt over physical soils",
}


def format_table1(result: Identification) -> str:
    """The paper's Table 1 layout: n, k_c in kN/m^(n+1), k_phi in kN/m^(n+2) (+ CI, per plate)."""
    r = result
    P, N = len(r.plate_radii), sum(r.plate_counts)
    has_ci = r.ci is not None
    lines = ["Table 1. Identification results of Bekker model parameters",
             f"({_METHOD_LABEL[r.method]}; {P} plates, {N} readings"
             + (f"; {r.source}" if r.source else "") + ")", ""]
    head = f"  {'Parameter':<10} {'Value':>12}  {'Unit':<12}"
    if has_ci:
        head += f"  {int(round(r.ci['level'] * 100))} % CI (bootstrap, B = {r.ci['n_boot']})"
    head = head.rstrip()
    lines += [head, "  " + "-" * (len(head) - 2)]
    rows = [("n", r.n, 1.0, "-"), ("k_c", r.k_c, 1e-3, "kN/m^(n+1)"),
            ("k_phi", r.k_phi, 1e-3, "kN/m^(n+2)")]
    for key, v, f, unit in rows:
        line = f"  {key:<10} {v * f:>12.5g}  {unit:<12}"
        if has_ci:
            lo, hi = r.ci[key]
            line += f"  [{lo * f:.5g}, {hi * f:.5g}]"
        lines.append(line)
    lines.append("")
    for j, (b, c, K) in enumerate(zip(r.plate_radii, r.plate_counts, r.plate_K)):
        nj = f"n_j = {r.plate_n[j]:.4f}, " if r.plate_n is not None else ""
        lines.append(f"  plate {j + 1}: radius {b * 1e3:g} mm, {c} readings, {nj}"
                     f"K_j = ln(k_c/b + k_phi) = {K:.5f}")
    lines.append(f"  RMS pressure residual: {r.rms_residual / 1e3:.4g} kPa")
    if r.method == "nls":
        info = r.info
        state = ("converged" if info.get("converged") else
                 f"NOT converged ({info.get('status')}: {info.get('message')})")
        lines.append(f"  Levenberg-Marquardt: {state} after {info.get('iterations')} iterations "
                     f"({info.get('residual')} residuals)")
        for k in info.get("at_bound", ()):
            lines.append(f"  {k} = 0 is on its bound (k >= 0): the data do not resolve it")
    if has_ci and r.ci.get("n_failed"):
        lines.append(f"  bootstrap: {r.ci['n_failed']} of {r.ci['n_boot']} resamples failed "
                     "and were left out")
    if not r.physical:
        lines.append("  warning: not a physical soil (need 0 < n < 3, k_c >= 0, k_phi >= 0): the "
                     "data do not resolve these parameters")
    return "\n".join(ln.rstrip() for ln in lines)


def plot_identification(test: PlateTest, result: Identification, path: str | None = None,
                        *, title: str | None = None):
    """The paper's Fig. 2: measured pressure-sinkage points per plate and the fitted curves.

    Sinkage in mm, pressure in kPa. With bootstrap samples in `result`, each curve gets its
    pointwise percentile band. Writes a PNG to `path` if given (a missing parent folder is
    created); returns the matplotlib Figure (no pyplot: nothing global is touched).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.6), dpi=130)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    zmax = float(np.max(test.sinkage)) * 1.05
    zz = np.linspace(0.0, zmax, 300)
    colors = ["C0", "C3", "C2", "C1", "C4", "C5", "C6", "C7"]
    for j, b in enumerate(test.plate_radii):
        c = colors[j % len(colors)]
        zj, sj = test.plate(j)
        ax.plot(zj * 1e3, sj / 1e3, "o", ms=4, color=c, alpha=0.75,
                label=f"measured, plate radius {b * 1e3:g} mm")
        ax.plot(zz * 1e3, result.pressure(zz, b) / 1e3, "-", color=c, lw=1.8,
                label=f"fit, plate radius {b * 1e3:g} mm")
        if result.samples is not None:
            S = result.samples[np.all(np.isfinite(result.samples), axis=1)]
            curves = (S[:, 1:2] / b + S[:, 2:3]) * zz[None, :] ** S[:, 0:1]
            lvl = result.ci["level"]
            lo, hi = np.quantile(curves, [(1 - lvl) / 2, (1 + lvl) / 2], axis=0)
            ax.fill_between(zz * 1e3, lo / 1e3, hi / 1e3, color=c, alpha=0.18, lw=0,
                            label=f"{int(round(lvl * 100))} % bootstrap band" if j == 0 else None)
    ax.set_xlabel("sinkage z (mm)")
    ax.set_ylabel("pressure $\\sigma$ (kPa)")
    ax.set_xlim(0, zmax * 1e3)
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    if title is None:
        title = (f"Pressure-sinkage, {result.method.upper()} fit: $n$ = {result.n:.3f}, "
                 f"$k_c$ = {result.k_c / 1e3:.3g} kN/m$^{{n+1}}$, "
                 f"$k_\\phi$ = {result.k_phi / 1e3:.4g} kN/m$^{{n+2}}$")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    if path is not None:
        try:
            fig.savefig(ensure_parent(path))
        except OSError as e:
            raise JaxsusError(f"cannot write plot {path}: {e.strerror or e}") from None
        except ValueError as e:  # matplotlib: unknown image format (the file extension)
            raise JaxsusError(f"cannot write plot {path}: {e}") from None
    return fig
