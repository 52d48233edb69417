"""`jaxsus soils`: the built-in soil library under the default quarter car."""

from __future__ import annotations

import json


def run(args) -> int:
    import jaxsus as js

    vehicle = js.Vehicle()
    rows = []
    for name in js.soil_names():
        s = js.get_soil(name)
        z = float(js.static_sinkage(vehicle, s))
        k = float(js.static_soil_stiffness(vehicle, s))
        rows.append((name, s, z, k))
    if args.json:
        print(json.dumps({name: {**s.to_dict(), "static_sinkage_m": z,
                                 "static_soil_stiffness_N_m": k} for name, s, z, k in rows}))
        return 0
    t = vehicle.tire
    print("Built-in soils (Wong, Theory of Ground Vehicles, Table 2.3); static sinkage and soil "
          f"stiffness under the default quarter car (W_s = {float(vehicle.static_load):.0f} N, "
          f"b {float(t.width):.2f} m, D {float(t.diameter):.2f} m)")
    print(f"{'name':<28}{'n':>6}{'k_c':>10}{'k_phi':>10}{'z0_static':>11}{'k_soil':>10}"
          "  description")
    print(f"{'':<28}{'':>6}{'kN/m^n+1':>10}{'kN/m^n+2':>10}{'mm':>11}{'kN/m':>10}")
    for name, s, z, k in rows:
        print(f"{name:<28}{float(s.n):>6.2f}{float(s.k_c) / 1e3:>10.2f}"
              f"{float(s.k_phi) / 1e3:>10.1f}{z * 1e3:>11.2f}{k / 1e3:>10.1f}"
              f"  {js.soil_description(name)}")
    return 0


def register(sub) -> None:
    so = sub.add_parser("soils", help="list the built-in soils")
    so.add_argument("--json", action="store_true")
    so.set_defaults(func=run)
