"""`jaxsus compare`: passive, LQR and VIC on the default scenario, rigid and soft (the main job)."""

from __future__ import annotations

import json
import os
import time

from .._io import check_writable_dir, ensure_parent
from .._road import DEFAULT_SPEED
from ..paper.compare import DEFAULT_DURATION, DEFAULT_N_ROADS
from ._args import (
    actuator_from_args,
    add_actuator_options,
    add_dt,
    add_end_stops,
    add_rut_options,
    add_soil,
    add_vehicle,
    positive_float,
    positive_int,
    refuse_rut_options,
    rut_terrain_from_args,
    vehicle_from_args,
)

DEFAULT_OUT_DIR = "jaxsus_out"


def run(args) -> int:
    import jaxsus as js
    from ..paper import compare_json, compare_table, plot_compare, run_compare

    rut_on = args.terrain == "rut"
    refuse_rut_options(args, rut_on)
    soil = js.load_soil(args.soil)
    # the comparison's speed (the library's default) is the rut soil's
    rut = rut_terrain_from_args(args, DEFAULT_SPEED) if rut_on else None
    vehicle = vehicle_from_args(args)  # a bad --vehicle fails before the folder is made
    check_writable_dir(args.out_dir, "--out-dir")  # now, not after the simulations
    t0 = time.perf_counter()
    res = run_compare(n_roads=args.n_roads, duration=args.duration, dt=args.dt, seed=args.seed,
                      soil=soil, actuator=actuator_from_args(args),
                      vehicle=vehicle, rut=rut, progress=True)
    print(compare_table(res))
    jpath = ensure_parent(os.path.join(args.out_dir, "compare.json"))
    with open(jpath, "w") as fh:
        json.dump(compare_json(res), fh, indent=1)
    print(f"\nwrote {jpath}")
    if not args.no_plot:
        print(f"wrote {plot_compare(res, os.path.join(args.out_dir, 'compare.png'))}")
    print(f"done in {time.perf_counter() - t0:.1f} s")
    return 0


def register(sub) -> None:
    c = sub.add_parser("compare", help="passive vs LQR vs VIC on ISO C, rigid and soft "
                       "(the main job)")
    c.add_argument("--n-roads", type=positive_int("--n-roads"), default=DEFAULT_N_ROADS)
    c.add_argument("--duration", type=positive_float("--duration"), default=DEFAULT_DURATION,
                   help=f"s (default {DEFAULT_DURATION:g})")
    add_dt(c)
    c.add_argument("--seed", type=int, default=0)
    add_soil(c)
    c.add_argument("--terrain", default="soft", choices=["soft", "rut"],
                   help="soft (default): rigid and the memoryless soil; rut: also the soil "
                        "with memory (docs/rut-soil.md), beside them on the same roads. Joined, "
                        "not replacing soft: the memoryless soil is the paper's model and the "
                        "reference that shows what the memory changes, and costs about 1 %% of "
                        "the rut runs")
    add_rut_options(c)
    add_actuator_options(c)
    add_end_stops(c)
    add_vehicle(c, speed=False)  # the comparison's speed: the library's default
    c.add_argument("--out-dir", default=DEFAULT_OUT_DIR,
                   help=f"folder for compare.json and compare.png (default {DEFAULT_OUT_DIR}; "
                        "created if missing)")
    c.add_argument("--no-plot", action="store_true")
    c.set_defaults(func=run)
