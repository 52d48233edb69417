"""`jaxsus frf`: frequency response road -> body acceleration, rigid, soft (paper Fig. 10) and
the rut soil (the soil with memory: the linearisation with its frequency-dependent impedance).

The library's `jaxsus.frf` computes, draws and tabulates (with the paper's numbers as the
reference); this module parses the options and writes the files.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

from .._io import check_writable_dir, ensure_parent
from ..controllers import CONTROLLERS, DEFAULT_C_SKY, PAPER_WEIGHTS
from ..frf import (DEFAULT_DURATION, DEFAULT_N_ROADS, frf_json, frf_table, half_car_table,
                   plot_frf, plot_half_car_frf)
from ..paper.numbers import PAPER_FREQUENCY
from ._args import (add_dt, add_rut_options, add_soil, add_vehicle, describe_devices,
                    model_from_args, nonnegative_float, positive_float, positive_int)

DEFAULT_OUT_DIR = "jaxsus_out"
TERRAIN_CHOICES = ("rigid", "soft", "rut", "both")
def _models(args) -> dict:
    terrains = ("rigid", "soft") if args.terrain == "both" else (args.terrain,)
    # The options `frf` does not offer keep the other commands' defaults: the exact
    # contact (the linearisation's own), one RK4 step per period.
    base = {**vars(args), "contact": "exact", "substeps": 1}
    models = {t: model_from_args(argparse.Namespace(**{**base, "terrain": t})) for t in terrains}
    if "rut" in models:
        from ..frf import check_rut_frf

        check_rut_frf(models["rut"])
    return models


def run(args) -> int:
    from ..frf import run_frf

    t0 = time.perf_counter()
    models = _models(args)
    check_writable_dir(args.out_dir)  # now, not after the simulated estimate
    if args.terrain == "rut" and not args.no_sim:
        # The random-road H1 estimate would run the rut step (~130 x the memoryless one)
        # for minutes: the rut soil's simulated check is the sine dwell (docs/rut-soil.md).
        print("note: no simulated estimate on --terrain rut (linearisation with memory "
              "only; its check is jaxsus.frf.sine_dwell)", file=sys.stderr)
        args.no_sim = True
    result = run_frf(models, simulate_estimate=not args.no_sim, seed=args.seed,
                     n_roads=args.n_roads, duration=args.duration,
                     progress=not (args.json or args.no_progress))
    jpath = ensure_parent(os.path.join(args.out_dir, "frf.json"))
    obj = frf_json(result)
    with open(jpath, "w") as fh:
        json.dump(obj, fh)
    half = next(iter(models.values())).vehicle.n_corners > 1
    if half:
        ppath = plot_half_car_frf(result, os.path.join(args.out_dir, "frf.png"))
    else:
        ppath = plot_frf(result, os.path.join(args.out_dir, "frf.png"),
                         reference=PAPER_FREQUENCY)
    if args.json:
        print(json.dumps(obj))
        print(f"wrote {jpath}\nwrote {ppath}", file=sys.stderr)
        return 0
    sim = "" if args.no_sim else (f"; simulated H1 from {args.n_roads} road(s) x "
                                  f"{args.duration:g} s on {describe_devices()}")
    if half:
        print(f"half-car frequency response (heave a_cg / z, pitch alpha / z, z the front "
              f"wheel's road) of {args.controller}: linearisation about the static "
              f"equilibrium{sim}")
        print(half_car_table(result))
    else:
        about = ("steady rolling on the rut soil (its impedance with memory, "
                 f"{args.speed:g} m/s)" if args.terrain == "rut" else "the static equilibrium")
        print(f"frequency response a_s / z_r of {args.controller}: linearisation about "
              f"{about}{sim}")
        print(frf_table(result, reference=PAPER_FREQUENCY))
    print(f"\nwrote {jpath}\nwrote {ppath}")
    print(f"done in {time.perf_counter() - t0:.1f} s")
    return 0


def register(sub) -> None:
    c = sub.add_parser("frf", help="frequency response road -> body acceleration, "
                       "linearised and simulated (paper Fig. 10)")
    c.add_argument("--terrain", default="both", choices=list(TERRAIN_CHOICES),
                   help="rigid, soft (memoryless), rut (the soil with memory, quarter car; "
                   "--speed and the rut-soil options) or both (rigid and soft; default)")
    add_soil(c)
    add_rut_options(c)
    c.add_argument("--controller", default="passive",
                   choices=[k for k in CONTROLLERS if k != "mlp"])
    c.add_argument("--vic-params", help="VIC parameter JSON (keys M_base ... K_range, SI units)")
    c.add_argument("--lqr-weights", type=float, nargs=3, default=list(PAPER_WEIGHTS),
                   metavar=("Q1", "Q2", "Q3"),
                   help="LQR weights (default the paper's {:g} {:g} {:g})".format(*PAPER_WEIGHTS))
    c.add_argument("--skyhook-c", type=nonnegative_float("--skyhook-c"), default=DEFAULT_C_SKY,
                   help=f"skyhook damping, N s/m (default {DEFAULT_C_SKY:g})")
    add_dt(c)
    add_vehicle(c)
    c.add_argument("--n-roads", type=positive_int("--n-roads"), default=DEFAULT_N_ROADS,
                   help=f"roads of the simulated estimate (default {DEFAULT_N_ROADS})")
    c.add_argument("--duration", type=positive_float("--duration"), default=DEFAULT_DURATION,
                   help=f"s per road (default {DEFAULT_DURATION:g})")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--no-sim", action="store_true", help="linearisation only")
    c.add_argument("--json", action="store_true", help="print one JSON object keyed by terrain")
    c.add_argument("--out", "--out-dir", dest="out_dir", default=DEFAULT_OUT_DIR,
                   help=f"folder for frf.json and frf.png (default {DEFAULT_OUT_DIR}; created "
                        "if missing)")
    c.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    c.set_defaults(func=run)
