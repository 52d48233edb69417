"""`jaxsus sweep`: one parameter over many values on many roads, with d(metric)/d(param)."""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

from .._io import check_writable_dir, ensure_parent
from .._road import DEFAULT_ROAD_CLASS, DEFAULT_SPEED
from .._validate import JaxsusError
from ._args import (
    add_model_options,
    add_vehicle,
    describe_devices,
    model_from_args,
    number,
    positive_float,
    positive_int,
)

DEFAULT_OUT_DIR = "jaxsus_out"
DEFAULT_N_ROADS = 16
DEFAULT_DURATION = 10.0  # s
DEFAULT_N_VALUES = 9
# Generated-road options: defaults applied only when --road is not given.
_ROAD_GEN = {"road_class": DEFAULT_ROAD_CLASS, "speed": DEFAULT_SPEED,
             "n_roads": DEFAULT_N_ROADS, "duration": DEFAULT_DURATION, "seed": 0}
_FLAG = {"road_class": "--class", "speed": "--speed", "n_roads": "--n-roads",
         "duration": "--duration", "seed": "--seed"}


def _values(args) -> np.ndarray:
    if args.values is not None:
        return np.asarray(args.values, dtype=np.float64)
    lo, hi = args.range
    if not hi > lo:
        raise JaxsusError(f"--range needs LO < HI, got {lo:g} {hi:g}")
    return np.linspace(lo, hi, args.n)


def _roads(args, dt: float, extra: int = 0):
    """The roads (`extra` more samples each: the half car's front wheel runs N_L ahead) and
    where they came from."""
    import jaxsus as js

    # the half car's --speed is its own too (a road file is sampled at dx = speed dt)
    # and the rut soil's (its cells are speed dt / n_sub long)
    given = [_FLAG[k] for k in _ROAD_GEN if getattr(args, k) is not None
             and not (k == "speed" and (args.vehicle != "quarter" or args.terrain == "rut"))]
    if args.road is not None:
        if given:
            raise JaxsusError(f"--road takes its roads from the file: drop {', '.join(given)}")
        return js.load_roads(args.road), f"roads from {args.road}"
    o = {k: _ROAD_GEN[k] if getattr(args, k) is None else getattr(args, k) for k in _ROAD_GEN}
    road = js.iso_road(o["road_class"], o["speed"])
    roads = js.generate_roads(o["seed"], road, o["n_roads"],
                              js.n_steps_for(o["duration"], dt) + extra, dt)
    return roads, (f"ISO {o['road_class'].upper()} at {o['speed']:g} m/s, seed {o['seed']}")


def _table(res) -> str:
    from ..sweep import plot_metrics_for

    PLOT_METRICS = plot_metrics_for(res)
    head = f"{res.param + ' [' + res.unit + ']':>22}"
    cols = []
    for name, _ in PLOT_METRICS:
        short = name.replace("rms_", "")
        cols += [f"{short + ' %':>14}", f"{'d/dp ' + short + ' %':>20}"]
    # the model's range (docs/model.md section 14): its fractions only where non-zero
    shown = [k for k in ("liftoff_fraction", "end_stop_fraction")
             if np.any(np.nan_to_num(res.metrics[k]) != 0)]
    grad = np.any(np.isfinite(res.gradient[PLOT_METRICS[0][0]]))
    cols += [f"{k + ' %':>20}" for k in shown]
    lines = [head + "".join(cols)]
    for i, v in enumerate(res.values):
        row = f"{v:>22.6g}"
        for name, _ in PLOT_METRICS:
            row += f"{100 * res.relative(name)[i].mean():>14.2f}"
            row += (f"{100 * res.relative_gradient(name)[i].mean():>20.4g}" if grad
                    else f"{'-':>20}")
        for k in shown:  # absolute: a share of the periods, not a ratio to passive
            row += f"{100 * np.mean(res.metrics[k][i]):>20.2f}"
        lines.append(row)
    return "\n".join(lines)


def run(args) -> int:
    from ..sweep import check_param, plot_sweep, sweep

    model = model_from_args(args)
    check_param(model, args.param, fixed=args.fixed_impedance)  # before generating roads
    values = _values(args)
    extra = model.vehicle.delay_steps
    if args.param == "vehicle.L":  # the longest wheelbase's delay
        extra = max([extra] + [int(round(v / (model.vehicle.speed * float(model.dt))))
                               for v in values])
    roads, where = _roads(args, float(model.dt), extra)
    check_writable_dir(args.out)  # now, not after the sweep
    stem = "sweep_" + args.param.replace(".", "_")
    t0 = time.perf_counter()
    res = sweep(model, roads, args.param, values, fixed=args.fixed_impedance,
                batch_size=args.batch_size, progress=not args.no_progress and not args.json)
    elapsed = time.perf_counter() - t0
    obj = res.to_json()
    obj["info"].update(roads=where, wall_s=elapsed, devices=describe_devices())
    jpath = ensure_parent(os.path.join(args.out, stem + ".json"))
    with open(jpath, "w") as fh:
        json.dump(obj, fh)
    ppath = plot_sweep(res, os.path.join(args.out, stem + ".png"))
    # With --json stdout holds only the object; the paths go to stderr.
    log = sys.stderr if args.json else sys.stdout
    if args.json:
        print(json.dumps(obj))
    else:
        mode = " (fixed impedance)" if args.fixed_impedance else ""
        terrain = f"soft ({model.terrain.name})" if args.terrain == "soft" else "rigid"
        if args.terrain == "rut":
            t = model.terrain
            terrain = (f"rut ({t.name} with memory, k_0 {float(t.rut.k_0):g} Pa/m, A_u "
                       f"{float(t.rut.A_u):g} Pa/m^2, {t.speed:g} m/s, {t.n_sub} sub-steps"
                       f"{', enveloping' if t.enveloping else ''})")
        n_roads, n_steps = np.shape(roads)
        n_steps = res.info["n_steps"]  # periods (the half car's front runs N_L ahead)
        print(f"{args.controller}{mode} on {terrain} ground, {where}: {values.size} value(s) "
              f"x {n_roads} road(s) x {n_steps * float(model.dt):g} s, {elapsed:.1f} s wall on "
              f"{describe_devices()}")
        if "vehicle" in res.info:
            print(res.info["vehicle"])
        if "derivative" in res.info:
            print(f"derivative: {res.info['derivative']}")
        print("mean over roads, % of passive; d/dp in % per " + res.unit)
        print(_table(res))
    print(f"wrote {jpath}", file=log)
    print(f"wrote {ppath}", file=log)
    return 0


def register(sub) -> None:
    from ..sweep import DEFAULT_SWEEP_BATCH, SWEEP_PARAMS

    s = sub.add_parser("sweep", help="sweep one parameter over values and roads, with "
                       "gradients (Figs 7-9)")
    s.add_argument("--road", help="road file .npy/.csv (n_roads, n_steps), m, one sample per "
                   "period; otherwise ISO roads are generated (--class ... --seed)")
    s.add_argument("--class", dest="road_class", metavar="C",
                   help=f"ISO 8608 class A-H (default {DEFAULT_ROAD_CLASS})")
    s.add_argument("--speed", type=positive_float("--speed"),
                   help=f"m/s (default {DEFAULT_SPEED:g})")
    s.add_argument("--n-roads", type=positive_int("--n-roads"),
                   help=f"(default {DEFAULT_N_ROADS})")
    s.add_argument("--duration", type=positive_float("--duration"),
                   help=f"s per road (default {DEFAULT_DURATION:g})")
    s.add_argument("--seed", type=int, help="(default 0)")
    add_model_options(s, controller_default="vic", rut=True)
    add_vehicle(s, speed=False)  # the half car's speed: --speed (the generated roads')
    s.add_argument("--fixed-impedance", action="store_true",
                   help="VIC adaptation gains alpha, beta, gamma, lambda, epsilon = 0 "
                        "(constant K_d, M_d, C_d: the paper's Figs 7-9)")
    s.add_argument("--param", required=True, metavar="NAME",
                   help="parameter to sweep: " + ", ".join(SWEEP_PARAMS) + " (vehicle.m_s "
                        "the quarter car's; vehicle.M, I_y, l_f, l_r, L the half car's)")
    g = s.add_mutually_exclusive_group(required=True)
    g.add_argument("--values", type=number("--values", lo=-np.inf), nargs="+", metavar="V",
                   help="values, SI units")
    g.add_argument("--range", type=number("--range", lo=-np.inf), nargs=2,
                   metavar=("LO", "HI"), help="--n evenly spaced values from LO to HI, SI")
    s.add_argument("--n", type=number("--n", cast=int, lo=2, strict=False),
                   default=DEFAULT_N_VALUES,
                   help=f"number of values with --range (default {DEFAULT_N_VALUES})")
    s.add_argument("--json", action="store_true", help="print one JSON object: param, values, "
                   "metrics, gradient, passive")
    s.add_argument("--out", default=DEFAULT_OUT_DIR, metavar="DIR",
                   help=f"folder for sweep_NAME.json and sweep_NAME.png (default "
                        f"{DEFAULT_OUT_DIR}; created if missing)")
    s.add_argument("--batch-size", type=positive_int("--batch-size"),
                   default=DEFAULT_SWEEP_BATCH,
                   help=f"(value, road) runs per compiled call (default {DEFAULT_SWEEP_BATCH})")
    s.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    s.set_defaults(func=run)
