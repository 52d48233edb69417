"""The steady soil bin and the multi-pass study on rut soil (`jaxsus multipass`).

A *soil bin* rolls a load-controlled rigid wheel (load W, N) over flat ground, one cell
per step: at each step the sinkage solves W_soil(z; window) = W, the window's columns
take their new maxima, the window advances one cell, the rear cell leaves (its past
maximum and its plastic work b dx e(zeta_in, zeta_out) are recorded) and a new front cell
enters with the ground's state. The ground ahead is flat: virgin (zeta = 0) or the flat
rut of a previous pass (every cell at that pass's steady past maximum).

A *multi-pass* run rolls N identical wheels one after another, each over the steady rut
of the one before, and reports per pass the sinkage, the sinkage below the rut met, the
rut depth, the compaction resistance, the secant soil stiffness over +-10 % load and an
equivalent memoryless soil (eq. 18) fitted to the sinkage below the rut met.
docs/rut-soil.md defines each quantity.
"""

from __future__ import annotations

import json
import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._io import ensure_parent, json_safe
from ._params import Tire
from ._soil import Soil, sinkage
from ._validate import JaxsusError, check_positive, warn
from .rut_soil import RutSoil

LOAD_STEP = 0.10  # the secant stiffness and the equivalent soil use W (1 +- 10 %)
BISECTIONS = 64  # steps of the steady sinkage's bisection (float64: to the last bit)
STEADY_RTOL = 1e-7  # warn when the rolled sinkage still drifts by more than this


class SoilBin(NamedTuple):
    """One soil-bin run (arrays over the steps, SI units).

    - `z`: the wheel's sinkage at each step, m.
    - `released`: past maximum of the cell that left the window's rear at each step, m.
    - `energy`: plastic work done on that cell, b dx e(zeta_in, zeta_out), J.
    - `window`: the window's past maxima at the last solve (before its update), m.
    - `z_start`: the sinkage whose steady window the run started from, m.
    """

    z: jax.Array
    released: jax.Array
    energy: jax.Array
    window: jax.Array
    z_start: jax.Array


def steady_window(rut: RutSoil, z, zeta_met, diameter) -> jax.Array:
    """The window's past maxima (m, rear first) under a wheel that has rolled at constant
    sinkage `z` (m) over flat ground of past maximum `zeta_met` (m): a cell ahead of the
    bottom dead centre has its deepest penetration from one cell further ahead, a cell at
    or behind it from the bottom dead centre (z); the front cell has just entered."""
    x = jnp.asarray(rut.offsets(), dtype=jnp.result_type(z, float))
    ahead = z - jnp.concatenate([x[1:], x[-1:]]) ** 2 / diameter
    seen = jnp.where(x < 0, z, ahead)
    seen = seen.at[-1].set(-jnp.inf)  # the front cell: the ground as it is
    return jnp.maximum(zeta_met, seen)


def steady_sinkage(rut: RutSoil, tire: Tire, load, zeta_met) -> jax.Array:
    """The sinkage z (m) at which a wheel of load `load` (N) is in steady rolling over flat
    ground of past maximum `zeta_met` (m): W_soil(z; steady_window(z)) = load, by bisection
    in a bracket found on a fixed grid (a fixed number of steps, jnp only)."""
    load, zeta_met = jnp.asarray(load), jnp.asarray(zeta_met)

    def excess(z):
        return rut.window_force(z, steady_window(rut, z, zeta_met, tire.diameter), tire)[0] - load

    z_e = sinkage(rut.soil, load, tire.width, tire.diameter)
    cand = zeta_met + z_e * 2.0 ** jnp.arange(-2.0, 8.0, dtype=z_e.dtype)
    above = jax.vmap(excess)(cand) >= 0
    hi = jnp.where(jnp.any(above), jnp.min(jnp.where(above, cand, jnp.inf)), cand[-1])
    lo = jnp.maximum(jnp.max(jnp.where(above, 0.0, cand)), 0.0)

    def bisect(_, c):
        lo, hi = c
        mid = 0.5 * (lo + hi)
        up = excess(mid) < 0
        return jnp.where(up, mid, lo), jnp.where(up, hi, mid)
    lo, hi = jax.lax.fori_loop(0, BISECTIONS, bisect, (lo, hi))
    return 0.5 * (lo + hi)


def default_steps(rut: RutSoil) -> int:
    """Steps of a soil-bin run: two window lengths, so that the last window's cells all
    entered during the run."""
    return 2 * rut.n_cells


@eqx.filter_jit
def soil_bin(rut: RutSoil, tire: Tire, load, zeta_met, n_steps: int, z_start=None) -> SoilBin:
    """Roll a load-controlled rigid wheel (`load`, N; width and diameter of `tire`) over flat
    ground of past maximum `zeta_met` (m: 0 virgin, or a previous pass's steady maximum)
    for `n_steps` cells with `lax.scan`, starting from the steady window of `z_start` (m;
    default or NaN: `steady_sinkage`, so the run is steady from its first step and the
    recorded drift of z checks it). Each step: solve W_soil(z) = load (warm start: the last
    z), update the window's maxima, release the rear cell (its maximum and plastic work
    b dx e recorded), let the ground's next cell in. Jitted: one compile per window shape
    and `n_steps`."""
    load = jnp.asarray(load, dtype=jnp.result_type(load, float))
    zeta_met = jnp.asarray(zeta_met, dtype=load.dtype)
    steady = steady_sinkage(rut, tire, load, zeta_met)
    if z_start is None:
        z_start = steady
    z_start = jnp.asarray(z_start, dtype=load.dtype)
    z_start = jnp.where(jnp.isnan(z_start), steady, z_start)
    window = steady_window(rut, z_start, zeta_met, tire.diameter)
    b, dx = tire.width, rut.cell_size

    def step(carry, _):
        window, z_prev = carry
        z = rut.sinkage_under_load(load, window, tire, z_prev)
        after = rut.update_window(window, z, tire)
        released = after[0]
        energy = b * dx * rut.plastic_work(zeta_met, released, b)
        nxt = jnp.concatenate([after[1:], zeta_met[None]])
        return (nxt, z), (z, released, energy, window)

    _, (z, released, energy, windows) = jax.lax.scan(step, (window, z_start), None,
                                                     length=n_steps)
    return SoilBin(z=z, released=released, energy=energy, window=windows[-1], z_start=z_start)


def soil_bin_at_loads(rut: RutSoil, tire: Tire, loads, zeta_met, n_steps: int,
                      z_start=None) -> SoilBin:
    """`soil_bin` at each of `loads` (N) over the same ground (vmapped; every field gains a
    leading load axis). `z_start`: one start per load (NaN: the steady one), default all
    steady. One compiled program per window shape, number of loads and `n_steps`."""
    dtype = jnp.result_type(float)  # fixed, not weak, types: one compile for every caller
    loads = jnp.asarray(loads, dtype=dtype)
    z_start = jnp.full(loads.shape, jnp.nan, dtype) if z_start is None else z_start
    return _soil_bin_at_loads(rut, tire, loads, jnp.asarray(zeta_met, dtype=dtype),
                              int(n_steps), jnp.asarray(z_start, dtype=dtype))


@eqx.filter_jit
def _soil_bin_at_loads(rut, tire, loads, zeta_met, n_steps, z_start):
    return jax.vmap(lambda w, z0: soil_bin(rut, tire, w, zeta_met, n_steps, z0))(loads, z_start)


class PassResult(NamedTuple):
    """One pass of a multi-pass run (SI units).

    - `number`: the pass, 1 for the first wheel on virgin ground.
    - `sinkage_m`: steady sinkage z_N below the undisturbed surface.
    - `rut_met_m`: rut depth of the ground the wheel met (0 on virgin ground).
    - `below_rut_m`: z_N minus `rut_met_m`: the sinkage a memoryless soil must give.
    - `max_depth_m`: past maximum of the released cells (= z_N in steady rolling).
    - `rut_depth_m`: permanent rut depth left, s = zeta - p_max / k_u.
    - `compaction_resistance_n`: plastic work per metre of track, N (= J/m).
    - `secant_stiffness_n_per_m`: 0.2 W / (z(1.1 W) - z(0.9 W)) on the same ground.
    - `n_eff`, `k_eff`: the equivalent eq. 18 soil (k_c = 0, k_phi = k_eff in N/m^(n+2)),
      see `fit_equivalent`; `k_eff` None where n_eff is outside (0, 3).
    - `drift_m`: the largest change of the rolled sinkage over the run (steadiness check).
    """

    number: int
    sinkage_m: float
    rut_met_m: float
    below_rut_m: float
    max_depth_m: float
    rut_depth_m: float
    compaction_resistance_n: float
    secant_stiffness_n_per_m: float
    n_eff: float
    k_eff: float | None
    drift_m: float


class MultipassResult(NamedTuple):
    """A multi-pass run: the settings, one `PassResult` per pass, and per pass the steady
    window (past maxima before the last solve, m) and the cell offsets (m) for figures."""

    rut: RutSoil
    tire: Tire
    load_n: float
    passes: list
    windows: list
    offsets: np.ndarray


def fit_equivalent(load, below, secant_stiffness, width, diameter) -> tuple[float, float | None]:
    """`(n_eff, k_eff)`: the eq. 18 soil (k_c = 0) that a memoryless quarter car needs to sit
    like this pass: at the load W (N) its sinkage is the sinkage below the rut met, y (m),
    and its tangent stiffness m W / y (eq. 18's soil spring, `soil_stiffness`) is the secant
    stiffness k (N/m). So m = k y / W, n_eff = m - 1/2 (eq. 18's exponent is (2n+1)/2) and
    k_eff = 3 W / (b (3 - n_eff) sqrt(D) y^m) (N/m^(n+2)); `k_eff` is None where n_eff is
    outside (0, 3), eq. 18's range."""
    m = secant_stiffness * below / load
    n_eff = m - 0.5
    if not (0.0 < n_eff < 3.0):
        return n_eff, None
    k_eff = 3.0 * load / (width * (3.0 - n_eff) * math.sqrt(diameter) * below ** m)
    return n_eff, float(k_eff)


def multipass(rut: RutSoil, tire: Tire, load, passes: int, *, n_steps: int | None = None,
              warn_unsteady: bool = True) -> MultipassResult:
    """Roll `passes` identical wheels (load `load`, N) one after another over flat ground,
    each over the steady rut of the one before (`soil_bin` at W and W (1 +- 10 %)), and
    return the per-pass `PassResult`s. Warns where the contact reaches a window end or the
    rolled sinkage is not steady."""
    load = float(load)
    check_positive("load", load, "N")
    if int(passes) != passes or passes < 1:
        raise JaxsusError(f"passes must be an integer >= 1, got {passes!r}")
    n_steps = default_steps(rut) if n_steps is None else int(n_steps)
    b, D = float(tire.width), float(tire.diameter)
    loads = jnp.asarray([load * (1 - LOAD_STEP), load, load * (1 + LOAD_STEP)])
    zeta_met, rut_met = 0.0, 0.0
    out, windows = [], []
    for k in range(1, int(passes) + 1):
        run = jax.device_get(soil_bin_at_loads(rut, tire, loads, jnp.asarray(zeta_met),
                                               n_steps, jnp.full(3, jnp.nan)))
        z = np.asarray(run.z)[:, -1]
        drift = float(np.max(np.abs(np.asarray(run.z) - z[:, None])))
        zeta_out = float(np.asarray(run.released)[1, -1])
        s = float(rut.rebound_depth(zeta_out, b))
        R_c = float(np.asarray(run.energy)[1, -1]) / rut.cell_size
        below = float(z[1]) - rut_met
        secant = 2 * LOAD_STEP * load / float(z[2] - z[0])
        n_eff, k_eff = fit_equivalent(load, below, secant, b, D)
        out.append(PassResult(
            number=k, sinkage_m=float(z[1]), rut_met_m=rut_met, below_rut_m=below,
            max_depth_m=zeta_out, rut_depth_m=s, compaction_resistance_n=R_c,
            secant_stiffness_n_per_m=secant, n_eff=n_eff, k_eff=k_eff, drift_m=drift))
        windows.append(np.asarray(run.window)[1])
        if warn_unsteady:
            _check_pass(rut, tire, float(np.max(z)), drift, k)
        zeta_met, rut_met = zeta_out, s
    return MultipassResult(rut=rut, tire=tire, load_n=load, passes=out, windows=windows,
                           offsets=rut.offsets())


def _check_pass(rut, tire, z_max, drift, k):
    D = float(tire.diameter)
    reach_front = math.sqrt(D * z_max)
    k_w = float(rut.column_modulus(tire.width))
    x_r = math.sqrt(D * k_w * z_max ** float(rut.soil.n)
                    / float(rut.unloading_stiffness(z_max, tire.width)))
    if reach_front >= rut.window_front:
        warn(f"pass {k}: the front contact reaches {reach_front:.3g} m ahead, beyond the "
             f"window's {rut.window_front:g} m (lengthen RutSoil.window_front)")
    if x_r >= rut.window_rear:
        warn(f"pass {k}: the rear contact reaches {x_r:.3g} m behind, beyond the window's "
             f"{rut.window_rear:g} m (lengthen RutSoil.window_rear)")
    if drift > STEADY_RTOL * z_max:
        warn(f"pass {k}: the rolled sinkage drifts by {drift:.3g} m: not steady")


def equivalent_soil(result: MultipassResult, number: int) -> Soil | None:
    """The memoryless `Soil` (n = n_eff, k_c = 0, k_phi = k_eff; c and phi of the rut soil's
    Bekker soil) whose eq. 18 sinkage at the run's load is pass `number`'s sinkage below
    the rut met and whose soil stiffness there is its secant stiffness (`fit_equivalent`);
    None where the fit is outside eq. 18's range."""
    p = result.passes[number - 1]
    if p.k_eff is None:
        return None
    base = result.rut.soil
    return Soil(n=p.n_eff, k_c=0.0, k_phi=p.k_eff, c=base.c, phi=base.phi,
                name=f"{base.name}_pass{number}")


def multipass_json(result: MultipassResult) -> dict:
    """The run as a JSON-ready dict: `load_n`, `cell_size_m`, the rut soil's settings and
    `passes`, one object per pass with `pass`, `sinkage_m`, `below_rut_m`, `rut_depth_m`,
    `compaction_resistance_n`, `secant_stiffness_n_per_m`, `n_eff`, `k_eff` (None where no
    eq. 18 soil fits)."""
    rut = result.rut
    return json_safe({
        "load_n": result.load_n, "cell_size_m": rut.cell_size, "soil": rut.soil.name,
        "unloading_stiffness_pa_per_m": float(rut.k_0),
        "unloading_slope_pa_per_m2": float(rut.A_u),
        "passes": [{"pass": p.number, "sinkage_m": p.sinkage_m, "below_rut_m": p.below_rut_m,
                    "rut_depth_m": p.rut_depth_m,
                    "compaction_resistance_n": p.compaction_resistance_n,
                    "secant_stiffness_n_per_m": p.secant_stiffness_n_per_m,
                    "n_eff": p.n_eff, "k_eff": p.k_eff} for p in result.passes]})


def write_equivalent_soils(result: MultipassResult, folder: str) -> list:
    """Write each pass's equivalent soil as `multipass_soil_passN.json` in `folder` (the
    format `load_soil` and `--soil FILE.json` read: n, k_c, k_phi, c, phi, name, SI units,
    with the pass, load and sinkage it was fitted to); returns the paths (None for a pass
    without one)."""
    import os

    paths = []
    for p in result.passes:
        soil = equivalent_soil(result, p.number)
        if soil is None:
            paths.append(None)
            continue
        path = ensure_parent(os.path.join(folder, f"multipass_soil_pass{p.number}.json"))
        with open(path, "w") as fh:
            json.dump({**soil.to_dict(), "pass": p.number, "load_n": result.load_n,
                       "below_rut_m": p.below_rut_m,
                       "secant_stiffness_n_per_m": p.secant_stiffness_n_per_m,
                       "fitted_to": "eq. 18 at load_n: sinkage = below_rut_m, soil "
                                    "stiffness m W / z = secant_stiffness_n_per_m"},
                      fh, indent=1)
        paths.append(path)
    return paths


COLUMNS = (("pass", "N", "[-]", "{:d}"), ("z_N", "sinkage_m", "[mm]", "{:.2f}"),
           ("below rut", "below_rut_m", "[mm]", "{:.2f}"),
           ("rut depth", "rut_depth_m", "[mm]", "{:.2f}"),
           ("R_c", "compaction_resistance_n", "[N]", "{:.1f}"),
           ("k_soil", "secant_stiffness_n_per_m", "[kN/m]", "{:.1f}"),
           ("n_eff", "n_eff", "[-]", "{:.3f}"), ("k_eff", "k_eff", "[kN/m^(n+2)]", "{:.0f}"))
_SCALE = {"[mm]": 1e3, "[kN/m]": 1e-3, "[kN/m^(n+2)]": 1e-3}


def multipass_table(result: MultipassResult) -> str:
    """The per-pass table as aligned text, units in the headers (mm, N, kN/m, kN/m^(n+2))."""
    head = [c[0] for c in COLUMNS]
    units = [c[2] for c in COLUMNS]
    rows = []
    for p in result.passes:
        row = []
        for _, key, unit, fmt in COLUMNS:
            v = p.number if key == "N" else getattr(p, key)
            row.append("-" if v is None else fmt.format(v * _SCALE.get(unit, 1)
                                                        if key != "N" else v))
        rows.append(row)
    widths = [max(len(r[i]) for r in [head, units, *rows]) for i in range(len(head))]
    fmt = lambda r: "  ".join(c.rjust(w) for c, w in zip(r, widths))
    return "\n".join(fmt(r) for r in [head, units, *rows])


def plot_multipass(result: MultipassResult, path: str) -> str:
    """Three panels: the steady contact pressure along the window per pass, the depths
    (sinkage, below the rut met, rut depth) against the pass, and the compaction resistance
    with the secant soil stiffness. Writes a PNG; returns `path`."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rut, tire = result.rut, result.tire
    fig = Figure(figsize=(13, 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    ax_p, ax_z, ax_r = fig.subplots(1, 3)
    x = result.offsets
    for p, window in zip(result.passes, result.windows):
        d = p.sinkage_m - x * x / float(tire.diameter)
        press = np.asarray(rut.pressure(d, window, tire.width))
        ax_p.plot(x * 1e3, press / 1e3, lw=1.4, label=f"pass {p.number}")
    ax_p.set(xlabel="x from the bottom dead centre [mm] (rear < 0 < front)",
             ylabel="column pressure [kPa]", title="Steady contact pressure under the wheel")
    reach = max(math.sqrt(float(tire.diameter) * p.sinkage_m) for p in result.passes)
    ax_p.set_xlim(-0.05e3, min(rut.window_front, 1.2 * reach) * 1e3)
    ax_p.legend(fontsize=8)
    N = [p.number for p in result.passes]
    ax_z.plot(N, [p.sinkage_m * 1e3 for p in result.passes], "o-", label="sinkage z_N")
    ax_z.plot(N, [p.below_rut_m * 1e3 for p in result.passes], "s-",
              label="below the rut met")
    ax_z.plot(N, [p.rut_depth_m * 1e3 for p in result.passes], "^--", label="rut depth left")
    ax_z.set(xlabel="pass N", ylabel="depth [mm]", title="Sinkage and rut per pass")
    ax_z.legend(fontsize=8)
    ax_r.plot(N, [p.compaction_resistance_n for p in result.passes], "o-", color="tab:red",
              label="compaction resistance R_c [N]")
    ax_r.set(xlabel="pass N", ylabel="R_c [N]", title="Resistance and stiffness per pass")
    ax_k = ax_r.twinx()
    ax_k.plot(N, [p.secant_stiffness_n_per_m / 1e3 for p in result.passes], "s--",
              color="tab:blue", label="secant soil stiffness [kN/m]")
    ax_k.set_ylabel("k_soil [kN/m]")
    lines = ax_r.get_lines() + ax_k.get_lines()
    ax_r.legend(lines, [ln.get_label() for ln in lines], fontsize=8, loc="center right")
    for a in (ax_p, ax_z, ax_r):
        a.grid(True, alpha=0.3)
    fig.suptitle(f"Multi-pass on {rut.soil.name}: load {result.load_n:g} N, cells "
                 f"{rut.cell_size * 1e3:g} mm, k_0 {float(rut.k_0):g} Pa/m, "
                 f"A_u {float(rut.A_u):g} Pa/m^2", fontsize=10)
    fig.savefig(ensure_parent(path), dpi=110)
    return path
