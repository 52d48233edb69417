"""`jaxsus montecarlo`: road classes x speeds x terrains x controllers on N roads each."""

from __future__ import annotations

import json
import os
import sys
import time

from .._batches import DEFAULT_BATCH_SIZE
from .._io import check_writable_dir, ensure_parent
from .._metrics import RANGE_METRICS
from ..controllers import CONTROLLERS
from ..montecarlo import (
    DEFAULT_CLASSES,
    DEFAULT_CONTROLLERS,
    DEFAULT_SEGMENT,
    DEFAULT_SPEEDS,
    DEFAULT_TERRAINS,
    MC_TERRAINS,
    RUT,
)
from ._args import (
    actuator_from_args,
    add_controller_options,
    add_dt,
    add_rut_options,
    add_soil,
    add_vehicle,
    describe_devices,
    metric_unit,
    positive_float,
    positive_int,
    refuse_rut_options,
    rut_soil_from_args,
    vehicle_from_args,
)

DEFAULT_OUT_DIR = "jaxsus_out"
DEFAULT_N_ROADS = 64
DEFAULT_DURATION = 10.0  # s


def _cell(row, k) -> str:
    if k not in row["mean"]:  # a rut soil's metric on another terrain's row
        return "-"
    m, (lo, hi) = row["mean"][k], row["ci95"][k]
    return f"{m:.4g}" if lo is None else f"{m:.4g} +-{(hi - lo) / 2:.2g}"


def _rel(row, k) -> str:
    r = row["relative_to_passive"].get(k)
    return "-" if r is None else f"{r:.4f}"


def shown_metrics(rows, relative: bool = False) -> list[str]:
    """The table's metric columns: every metric, but the model's range metrics only where
    some row has them non-zero (and never as ratios to passive: a fraction's ratio says
    nothing). The rut soil's rows have more metrics than the others: the union, in order."""
    def nonzero(k):
        return any(r["mean"].get(k) not in (0.0, None) for r in rows)

    def base(k):  # the half car's NAME_front, NAME_rear
        return k.removesuffix("_front").removesuffix("_rear")
    names = list(dict.fromkeys(k for r in rows for k in r["mean"]))
    return [k for k in names if base(k) not in RANGE_METRICS or (not relative and nonzero(k))]


def _table(rows, cell, units: bool) -> list[str]:
    """Right-aligned columns as wide as their widest entry, two spaces apart; `units`: a
    row of the metrics' units under the names (not for the dimensionless ratios)."""
    names = shown_metrics(rows, relative=not units)
    head = [["class", "v", "terrain", "controller", "roads", *names],
            ["", "[m/s]", "", "", "", *((f"[{metric_unit(k)}]" if units else "")
                                       for k in names)]]
    body = [[r["class"], f"{r['speed']:g}", r["terrain"], r["controller"], str(r["n_roads"]),
             *(cell(r, k) for k in names)] for r in rows]
    widths = [max(len(line[i]) for line in head + body) for i in range(len(head[0]))]
    return ["  ".join(c.rjust(w) for c, w in zip(line, widths)) for line in head + body]


def format_table(res) -> str:
    """Two tables, a row per combination: the means (+- half the 95 % interval) of every
    metric, then the relative-to-passive values."""
    cfg = res.config
    rut = []
    if "rut" in cfg:
        r = cfg["rut"]
        grids = ", ".join(f"{g['speed_m_s']:g} m/s: {g['n_sub']} sub-steps, cells "
                          f"{1e3 * g['cell_size_m']:g} mm"
                          + (", enveloping" if g.get("enveloping") else "") for g in r["grids"])
        rut = [f"rut soil: {r['soil']} with memory, k_0 {r['unloading_stiffness_pa_per_m']:g} "
               f"Pa/m, A_u {r['unloading_slope_pa_per_m2']:g} Pa/m^2 ({grids})"]
    return "\n".join(
        ([cfg["vehicle"]] if cfg.get("vehicle", "quarter") != "quarter" else []) + rut
        + [f"Monte Carlo: {cfg['n_roads']} roads x {cfg['duration_s']:g} s (dt {cfg['dt_s']:g} s, "
         f"seed {cfg['seed']}, soil {cfg['soil']}); the same roads for every class, speed, "
         "terrain and controller", "", "mean +- half the 95 % interval of the mean"]
        + _table(res.rows, _cell, True)
        + ["", "relative to passive (mean of per-road ratios; - where passive is 0)"]
        + _table(res.rows, _rel, False))


def run(args) -> int:
    import jaxsus as js
    from ..montecarlo import montecarlo, plot_montecarlo

    if args.checkpoint is not None and not args.checkpoint.endswith(".npz"):
        raise js.JaxsusError(f"--checkpoint must be a .npz file, got {args.checkpoint}")
    vic = js.VIC.from_json(args.vic_params) if args.vic_params else None
    if vic is not None and "vic" not in args.controllers:
        raise js.JaxsusError("--vic-params only applies when --controllers includes vic")
    rut_on = RUT in args.terrain
    refuse_rut_options(args, rut_on)
    soil = js.load_soil(args.soil) if "soft" in args.terrain or rut_on else None
    if args.out is not None:
        check_writable_dir(args.out)  # now, not after the simulations
    t0 = time.perf_counter()
    res = montecarlo(args.classes, args.speeds, args.terrain, args.controllers,
                     n_roads=args.n_roads, duration=args.duration, seed=args.seed, dt=args.dt,
                     vic=vic, soil=soil, actuator=actuator_from_args(args),
                     rut=rut_soil_from_args(args) if rut_on else None,
                     n_sub=args.n_sub if rut_on else None,
                     enveloping=bool(args.enveloping) if rut_on else False,
                     vehicle=vehicle_from_args(args),
                     lqr_weights=args.lqr_weights, skyhook_c=args.skyhook_c,
                     contact=args.contact, substeps=args.substeps, batch_size=args.batch_size,
                     segment=args.segment, checkpoint=args.checkpoint,
                     progress=not args.no_progress and not args.json)
    elapsed = time.perf_counter() - t0
    obj = res.to_json()
    # With --json stdout holds only the object; what was written is said on stderr.
    note = sys.stderr if args.json else sys.stdout
    if args.json:
        print(json.dumps(obj))
    else:
        print(format_table(res))
        print(f"\n{len(res.rows)} rows in {elapsed:.1f} s on {describe_devices()}")
    if args.out is not None:
        jpath = ensure_parent(os.path.join(args.out, "montecarlo.json"))
        with open(jpath, "w") as fh:
            json.dump(obj, fh, indent=1)
        print(f"wrote {jpath}", file=note)
        if not args.no_plot:
            for p in plot_montecarlo(res, args.out):
                print(f"wrote {p}", file=note)
    return 0


def _classes(s: str) -> str:
    import argparse

    from .._road import ISO_CLASSES

    c = s.upper()
    if c not in ISO_CLASSES:
        raise argparse.ArgumentTypeError(f"--classes: each must be one of A-H, got {s!r}")
    return c


def register(sub) -> None:
    m = sub.add_parser("montecarlo", help="every road class x speed x terrain x controller "
                       "on N roads: means, 95 %% intervals, relative to passive, figures")
    m.add_argument("--classes", nargs="+", type=_classes, default=list(DEFAULT_CLASSES),
                   metavar="C", help="ISO 8608 classes A-H (default "
                   f"{' '.join(DEFAULT_CLASSES)})")
    m.add_argument("--speeds", nargs="+", type=positive_float("--speeds"),
                   default=list(DEFAULT_SPEEDS), metavar="V",
                   help=f"m/s (default {' '.join(f'{v:g}' for v in DEFAULT_SPEEDS)})")
    m.add_argument("--terrain", nargs="+", choices=list(MC_TERRAINS),
                   default=list(DEFAULT_TERRAINS),
                   help="rigid, soft (the memoryless soil) and/or rut (the soil with memory, "
                        "docs/rut-soil.md: one terrain per speed, its cells speed dt / n_sub "
                        "long; about 100x slower than soft) "
                        f"(default {' '.join(DEFAULT_TERRAINS)})")
    m.add_argument("--controllers", nargs="+", choices=[c for c in CONTROLLERS if c != "mlp"],
                   default=list(DEFAULT_CONTROLLERS),
                   help=f"default {' '.join(DEFAULT_CONTROLLERS)}; passive is always run, "
                        "as the reference of the relative metrics")
    add_soil(m)
    add_rut_options(m)
    add_controller_options(m)
    add_vehicle(m, speed=False)  # the half car runs at each of --speeds
    m.add_argument("--n-roads", type=positive_int("--n-roads"), default=DEFAULT_N_ROADS,
                   help=f"road realisations per combination (default {DEFAULT_N_ROADS})")
    m.add_argument("--duration", type=positive_float("--duration"), default=DEFAULT_DURATION,
                   help=f"s per road (default {DEFAULT_DURATION:g})")
    add_dt(m)
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--json", action="store_true",
                   help='print one JSON object {"rows": [...], "config": {...}}')
    m.add_argument("--out", metavar="DIR", help="write montecarlo.json and the figures "
                   "montecarlo_<terrain>.png to DIR (created if missing)")
    m.add_argument("--no-plot", action="store_true", help="with --out: no figures")
    m.add_argument("--checkpoint", help="resumable run: save progress to this .npz after every "
                   "batch; rerunning the same command continues from it")
    m.add_argument("--batch-size", type=positive_int("--batch-size"), default=DEFAULT_BATCH_SIZE,
                   help=f"roads per compiled call (default {DEFAULT_BATCH_SIZE})")
    m.add_argument("--segment", type=positive_int("--segment"), default=DEFAULT_SEGMENT,
                   help="periods per road segment: memory ~ batch x segment (default "
                        f"{DEFAULT_SEGMENT})")
    m.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    m.set_defaults(func=run)
