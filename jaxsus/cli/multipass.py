"""`jaxsus multipass`: identical wheels rolling one after another in their own rut (soil bin).

    jaxsus multipass [--soil NAME|FILE.json] [--passes N] [--load W] [--cell-size M]
                     [--unloading-stiffness K0] [--unloading-slope A_U] [--json] [--out DIR]

The library's `jaxsus.multipass` rolls and tabulates; this module parses the options and
writes the files.
"""

from __future__ import annotations

import json
import os
import sys
import time

from .._io import check_writable_dir, ensure_parent
from .._soil import DEFAULT_SOIL, load_soil
from ..rut_soil import DEFAULT_CELL_SIZE, DEFAULT_UNLOADING_SLOPE, DEFAULT_UNLOADING_STIFFNESS
from ._args import nonnegative_float, positive_float, positive_int

DEFAULT_OUT_DIR = "jaxsus_out"
DEFAULT_PASSES = 5


def run(args) -> int:
    import jaxsus as js
    from ..multipass import (multipass, multipass_json, multipass_table, plot_multipass,
                             write_equivalent_soils)

    t0 = time.perf_counter()
    vehicle = js.Vehicle()
    load = float(vehicle.static_load) if args.load is None else args.load
    rut = js.RutSoil(soil=load_soil(args.soil), k_0=args.unloading_stiffness,
                     A_u=args.unloading_slope, cell_size=args.cell_size)
    check_writable_dir(args.out_dir)  # now, not after the runs
    result = multipass(rut, vehicle.tire, load, args.passes)
    obj = multipass_json(result)
    soils = write_equivalent_soils(result, args.out_dir)
    jpath = ensure_parent(os.path.join(args.out_dir, "multipass.json"))
    with open(jpath, "w") as fh:
        json.dump({**obj, "soil_files": soils}, fh, indent=1)
    ppath = plot_multipass(result, os.path.join(args.out_dir, "multipass.png"))
    wrote = "\n".join(f"wrote {p}" for p in [jpath, ppath, *[s for s in soils if s]])
    if args.json:
        print(json.dumps(obj))
        print(wrote, file=sys.stderr)
        return 0
    b, D = float(vehicle.tire.width), float(vehicle.tire.diameter)
    print(f"multi-pass soil bin on {rut.soil.name}: rigid wheel b = {b:g} m, D = {D:g} m, "
          f"load {load:g} N, cells {rut.cell_size * 1e3:g} mm, k_0 = {float(rut.k_0):g} Pa/m, "
          f"A_u = {float(rut.A_u):g} Pa/m^2; each pass rolls in the steady rut of the last")
    print(multipass_table(result))
    missing = [p.number for p in result.passes if p.k_eff is None]
    if missing:
        print(f"(k_eff -: n_eff outside eq. 18's range (0, 3) at pass "
              f"{', '.join(map(str, missing))}: no equivalent soil file)")
    print(f"\n{wrote}")
    print(f"done in {time.perf_counter() - t0:.1f} s")
    return 0


def register(sub) -> None:
    c = sub.add_parser(
        "multipass", help="rut soil: N identical wheels in their own rut (steady soil bin)",
        description=(
            "Soil with memory (docs/rut-soil.md): a load-controlled rigid wheel rolls over "
            "flat ground cell by cell until steady, each pass in the steady rut of the pass "
            "before. Prints per pass the sinkage, the sinkage below the rut met, the rut "
            "depth, the compaction resistance, the secant soil stiffness over +-10 %% load and "
            "an equivalent memoryless soil (n_eff, k_eff; eq. 18); writes multipass.json, "
            "multipass.png and each pass's equivalent soil (multipass_soil_passN.json, "
            "readable by --soil FILE.json)."))
    c.add_argument("--soil", default=DEFAULT_SOIL,
                   help="built-in soil name (see 'jaxsus soils') or a soil JSON file "
                        f"(default {DEFAULT_SOIL})")
    c.add_argument("--passes", type=positive_int("--passes"), default=DEFAULT_PASSES,
                   help=f"number of passes (default {DEFAULT_PASSES})")
    c.add_argument("--load", type=positive_float("--load"), default=None, metavar="W",
                   help="wheel load, N (default the default quarter car's static load "
                        "(m_s + m_u) g)")
    c.add_argument("--cell-size", type=positive_float("--cell-size"),
                   default=DEFAULT_CELL_SIZE, metavar="M",
                   help=f"ground cell length, m (default {DEFAULT_CELL_SIZE:g})")
    c.add_argument("--unloading-stiffness", type=positive_float("--unloading-stiffness"),
                   default=DEFAULT_UNLOADING_STIFFNESS, metavar="K0",
                   help=f"k_0, Pa/m (default {DEFAULT_UNLOADING_STIFFNESS:g})")
    c.add_argument("--unloading-slope", type=nonnegative_float("--unloading-slope"),
                   default=DEFAULT_UNLOADING_SLOPE, metavar="A_U",
                   help="A_u, Pa/m^2: k_u = k_0 + A_u zeta_max (default "
                        f"{DEFAULT_UNLOADING_SLOPE:g})")
    c.add_argument("--json", action="store_true",
                   help="print only one JSON object on stdout (file paths on stderr)")
    c.add_argument("--out", "--out-dir", dest="out_dir", default=DEFAULT_OUT_DIR,
                   help=f"folder for the outputs (default {DEFAULT_OUT_DIR}; created if "
                        "missing)")
    c.set_defaults(func=run)
