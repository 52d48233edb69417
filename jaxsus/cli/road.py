"""`jaxsus road`: ISO 8608 random roads to a file."""

from __future__ import annotations

import numpy as np

from .._io import check_suffix
from .._road import DEFAULT_F_MIN, DEFAULT_ROAD_CLASS, DEFAULT_SPEED, GAINS, ROAD_FILE_SUFFIXES
from ._args import add_dt, positive_float, positive_int


def run(args) -> int:
    import jaxsus as js

    check_suffix(args.out, ROAD_FILE_SUFFIXES, "--out")  # before the work, naming the flag
    road = js.iso_road(args.road_class, args.speed, args.f_min, args.gain)
    n_steps = js.n_steps_for(args.duration, args.dt)
    extra = ""
    if args.wheelbase is not None:  # the half car's front wheel runs N_L samples ahead
        n_l = js.HalfCar(L=args.wheelbase, speed=args.speed, dt=args.dt).delay_steps
        n_steps += n_l
        extra = f" (the duration's periods + N_L = {n_l} for the half car's front wheel)"
    roads = js.generate_roads(args.seed, road, args.n_roads, n_steps, args.dt)
    js.save_roads(args.out, roads)
    print(f"wrote {args.out}: {args.n_roads} ISO 8608 class {args.road_class.upper()} road(s), "
          f"{n_steps} samples each{extra} (dt {args.dt:g} s, {args.speed:g} m/s, seed "
          f"{args.seed}), elevation in m; RMS "
          f"{np.sqrt(np.mean(np.asarray(roads) ** 2)) * 1e3:.1f} mm")
    return 0


def register(sub) -> None:
    r = sub.add_parser("road", help="generate ISO 8608 random roads")
    r.add_argument("--class", dest="road_class", default=DEFAULT_ROAD_CLASS,
                   help=f"ISO class A-H (default {DEFAULT_ROAD_CLASS})")
    r.add_argument("--speed", type=positive_float("--speed"), default=DEFAULT_SPEED,
                   help=f"m/s (default {DEFAULT_SPEED:g})")
    r.add_argument("--duration", type=positive_float("--duration"), default=10.0,
                   help="s (default 10)")
    add_dt(r)
    r.add_argument("--n-roads", type=positive_int("--n-roads"), default=4)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--f-min", type=positive_float("--f-min"), default=DEFAULT_F_MIN,
                   help=f"Hz (default {DEFAULT_F_MIN:g})")
    r.add_argument("--gain", choices=list(GAINS), default=GAINS[0],
                   help="iso: ISO 8608 PSD (default); paper: the paper's literal gain (2x PSD)")
    r.add_argument("--wheelbase", type=positive_float("--wheelbase"), nargs="?", const=3.378,
                   default=None, metavar="L",
                   help="add the N_L = round(L / (speed dt)) samples a half car of wheelbase L "
                        "m (default 3.378) needs: its front wheel runs N_L samples ahead of the "
                        "rear, so the road then runs --duration s of periods")
    r.add_argument("--out", required=True, help="output .npy or .csv")
    r.set_defaults(func=run)
