"""`jaxsus simulate`: roads from a file through one model; the per-road metrics."""

from __future__ import annotations

import json
import os
import re
import time
import warnings

import numpy as np

from .._batches import DEFAULT_BATCH_SIZE
from .._io import check_suffix, check_writable_dir, ensure_parent
from .._metrics import (ALL_METRIC_NAMES, CORE_METRICS, METRIC_NAMES, check_metric_names,
                        metric_names)
from .._validate import JaxsusError
from ..vehicles.convoy import flatten_vehicles
from ._args import (add_model_options, add_vehicle, describe_devices, describe_end_stops,
                    end_stops_dict, flatten_corners, metric_unit, model_from_args, positive_float,
                    positive_int)

METRICS_SUFFIXES = (".csv", ".json")


def _col(k: str) -> int:
    """Width of a metric's table column: 17, or wider for a long name."""
    return max(17, len(k) + 2)


def parse_metrics(text: str, available=METRIC_NAMES) -> tuple[str, ...]:
    """`--metrics`: "all", "core" (the six of docs/model.md section 6) or comma-separated
    names of `available` (the vehicle's: `metric_names_for`)."""
    t = text.strip()
    if t == "all":
        return available
    if t == "core":
        return CORE_METRICS
    try:
        return check_metric_names([k.strip() for k in t.split(",") if k.strip()], available)
    except JaxsusError as e:
        raise JaxsusError(f"--metrics must be all, core or comma-separated names "
                          f"({', '.join(available)}); got {text!r}") from e


def write_metrics(path, metrics, actuator=None, vehicle=None) -> None:
    """Per-road metrics to .csv (a header row naming each metric and its unit) or .json
    (with the units and, when given, the actuator: `Actuator.to_dict()`, and the vehicle's
    end stops: None or travel and stiffness). `metrics`: a dict of the metrics computed,
    each an array of one value per road."""
    names = [k for k in ALL_METRIC_NAMES if k in metrics]
    names += [k for k in metrics  # a convoy's NAME_v1, NAME_v2, ...
              if k not in names and re.sub(r"_v\d+$", "", k) in ALL_METRIC_NAMES]
    if any(np.ndim(metrics[k]) == 2 for k in names):  # the half car's corners
        metrics = flatten_corners({k: metrics[k] for k in names})
        names = list(metrics)
    ext = check_suffix(path, METRICS_SUFFIXES)
    ensure_parent(path)
    if ext == ".json":
        extra = {} if actuator is None else {"actuator": actuator.to_dict()}
        if vehicle is not None:
            extra["end_stops"] = end_stops_dict(vehicle)
        with open(path, "w") as fh:
            json.dump({"units": {k: metric_unit(k) for k in names}, **extra,
                       **{k: np.asarray(metrics[k], np.float64).tolist() for k in names}}, fh)
        return
    cols = np.column_stack([np.arange(len(metrics[names[0]]))]
                           + [np.asarray(metrics[k], np.float64) for k in names])
    header = ",".join(["road"] + [f"{k} [{metric_unit(k)}]" for k in names])
    np.savetxt(path, cols, delimiter=",", header=header, comments="",
               fmt=["%d"] + ["%.17g"] * len(names))


def convoy_from_args(args, model):
    """`model` as a convoy of `--vehicles N` on `--terrain rut` (`--gap`), checked against
    the rut windows; `--vehicles 1` (and no --vehicles): `model` itself, the one vehicle."""
    import jaxsus as js

    n, gap = args.vehicles, args.gap
    if n is None:
        if gap is not None:
            raise JaxsusError("--gap only applies to --vehicles N (a convoy)")
        return model
    if args.terrain != "rut":
        raise JaxsusError("--vehicles only applies to --terrain rut (on a memoryless terrain "
                          "the vehicles do not interact)")
    if n == 1:
        return model
    from ..vehicles.convoy import DEFAULT_GAP

    cv = js.Convoy(model.vehicle, n=n, gap=DEFAULT_GAP if gap is None else gap,
                   speed=model.terrain.speed, dt=float(model.dt))
    lo = cv.min_gap(model.terrain)
    if cv.gap < lo * (1.0 - 1e-12):
        raise JaxsusError(f"--gap must be in [{lo:g}, inf) m (the rut windows of two vehicles "
                          f"must not overlap), got {cv.gap:g}")
    return js.Model(vehicle=cv, terrain=model.terrain, controller=model.controller,
                    dt=model.dt, substeps=model.substeps, contact=model.contact,
                    actuator=model.actuator)


def run(args) -> int:
    import jaxsus as js

    if args.out is not None:
        check_suffix(args.out, METRICS_SUFFIXES)  # before the run, not after it
        check_writable_dir(os.path.dirname(os.path.abspath(args.out)))
    half = args.vehicle != "quarter"
    # before loading anything: a typo fails at once
    names = parse_metrics(args.metrics, metric_names(2 if half else 1, args.terrain == "rut"))
    roads = js.load_roads(args.road)
    model = convoy_from_args(args, model_from_args(args))
    convoy = isinstance(model.vehicle, js.Convoy)
    n_roads, n_samples = roads.shape
    n_steps = n_samples - model.vehicle.delay_steps  # the half car's front runs ahead
    if n_steps < 1:
        raise JaxsusError(f"--road must hold more than {model.vehicle.delay_steps} samples per "
                          f"row (the vehicles' delay on the profile), got {n_samples}")
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        metrics = js.simulate_batches(model, roads, metrics=names, batch_size=args.batch_size,
                                      checkpoint=args.checkpoint,
                                      progress=not args.no_progress and not args.json).as_dict()
    elapsed = time.perf_counter() - t0
    vehicle = model.vehicle.vehicle if convoy else model.vehicle
    if convoy:  # NAME_v1, NAME_v2, ... (the lead first), then their corners
        metrics = flatten_vehicles({k: v for k, v in metrics.items() if v is not None})
        names = list(metrics)
    finite = np.all([np.isfinite(v) for v in flatten_corners(metrics).values()], axis=0)
    if not finite.any():  # one error line, not the per-road warning as well
        raise js.JaxsusError("non-finite metrics on every road (the run diverged: check dt, "
                             "gains and ranges)")
    for w in caught:  # e.g. some roads diverged: the results still follow
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    if args.out:
        write_metrics(args.out, metrics, model.actuator, vehicle)
    flat = flatten_corners({k: metrics[k] for k in names})  # NAME_front, NAME_rear
    if args.json:
        extra = {}
        if half:
            veh = vehicle
            extra = {"vehicle": {"kind": "half", "delay_steps": veh.delay_steps,
                                 "wheelbase_m": veh.L, "wheelbase_eff_m": veh.wheelbase_eff,
                                 "speed_m_s": veh.speed}}
        if convoy:
            cv = model.vehicle
            extra["convoy"] = {"vehicles": cv.n, "gap_m": cv.gap,
                               "gap_eff_m": cv.gap_steps * cv.speed * cv.dt,
                               "spacing_steps": cv.spacing_steps,
                               "delay_steps": cv.delay_steps}
        print(json.dumps({**{k: np.asarray(v, dtype=np.float64).tolist()
                             for k, v in flat.items()}, "actuator": model.actuator.to_dict(),
                          "end_stops": end_stops_dict(vehicle), **extra}))
        return 0
    names, metrics = list(flat), flat
    soil = f" ({model.terrain.name})" if args.terrain != "rigid" else ""
    if args.terrain == "rut":
        t = model.terrain
        soil = (f" ({t.name}, k_0 {float(t.rut.k_0):g} Pa/m, A_u {float(t.rut.A_u):g} Pa/m^2, "
                f"{t.speed:g} m/s, {t.n_sub} sub-steps, cells {1e3 * t.cell_size:g} mm"
                f"{', enveloping' if t.enveloping else ''})")
    print(f"{args.controller} on {args.terrain} ground{soil}: {n_roads} road(s) x {n_steps} "
          f"periods of {args.dt:g} s ({n_steps * args.dt:g} s), {elapsed:.2f} s wall on "
          f"{describe_devices()}")
    if half:
        print(vehicle.describe())
    if convoy:
        cv = model.vehicle
        print(f"convoy: {cv.n} vehicles, gap {cv.gap:g} m ({cv.gap_steps} samples, "
              f"{cv.gap_steps * cv.speed * cv.dt:g} m), vehicle k's last wheel "
              f"{cv.spacing_steps} samples behind vehicle k-1's (v1 the lead)")
    print(model.actuator.describe())
    print(describe_end_stops(vehicle))
    print(f"{'road':>5}" + "".join(f"{k:>{_col(k)}}" for k in names))
    print(f"{'':>5}" + "".join(f"{'[' + metric_unit(k) + ']':>{_col(k)}}" for k in names))
    for i in range(n_roads) if args.out is None else ():
        print(f"{i:>5}" + "".join(f"{metrics[k][i]:>{_col(k)}.6g}" for k in names))
    if n_roads > 1 or args.out:
        print(f"{'mean':>5}" + "".join(f"{np.mean(metrics[k]):>{_col(k)}.6g}" for k in names))
    if args.out:
        print(f"wrote {args.out} (one row per road)")
    return 0


def register(sub) -> None:
    s = sub.add_parser("simulate", help="simulate roads from a file; print the metrics")
    s.add_argument("--road", required=True, help="road file .npy/.csv, (n_roads, n_steps) or "
                   "(n_steps,), elevation in m, one sample per period (the half car: the "
                   "ground profile at dx = speed dt, the rear wheel on sample k and the front "
                   "on k + N_L; a row of n samples runs n - N_L periods)")
    add_model_options(s, rut=True)
    add_vehicle(s)
    s.add_argument("--metrics", default="all", help="which metrics: all (default), core (the "
                   "six of docs/model.md section 6, without the actuator and ISO 2631 ones: "
                   "1.2-1.4 x faster on one CPU device) or comma-separated names of "
                   "jaxsus.METRIC_NAMES")
    s.add_argument("--vehicles", type=positive_int("--vehicles"), default=None,
                   help="--terrain rut only: a convoy of N identical vehicles (default 1), "
                   "each rolling in the rut of the one ahead; the metrics come per vehicle, "
                   "NAME_v1 (the lead) ... NAME_vN. A road row must hold (N - 1) (G + N_L) "
                   "samples more than one vehicle's (G = round(gap / (speed dt)))")
    s.add_argument("--gap", type=positive_float("--gap"), default=None,
                   help="with --vehicles: m from one vehicle's last axle to the next one's "
                   "first (default 10; at least the rut windows' length, n_cells + n_sub "
                   "cells)")
    s.add_argument("--json", action="store_true", help="print one JSON object of metric lists")
    s.add_argument("--out", help="also write the per-road metrics to a .csv or .json file "
                   "(the table then shows only the mean)")
    s.add_argument("--batch-size", type=positive_int("--batch-size"), default=DEFAULT_BATCH_SIZE,
                   help=f"roads per compiled call (default {DEFAULT_BATCH_SIZE})")
    s.add_argument("--checkpoint", help="resumable run: save progress to this .npz after every "
                   "batch; rerunning the same command continues from it")
    s.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    s.set_defaults(func=run)
