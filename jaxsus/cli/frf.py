"""`jaxsus frf`: frequency response road -> body acceleration, rigid, soft (paper Fig. 10) and
the rut soil (the soil with memory: the quarter car's linearisation with its
frequency-dependent impedance; the half car's simulated sine dwell, with the memoryless half
car's linearisation for reference).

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
from ..frf import (DEFAULT_DURATION, DEFAULT_DWELL_AMPLITUDE, DEFAULT_N_ROADS,
                   DEFAULT_RUT_DWELL_BAND, DEFAULT_RUT_DWELL_N, DEFAULT_RUT_DWELL_S,
                   DEFAULT_RUT_DWELL_SETTLE_S, frf_json, frf_table, half_car_table, plot_frf,
                   plot_half_car_frf)
from ..paper.numbers import PAPER_FREQUENCY
from ._args import (add_dt, add_rut_options, add_soil, add_vehicle, describe_devices,
                    model_from_args, nonnegative_float, positive_float, positive_int)

DEFAULT_OUT_DIR = "jaxsus_out"
TERRAIN_CHOICES = ("rigid", "soft", "rut", "both")
DWELL_FLAGS = ("dwell_band", "dwell_n", "dwell_duration", "dwell_settle", "amplitude")


def _models(args) -> dict:
    terrains = ("rigid", "soft") if args.terrain == "both" else (args.terrain,)
    # The options `frf` does not offer keep the other commands' defaults: the exact
    # contact (the linearisation's own), one RK4 step per period.
    base = {**vars(args), "contact": "exact", "substeps": 1}
    models = {t: model_from_args(argparse.Namespace(**{**base, "terrain": t})) for t in terrains}
    if "rut" in models and models["rut"].vehicle.n_corners == 1:
        from ..frf import check_rut_frf

        check_rut_frf(models["rut"])
    return models


def _dwell_options(args, half_rut: bool) -> dict:
    """The sine dwell's options (`--terrain rut --vehicle half` only): run_frf's keywords."""
    from .._validate import JaxsusError
    from ..frf import dwell_grid

    given = [f for f in DWELL_FLAGS if getattr(args, f, None) is not None]
    if given and not half_rut:
        raise JaxsusError(f"--{given[0].replace('_', '-')} only applies to --terrain rut "
                          "--vehicle half (the sine dwell)")
    band = args.dwell_band or DEFAULT_RUT_DWELL_BAND
    return {"dwell_f_hz": dwell_grid(band[0], band[1], args.dwell_n or DEFAULT_RUT_DWELL_N),
            "dwell_amplitude": args.amplitude or DEFAULT_DWELL_AMPLITUDE,
            "dwell_duration": args.dwell_duration or DEFAULT_RUT_DWELL_S,
            "dwell_settle": (DEFAULT_RUT_DWELL_SETTLE_S if args.dwell_settle is None
                             else args.dwell_settle)}


def run(args) -> int:
    from ..frf import run_frf

    t0 = time.perf_counter()
    models = _models(args)
    half = next(iter(models.values())).vehicle.n_corners > 1
    half_rut = half and args.terrain == "rut"
    dwell = _dwell_options(args, half_rut)
    check_writable_dir(args.out_dir)  # now, not after the simulated estimate
    if args.terrain == "rut" and not args.no_sim:
        # The random-road H1 estimate would run the rut step (~130 x the memoryless one)
        # for minutes: the rut soil's simulated check is the sine dwell (docs/rut-soil.md).
        if half_rut:
            print("note: --terrain rut --vehicle half: a simulated sine dwell (no linearisation "
                  "with memory for the half car; no random-road estimate)", file=sys.stderr)
        else:
            print("note: no simulated estimate on --terrain rut (linearisation with memory "
                  "only; its check is jaxsus.frf.sine_dwell)", file=sys.stderr)
        args.no_sim = True
    result = run_frf(models, simulate_estimate=not args.no_sim, seed=args.seed,
                     n_roads=args.n_roads, duration=args.duration,
                     progress=not (args.json or args.no_progress), **dwell)
    jpath = ensure_parent(os.path.join(args.out_dir, "frf.json"))
    obj = frf_json(result)
    with open(jpath, "w") as fh:
        json.dump(obj, fh)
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
    if half_rut:
        print(f"half-car frequency response (heave a_cg / z, pitch alpha / z, z the front "
              f"wheel's road) of {args.controller} on the rut soil at {args.speed:g} m/s: "
              f"simulated sine dwell on {describe_devices()}, the memoryless half car's "
              "linearisation for reference")
        print(half_car_table(result))
    elif half:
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
                   help="rigid, soft (memoryless), rut (the soil with memory: the quarter "
                   "car's linearisation, the half car's simulated sine dwell; --speed and the "
                   "rut-soil options) or both (rigid and soft; default)")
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
    g = c.add_argument_group("sine dwell (--terrain rut --vehicle half)")
    g.add_argument("--dwell-band", type=positive_float("--dwell-band"), nargs=2,
                   metavar=("F_MIN", "F_MAX"),
                   help="dwell frequencies' band, Hz (default {:g} {:g})".format(
                       *DEFAULT_RUT_DWELL_BAND))
    g.add_argument("--dwell-n", type=positive_int("--dwell-n"), metavar="N",
                   help=f"log-spaced dwell frequencies (default {DEFAULT_RUT_DWELL_N})")
    g.add_argument("--dwell-duration", type=positive_float("--dwell-duration"), metavar="S",
                   help=f"s per frequency (default {DEFAULT_RUT_DWELL_S:g})")
    g.add_argument("--dwell-settle", type=nonnegative_float("--dwell-settle"), metavar="S",
                   help="s left out at the start of each dwell; duration - settle must hold "
                        f"a period of F_MIN (default {DEFAULT_RUT_DWELL_SETTLE_S:g})")
    g.add_argument("--amplitude", type=positive_float("--amplitude"), metavar="A",
                   help=f"the sine road's amplitude, m (default {DEFAULT_DWELL_AMPLITUDE:g})")
    c.add_argument("--json", action="store_true", help="print one JSON object keyed by terrain")
    c.add_argument("--out", "--out-dir", dest="out_dir", default=DEFAULT_OUT_DIR,
                   help=f"folder for frf.json and frf.png (default {DEFAULT_OUT_DIR}; created "
                        "if missing)")
    c.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    c.set_defaults(func=run)
