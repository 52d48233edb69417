"""`jaxsus compare`: passive, LQR and VIC on the default scenario, rigid and soft.

A thin layer over `simulate`: builds the models (every controller behind the
same actuator, ideal by default), runs the batch, tabulates absolute and
relative metrics beside the paper's (docs/model.md section 8), reports the ISO
2631-1 ride comfort (section 9: Wk-weighted RMS, VDV and the standard's comfort
band per controller), and keeps the time history of road 0 only (the one that
is plotted).
"""

from __future__ import annotations

import sys

import jax
import numpy as np

from .._actuator import Actuator
from .._comfort import COMFORT_BANDS, comfort_band
from .._metrics import ALL_METRIC_UNITS, METRIC_NAMES, RANGE_METRICS
from .._range import warn_if_out_of_range
from .._model import DEFAULT_DT, Model
from ..vehicles import Vehicle
from .._road import DEFAULT_ROAD_CLASS, DEFAULT_SPEED, generate_roads, iso_road, n_steps_for
from .._simulate import simulate
from .._soil import DEFAULT_SOIL, Rigid, get_soil
from .._validate import JaxsusError
from ..controllers import LQR, VIC, Passive
from ..vehicles.half_car import CORNERS, flatten_corners
from .numbers import PAPER_MEAN_POWER_W, PAPER_PEAK_SUSP_DEFL_BOUND_M, PAPER_RELATIVE_TO_PASSIVE

CONTROLLER_ORDER = ("passive", "lqr", "vic")
DEFAULT_N_ROADS = 16
DEFAULT_DURATION = 10.0  # s
# Up to this many road samples (n_roads x n_steps; 10 MB of history per signal in float64)
# the batch keeps every road's time history and one program runs per model (compilation
# is most of a small comparison's time); beyond it, road 0 is simulated again on its own.
ONE_PROGRAM_SAMPLES = 1_250_000


def run_compare(*, n_roads: int = DEFAULT_N_ROADS, duration: float = DEFAULT_DURATION,
                dt: float = DEFAULT_DT, seed: int = 0, road_class: str = DEFAULT_ROAD_CLASS,
                speed: float = DEFAULT_SPEED, soil=None, vehicle=None, vic=None,
                actuator: Actuator | None = None, rut=None, controllers=CONTROLLER_ORDER,
                progress=True) -> dict:
    """Run the comparison. Returns a dict of per-road metrics, trajectories of road 0, and t.

    `actuator` (default the ideal `Actuator()`) is the same for every controller.
    `vehicle` may be a `HalfCar` (at `speed`): its roads hold N_L more samples, the LQR is
    each corner's, the VIC per corner, and its per-corner metrics are NAME_front and
    NAME_rear in `metrics`.

    `rut`: a `RutTerrain` (at `speed` and `dt`) to run as a third terrain "rut" beside
    rigid and soft, on the same roads (its metrics also hold the rut soil's); None
    (default): rigid and soft only.

    `controllers`: which of "passive", "lqr", "vic" to run (default all three; "passive"
    always, every ratio being to it), run and tabulated in that order whatever the order
    given: fewer runs (each a compiled program) where only some are wanted.

    Keys: `metrics[terrain][controller]` -> dict of arrays `(n_roads,)`;
    `traj[terrain][controller]` -> `Observation` of road 0 (numpy arrays `(n_steps,)`);
    `t` (s); `config`. Memory: one road's time history per model, whatever `n_roads`.
    """
    from ..vehicles.convoy import refuse_convoy
    refuse_convoy(vehicle, "run_compare")
    run = _check_controllers(controllers)
    vehicle = Vehicle() if vehicle is None else vehicle
    half = vehicle.n_corners > 1
    if half and vehicle.speed != float(speed):
        raise JaxsusError(f"the half car runs at {vehicle.speed:g} m/s (its wheelbase delay); "
                          f"the comparison's roads are at {float(speed):g} m/s: build "
                          f"HalfCar(speed={float(speed):g})")
    soil = get_soil(DEFAULT_SOIL) if soil is None else soil
    if rut is not None:
        from ..rut_soil import RutTerrain

        if not isinstance(rut, RutTerrain):
            raise JaxsusError(f"rut must be a RutTerrain, got {type(rut).__name__}")
        if abs(rut.speed - float(speed)) > 1e-12 * float(speed):
            raise JaxsusError(f"the rut terrain's speed ({rut.speed:g} m/s) must be the "
                              f"comparison's ({float(speed):g} m/s)")
    vic = VIC() if vic is None else vic
    actuator = Actuator() if actuator is None else actuator
    n_steps = n_steps_for(duration, dt)
    # the half car's front wheel runs N_L samples ahead: n_steps periods need N_L more
    roads = generate_roads(seed, iso_road(road_class, speed), n_roads,
                           n_steps + vehicle.delay_steps, dt)
    # the LQR is designed even when not run: the config records its gain
    controllers = {"passive": Passive(), "lqr": LQR.design(vehicle), "vic": vic}
    out = {"metrics": {}, "traj": {}, "config": dict(
        n_roads=n_roads, duration_s=duration, dt_s=dt, seed=seed, road_class=road_class,
        speed_m_s=speed, soil=soil.name, lqr_K=np.asarray(controllers["lqr"].K).tolist(),
        k_t=np.asarray(vehicle.tire.k_t, np.float64).tolist(),
        W_s=np.asarray(vehicle.static_load, np.float64).tolist(),
        actuator=actuator.to_dict())}
    if half:
        out["config"]["vehicle"] = vehicle.describe()
        # the dynamics' arms l_f L_eff / L, l_r L_eff / L (m): heave and pitch from the corners
        out["config"]["arms_m"] = [float(vehicle.l_f_eff), float(vehicle.l_r_eff)]
    grounds = {"rigid": Rigid(), "soft": soil}
    if rut is not None:  # only then: the default comparison's config is unchanged
        from ..montecarlo import rut_config

        grounds["rut"] = rut
        out["config"]["rut"] = rut_config(rut.rut, [rut])
    raw = {}
    jobs = [(t, c) for t in grounds for c in run]
    for i, (terr, name) in enumerate(jobs, 1):
        if progress:
            print(f"[{i}/{len(jobs)}] {terr:5s} {name:7s} {n_roads} roads x {duration:g} s",
                  file=sys.stderr, flush=True)
        model = Model(vehicle=vehicle, terrain=grounds[terr],
                      controller=controllers[name], dt=dt, actuator=actuator)
        if n_roads * n_steps <= ONE_PROGRAM_SAMPLES:
            # one compiled program: the batch keeps every road's history, road 0 is plotted
            res = simulate(model, roads, trajectory=True, range_warning=False)
            traj = jax.tree.map(lambda x: np.asarray(x[0]), res.trajectory)
        else:  # the batch without histories, then the plotted road alone
            res = simulate(model, roads, range_warning=False)
            traj = jax.tree.map(np.asarray, simulate(model, roads[0], trajectory=True,
                                                     range_warning=False).trajectory)
        raw[terr, name] = res.metrics.as_dict()
        # the half car's per-corner metrics as NAME_front, NAME_rear
        out["metrics"].setdefault(terr, {})[name] = flatten_corners(raw[terr, name])
        out["traj"].setdefault(terr, {})[name] = traj
        out["t"] = np.asarray(res.t)
    # the model's range: one warning for all the runs together
    warn_if_out_of_range({k: np.concatenate([raw[t, c][k] for t, c in jobs])
                          for k in RANGE_METRICS}, vehicle, what="road run")
    return out


def _check_controllers(controllers) -> tuple[str, ...]:
    """`controllers` of `run_compare` as a tuple in table order; a one-line error otherwise."""
    names = (controllers,) if isinstance(controllers, str) else tuple(controllers)
    bad = [c for c in names if c not in CONTROLLER_ORDER]
    if bad or "passive" not in names:
        raise JaxsusError(f"controllers must be some of {', '.join(CONTROLLER_ORDER)} with "
                          f"passive among them (the ratios are to it), got {list(names)}")
    return tuple(c for c in CONTROLLER_ORDER if c in names)


def controllers_of(result: dict) -> tuple[str, ...]:
    """The controllers of `result` (of `run_compare`), in table order: passive first."""
    return tuple(next(iter(result["metrics"].values())))


def _active(result: dict) -> tuple[str, ...]:
    """The controllers of `result` other than passive (those with ratios to it)."""
    return tuple(c for c in controllers_of(result) if c != "passive")


def terrains(result: dict) -> tuple[str, ...]:
    """The terrains of `result` (of `run_compare`): rigid, soft and, if run, rut."""
    return tuple(result["metrics"])


def _title(result: dict, terr: str) -> str:
    """A terrain block's title: the rut soil's with its settings."""
    if terr != "rut":
        return f"{terr.upper()} ground"
    r = result["config"]["rut"]
    g = r["grids"][0]
    return (f"RUT ground ({r['soil']} with memory, k_0 {r['unloading_stiffness_pa_per_m']:g} "
            f"Pa/m, A_u {r['unloading_slope_pa_per_m2']:g} Pa/m^2, {g['n_sub']} sub-steps, "
            f"cells {1e3 * g['cell_size_m']:g} mm{', enveloping' if g.get('enveloping') else ''})")


def _rut_block(result: dict) -> list[str]:
    """Ratios to passive on the soil with memory beside those on the memoryless soil (the
    same roads): what the memory changes in each controller's gain."""
    active = _active(result)
    if "rut" not in result["metrics"] or not active:
        return []
    half = is_half(result)
    keys = (("rms_acc_cg", "rms_acc_pitch", "rms_susp_defl_front", "rms_susp_defl_rear",
             "rms_tire_defl_front", "rms_tire_defl_rear", "rut_depth_front", "rut_depth_rear",
             "compaction_power_front", "compaction_power_rear") if half else
            ("rms_body_acc", "rms_susp_defl", "rms_tire_defl", "wk_rms_body_acc", "rut_depth",
             "compaction_power"))
    w = max(len(k) for k in keys) + 2
    lines = ["\nRUT ground relative to passive beside SOFT ground (mean of per-road ratios; "
             "- : not on the memoryless soil)",
             f"{'metric':<{w}}" + "".join(f"{f'{c.upper()} {terr}':>10}" for c in active
                                              for terr in ("soft", "rut"))]
    for k in keys:
        row = f"{k:<{w}}"
        for c in active:
            for terr in ("soft", "rut"):
                m = result["metrics"][terr]
                row += (f"{100 * np.mean(m[c][k] / m['passive'][k]):>9.1f}%" if k in m[c]
                        else f"{'-':>10}")
        lines.append(row)
    return lines


def is_half(result: dict) -> bool:
    """Whether `result` (of `run_compare`) is the half car's."""
    return "vehicle" in result["config"]


def _wk_keys(result: dict) -> tuple[str, ...]:
    """The Wk-weighted channels: the quarter car's body, or each half-car corner's."""
    if is_half(result):
        return tuple(f"wk_rms_body_acc_{c}" for c in CORNERS)
    return ("wk_rms_body_acc",)


def _range_shown(by_controller: dict) -> tuple[str, ...]:
    """The range metrics some controller has non-zero on some road (the tables show only
    those: inside the model's range they are all 0)."""
    return tuple(k for k in RANGE_METRICS
                 if any(np.any(np.asarray(m[k]) != 0) for m in by_controller.values()))


def peak_summary(peaks, bound: float = PAPER_PEAK_SUSP_DEFL_BOUND_M) -> dict:
    """Per-road peak suspension deflections (m) summarised: the largest, the mean, and how
    many roads exceed `bound` (m)."""
    peaks = np.asarray(peaks)
    return {"max_m": float(np.max(peaks)), "mean_of_road_peaks_m": float(np.mean(peaks)),
            "n_roads_over_bound": int(np.sum(peaks > bound)), "n_roads": int(peaks.size),
            "bound_m": bound}


def comfort_summary(result: dict) -> list[tuple[str, str, dict]]:
    """Per terrain and controller: the mean Wk-weighted RMS (m/s^2) and VDV (m/s^1.75) over
    roads, the mean per-road ratio of the Wk RMS to passive, and the ISO 2631-1 comfort band
    of the mean Wk RMS. Rows `(terrain, controller, summary)` in table order."""
    rows = []
    for terr in terrains(result):
        by_c = result["metrics"][terr]
        for c in controllers_of(result):
            for key in _wk_keys(result):  # the half car: a row per corner (terrain, "vic front")
                suffix = key.removeprefix("wk_rms_body_acc")
                wk = np.asarray(by_c[c][key])
                rel = np.mean(wk / np.asarray(by_c["passive"][key]))
                rows.append((terr, c + suffix.replace("_", " "), {
                    "wk_rms_body_acc": float(np.mean(wk)),
                    "vdv_body_acc": float(np.mean(by_c[c]["vdv_body_acc" + suffix])),
                    "relative_to_passive": float(rel),
                    "comfort_band": comfort_band(np.mean(wk))}))
    return rows


def _half_table(result: dict) -> str:
    """The half car's tables: every metric (per corner: NAME_front, NAME_rear) as mean +- sd
    over roads per terrain, then the soft-ground ratios to passive of its body's heave and
    pitch and each corner's deflections, and the corners' ISO 2631-1 Wk comfort."""
    n = result["config"]["n_roads"]
    run, active = controllers_of(result), _active(result)
    lines = [result["config"]["vehicle"],
             Actuator(**result["config"].get("actuator", {})).describe()]
    for terr in terrains(result):
        m = result["metrics"][terr]
        names = list(m["passive"])
        w = max(len(k) for k in names) + 1
        lines.append(f"\n{_title(result, terr)}: mean over {n} roads (+- standard deviation)")
        lines.append(f"{'metric':<{w}}{'unit':<9}" + "".join(f"{c:>22}" for c in run))
        for k in names:
            base = k.removesuffix("_front").removesuffix("_rear")
            if base in RANGE_METRICS and not any(np.any(np.asarray(m[c][k]) != 0)
                                                 for c in run):
                continue  # 0 everywhere: inside the model's range
            row = f"{k:<{w}}{ALL_METRIC_UNITS[base]:<9}"
            for c in run:
                row += f"{np.mean(m[c][k]):>13.4g} +-{np.std(m[c][k]):<7.2g}"
            lines.append(row)
    if active:  # no ratios with passive alone
        lines.append("\nratios to passive on the same roads (mean of per-road ratios)")
        keys = ("rms_acc_cg", "rms_acc_pitch", "rms_susp_defl_front", "rms_susp_defl_rear",
                "rms_tire_defl_front", "rms_tire_defl_rear")
        lines.append(f"{'terrain':<8}{'metric':<22}" + "".join(f"{c:>10}" for c in active))
        for terr in terrains(result):
            m = result["metrics"][terr]
            for k in keys:
                lines.append(f"{terr:<8}{k:<22}" + "".join(
                    f"{100 * np.mean(m[c][k] / m['passive'][k]):>9.1f}%" for c in active))
    lines += _rut_block(result)
    lines.append(f"\nRIDE COMFORT per ISO 2631-1: each corner's vertical body acceleration "
                 f"weighted by Wk, mean over {n} roads (rms_acc_pitch is unweighted: "
                 "docs/comfort.md)")
    lines.append(f"{'terrain':<8}{'controller':<14}{'Wk RMS':>10}{'VDV':>13}{'vs passive':>12}"
                 "  comfort band")
    for terr, c, cs in comfort_summary(result):
        rel = "" if c.startswith("passive") else f"{100 * cs['relative_to_passive']:.1f}%"
        lines.append(f"{terr:<8}{c:<14}{cs['wk_rms_body_acc']:>10.3f}"
                     f"{cs['vdv_body_acc']:>13.3f}{rel:>12}  {cs['comfort_band']}")
    lines.append("The LQR is each corner's quarter-car design; the VIC runs per corner with "
                 "its corner's sprung mass (docs/model.md, the half car). The paper's numbers "
                 "are the quarter car's: not shown here.")
    return "\n".join(lines)


def compare_table(result: dict) -> str:
    """Plain-text tables: absolute metrics (mean +- sd over roads) and ratios to passive."""
    if is_half(result):
        return _half_table(result)
    n = result["config"]["n_roads"]
    run, active = controllers_of(result), _active(result)
    lines = [Actuator(**result["config"].get("actuator", {})).describe()]
    w = max(16, max(len(k) for k in METRIC_NAMES) + 1)  # the metric name column
    for terr in terrains(result):
        m = result["metrics"][terr]
        # the rut soil's own metrics after the others (compaction_resistance: a wider name)
        names = list(METRIC_NAMES) + [k for k in m["passive"] if k not in METRIC_NAMES]
        w_t = max(w, max(len(k) for k in names) + 1)
        lines.append(f"\n{_title(result, terr)}: mean over {n} roads (+- standard deviation)")
        lines.append(f"{'metric':<{w_t}}{'unit':<7}"
                     + "".join(f"{c:>22}" for c in run))
        for k in names:
            if k in RANGE_METRICS and k not in _range_shown(m):
                continue  # 0 everywhere: inside the model's range
            row = f"{k:<{w_t}}{ALL_METRIC_UNITS[k]:<7}"
            for c in run:
                v = m[c][k]
                row += f"{np.mean(v):>13.4g} +-{np.std(v):<7.2g}"
            lines.append(row)
    soft = result["metrics"]["soft"]
    if active:  # no ratios with passive alone
        lines.append("\nSOFT ground relative to passive on the same roads (mean of per-road ratios)"
                     " beside the paper (docs/model.md section 8)")
        lines.append(f"{'metric':<16}" + "".join(f"{c.upper() + ' ours':>10}"
                                                 f"{c.upper() + ' paper':>11}" for c in active))
        for k in ("rms_body_acc", "rms_susp_defl", "rms_tire_defl", "wk_rms_body_acc"):
            row = f"{k:<16}"
            for c in active:
                ratio = np.mean(soft[c][k] / soft["passive"][k])
                paper = PAPER_RELATIVE_TO_PASSIVE.get(k, {}).get(c)
                row += f"{100 * ratio:>9.1f}%" + (f"{100 * paper:>10.1f}%" if paper
                                                  else f"{'-':>11}")
            lines.append(row)
        lines.append(f"{'mean_abs_power':<16}" + "".join(
            f"{np.mean(soft[c]['mean_abs_power']):>8.1f} W{PAPER_MEAN_POWER_W[c]:>9.1f} W"
            for c in active))
    bound_mm = 1e3 * PAPER_PEAK_SUSP_DEFL_BOUND_M
    lines.append(f"\nSOFT ground peak suspension deflection |z_s - z_u| over {n} roads "
                 f"(paper: all within +-{bound_mm:.0f} mm)")
    lines.append(f"{'controller':<12}{'largest':>10}{'mean of road peaks':>20}"
                 f"{f'roads over {bound_mm:.0f} mm':>20}")
    for c in run:
        s = peak_summary(soft[c]["peak_susp_defl"])
        lines.append(f"{c:<12}{1e3 * s['max_m']:>7.1f} mm"
                     f"{1e3 * s['mean_of_road_peaks_m']:>17.1f} mm"
                     f"{s['n_roads_over_bound']:>14d} of {s['n_roads']}")
    lines += _rut_block(result)
    lines.append(f"\nRIDE COMFORT per ISO 2631-1 (docs/model.md section 9): body acceleration "
                 f"weighted by Wk, mean over {n} roads")
    lines.append(f"{'terrain':<8}{'controller':<12}{'Wk RMS':>10}{'VDV':>13}{'vs passive':>12}"
                 "  comfort band (ISO 2631-1, of the mean Wk RMS)")
    lines.append(f"{'':<20}{'[m/s^2]':>10}{'[m/s^1.75]':>13}")
    for terr, c, cs in comfort_summary(result):
        rel = "" if c == "passive" else f"{100 * cs['relative_to_passive']:.1f}%"
        lines.append(f"{terr:<8}{c:<12}{cs['wk_rms_body_acc']:>10.3f}{cs['vdv_body_acc']:>13.3f}"
                     f"{rel:>12}  {cs['comfort_band']}")
    lines.append("The bands are the standard's likely reactions in public transport to the total "
                 "weighted vibration at a seat; a quarter car's vertical body acceleration is an "
                 "indication only (no seat, no other axes). VDV is a dose: it grows with the "
                 "record length (as T^(1/4) for steady vibration).")
    lines.append("The paper's vehicle, soil and VIC parameters (its Tables 1, 3, 4) are missing: "
                 "ours are the documented defaults, untuned, so the numbers are not expected to "
                 "match.")
    return "\n".join(lines)


def compare_json(result: dict) -> dict:
    """JSON-ready summary (SI units)."""
    out = {"config": result["config"], "metrics": {}, "relative_to_passive": {},
           "peak_susp_defl": {}}
    for terr, by_c in result["metrics"].items():
        out["metrics"][terr] = {c: {k: np.asarray(v).tolist() for k, v in d.items()}
                                for c, d in by_c.items()}
        out["relative_to_passive"][terr] = {
            c: {k: float(np.mean(d[k] / by_c["passive"][k])) for k in d
                if np.all(by_c["passive"][k] > 0)}
            for c, d in by_c.items() if c != "passive"}
        out["peak_susp_defl"][terr] = {
            c: ({k.removeprefix("peak_susp_defl_"): peak_summary(d[k]) for k in d
                 if k.startswith("peak_susp_defl_")} if is_half(result)
                else peak_summary(d["peak_susp_defl"])) for c, d in by_c.items()}
    out["comfort"] = {"note": "ISO 2631-1 (docs/model.md section 9): means over roads of the "
                      "Wk-weighted RMS (m/s^2) and VDV (m/s^1.75); comfort_band is the "
                      "standard's reaction to the mean Wk RMS (indicative for a quarter car)",
                      "bands_m_s2": [[lo, None if np.isinf(hi) else hi, label]
                                     for lo, hi, label in COMFORT_BANDS]}
    for terr, c, summary in comfort_summary(result):
        out["comfort"].setdefault(terr, {})[c] = summary
    out["paper"] = {"relative_to_passive_soft": PAPER_RELATIVE_TO_PASSIVE,
                    "mean_power_W": PAPER_MEAN_POWER_W,
                    "peak_susp_defl_bound_m": PAPER_PEAK_SUSP_DEFL_BOUND_M}
    return out
