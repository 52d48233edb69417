"""What every subcommand shares: the parser class, number types that name their flag,
and the model options (vehicle, terrain, controller, actuator) with their defaults from
the library."""

from __future__ import annotations

import argparse

import numpy as np

from .._model import DEFAULT_DT, TERRAINS
from .._soil import DEFAULT_SOIL
from .._validate import JaxsusError
from ..contacts import CONTACT_MODES
from ..controllers import CONTROLLERS, DEFAULT_C_SKY, PAPER_WEIGHTS, make_controller
from ..vehicles.half_car import flatten_corners  # noqa: F401  (the commands import it from here)

EXIT_USAGE = 2


class Parser(argparse.ArgumentParser):
    """argparse that reports a usage error in one line (no usage dump, no traceback)."""

    def error(self, message):
        # "jaxsus: error: ..." for every subcommand too (argparse would say "jaxsus tune:"),
        # as for the errors the subcommands raise (README, "jaxsus: error: ...").
        root = self.prog.split()[0]
        self.exit(EXIT_USAGE, f"{root}: error: {message} (see '{self.prog} --help')\n")


def number(name, cast=float, lo=0.0, strict=True):
    """argparse type: a finite number > lo (strict) or >= lo; errors name the flag."""
    kind = "an integer" if cast is int else "a number"
    bound = f"{'>' if strict else '>='} {lo:g}"

    def conv(s):
        try:
            v = cast(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be {kind}, got {s!r}") from None
        if not np.isfinite(v) or (v <= lo if strict else v < lo):
            raise argparse.ArgumentTypeError(f"{name} must be {bound}, got {s}")
        return v
    return conv


def positive_float(name):
    return number(name)


def nonnegative_float(name):
    return number(name, strict=False)


def positive_int(name):
    return number(name, cast=int, lo=1, strict=False)


def add_dt(p) -> None:
    p.add_argument("--dt", type=positive_float("--dt"), default=DEFAULT_DT,
                   help=f"control period, s (default {DEFAULT_DT:g})")


def add_soil(p) -> None:
    p.add_argument("--soil", default=DEFAULT_SOIL,
                   help="built-in soil name (see 'jaxsus soils') or a soil JSON file "
                        f"(default {DEFAULT_SOIL})")


def add_actuator_options(p) -> None:
    """--actuator-bandwidth --force-limit --power-limit: what `actuator_from_args` reads
    (docs/model.md section 10; each absent by default: the ideal actuator)."""
    g = p.add_argument_group("actuator (docs/model.md section 10; default: ideal)")
    g.add_argument("--actuator-bandwidth", type=positive_float("--actuator-bandwidth"),
                   metavar="HZ", help="first-order lag bandwidth, Hz (default: no lag)")
    g.add_argument("--force-limit", type=positive_float("--force-limit"), metavar="N",
                   help="actuator force limit, N (default: none)")
    g.add_argument("--power-limit", type=positive_float("--power-limit"), metavar="W",
                   help="positive-power limit at each period start, W (default: none)")


def actuator_from_args(args):
    """The `Actuator` the actuator options describe (the ideal one where none are given,
    or where the parser has no such options)."""
    import jaxsus as js

    return js.Actuator(bandwidth_hz=getattr(args, "actuator_bandwidth", None),
                       force_limit=getattr(args, "force_limit", None),
                       power_limit=getattr(args, "power_limit", None))


def add_model_options(p, *, controller_default: str = "passive", rut: bool = False) -> None:
    """--controller --terrain --dt --soil --vic-params --lqr-weights --skyhook-c --contact
    --substeps and the actuator options: everything `model_from_args` needs. `rut`: also
    `--terrain rut` and its options (`add_rut_options`)."""
    p.add_argument("--controller", default=controller_default, choices=list(CONTROLLERS))
    terrains = list(TERRAINS) + (["rut"] if rut else [])
    p.add_argument("--terrain", default="soft", choices=terrains,
                   help="rigid, soft (the memoryless soil, default)"
                        + (" or rut (the soil with memory, docs/rut-soil.md)" if rut else ""))
    add_dt(p)
    add_soil(p)
    if rut:
        add_rut_options(p)
    add_controller_options(p)
    p.add_argument("--mlp-params", metavar="FILE",
                   help="MLP policy JSON of --controller mlp (written by `jaxsus tune "
                        "--controller mlp`: its structure, input scales and weights)")


RUT_FLAGS = ("unloading_stiffness", "unloading_slope", "cell_size", "n_sub", "enveloping",
             "soil_damping")


def add_rut_options(p) -> None:
    """--unloading-stiffness --unloading-slope --cell-size --n-sub --enveloping --soil-damping:
    the rut soil of `--terrain rut` (with --soil and --speed); what `rut_terrain_from_args`
    reads."""
    from ..rut_soil import (DEFAULT_CELL_SIZE, DEFAULT_DAMPING, DEFAULT_UNLOADING_SLOPE,
                            DEFAULT_UNLOADING_STIFFNESS)

    g = p.add_argument_group("rut soil (--terrain rut; docs/rut-soil.md)")
    g.add_argument("--unloading-stiffness", type=positive_float("--unloading-stiffness"),
                   metavar="K0", help=f"k_0, Pa/m (default {DEFAULT_UNLOADING_STIFFNESS:g})")
    g.add_argument("--unloading-slope", type=nonnegative_float("--unloading-slope"),
                   metavar="A_U", help="A_u, Pa/m^2: k_u = k_0 + A_u zeta_max (default "
                   f"{DEFAULT_UNLOADING_SLOPE:g})")
    g.add_argument("--cell-size", type=positive_float("--cell-size"), metavar="M",
                   help="largest ground cell, m: n_sub = ceil(speed dt / M) sub-steps per "
                        f"period, cells speed dt / n_sub long (default {DEFAULT_CELL_SIZE:g})")
    g.add_argument("--n-sub", type=positive_int("--n-sub"), metavar="N",
                   help="sub-steps per period (default from --cell-size)")
    # default None, not False: `refuse_rut_options` tells a given flag by `is not None`
    g.add_argument("--enveloping", action="store_true", default=None,
                   help="each ground cell under the wheel at its own road height (the road "
                        "sample held while the wheel crosses it), not the flat point road")
    g.add_argument("--soil-damping", type=nonnegative_float("--soil-damping"), metavar="R",
                   help="the soil's viscous coefficient R, Pa s/m: every loaded cell's "
                        "pressure gains R times the sinkage rate (default "
                        f"{DEFAULT_DAMPING:g}: off)")


def refuse_rut_options(args, rut_on: bool, what: str = "--terrain rut") -> None:
    """A rut option (`add_rut_options`) given where the rut soil is not run: an error naming
    the option and `what` it needs."""
    given = [f for f in RUT_FLAGS if getattr(args, f, None) is not None]
    if given and not rut_on:
        raise JaxsusError(f"--{given[0].replace('_', '-')} only applies to {what}")


def _get(args, name, default):
    v = getattr(args, name, None)
    return default if v is None else v


def rut_soil_from_args(args):
    """The `RutSoil` of --soil and the rut options (library defaults where absent)."""
    import jaxsus as js
    from ..rut_soil import (DEFAULT_CELL_SIZE, DEFAULT_DAMPING, DEFAULT_UNLOADING_SLOPE,
                            DEFAULT_UNLOADING_STIFFNESS)

    return js.RutSoil(soil=js.load_soil(args.soil),
                      k_0=_get(args, "unloading_stiffness", DEFAULT_UNLOADING_STIFFNESS),
                      A_u=_get(args, "unloading_slope", DEFAULT_UNLOADING_SLOPE),
                      cell_size=_get(args, "cell_size", DEFAULT_CELL_SIZE),
                      damping=_get(args, "soil_damping", DEFAULT_DAMPING))


def rut_terrain_from_args(args, speed=None):
    """The `RutTerrain` of `--terrain rut` and its options (library defaults where absent)
    at `speed` (m/s; default --speed, else the library's)."""
    import jaxsus as js
    from .._road import DEFAULT_SPEED

    speed = _get(args, "speed", DEFAULT_SPEED) if speed is None else speed
    return js.RutTerrain(rut_soil_from_args(args), speed=speed, dt=args.dt,
                         n_sub=getattr(args, "n_sub", None),
                         enveloping=bool(_get(args, "enveloping", False)))


def add_controller_options(p) -> None:
    """--vic-params --lqr-weights --skyhook-c --contact --substeps, the actuator options and
    --end-stops: how each controller and the step are set up (shared by commands that pick the
    controllers and terrains their own way, e.g. `jaxsus montecarlo`)."""
    p.add_argument("--vic-params", help="VIC parameter JSON (keys M_base ... K_range, SI units; "
                   "see docs/model.md section 4); for --controller modal also a modal VIC's "
                   "(keys heave and pitch)")
    p.add_argument("--lqr-weights", type=float, nargs=3, default=list(PAPER_WEIGHTS),
                   metavar=("Q1", "Q2", "Q3"),
                   help="LQR weights (default the paper's {:g} {:g} {:g})".format(*PAPER_WEIGHTS))
    p.add_argument("--preview-params", metavar="FILE",
                   help="preview law JSON (keys K, K_preview, dt, optionally horizon_s; "
                        "`jaxsus lqr --preview SECONDS --out FILE` writes one); default for "
                        "--controller preview: the LQ-optimal law for --lqr-weights over 0.2 s")
    p.add_argument("--skyhook-c", type=nonnegative_float("--skyhook-c"), default=DEFAULT_C_SKY,
                   help=f"skyhook damping, N s/m (default {DEFAULT_C_SKY:g})")
    p.add_argument("--contact", default=CONTACT_MODES[0], choices=list(CONTACT_MODES))
    p.add_argument("--substeps", type=positive_int("--substeps"), default=1,
                   help="RK4 sub-steps per period (default 1)")
    add_actuator_options(p)
    add_end_stops(p)


def add_end_stops(p) -> None:
    """--end-stops [TRAVEL]: elastic end stops at +-TRAVEL m (docs/model.md section 14)."""
    from ..vehicles import DEFAULT_TRAVEL

    p.add_argument("--end-stops", type=positive_float("--end-stops"), nargs="?",
                   const=DEFAULT_TRAVEL, default=None, metavar="TRAVEL",
                   help="model elastic end stops at +-TRAVEL m of suspension deflection "
                        f"(default travel {DEFAULT_TRAVEL:g} m; stiffness 10 k_s). Off by "
                        "default: the travel is then only reported (end_stop_fraction)")


VEHICLES = ("quarter", "half")


def add_vehicle(p, *, speed: bool = True) -> None:
    """--vehicle quarter|half|FILE.json (and --speed, the half car's, unless the command has
    its own): what `vehicle_from_args` reads."""
    from .._road import DEFAULT_SPEED

    p.add_argument("--vehicle", default="quarter", metavar="quarter|half|FILE.json",
                   help="quarter (default), half (the half car: heave, pitch, front and rear "
                        "corners on one road) or a half-car JSON file (keys M, I_y, l_f, l_r, "
                        "m_u, k_s, c_s, k_t, b, D; SI; missing keys keep the defaults)")
    if speed:
        p.add_argument("--speed", type=positive_float("--speed"), default=DEFAULT_SPEED,
                       help="forward speed, m/s, for the half car (the rear wheel meets the "
                            "front's road N_L = round(L / (speed dt)) periods later) and the "
                            "rut soil (cells speed dt / n_sub long); a road "
                            f"file is sampled at dx = speed dt (default {DEFAULT_SPEED:g})")


def vehicle_from_args(args):
    """The vehicle of `--vehicle` (default the quarter car `Vehicle`), with the end stops of
    `--end-stops` when given (or where the parser has no such option, none)."""
    import jaxsus as js

    travel = getattr(args, "end_stops", None)
    end_stop = None if travel is None else js.EndStop(travel=travel)
    which = getattr(args, "vehicle", "quarter")
    if which == "quarter":
        return js.Vehicle(end_stop=end_stop)
    speed, dt = getattr(args, "speed", None), args.dt
    if speed is None:
        from .._road import DEFAULT_SPEED as speed
    if which == "half":
        return js.HalfCar(end_stop=end_stop, speed=speed, dt=dt)
    if str(which).endswith(".json"):
        return js.HalfCar.from_json(which, end_stop=end_stop, speed=speed, dt=dt)
    raise JaxsusError(f"--vehicle must be quarter, half or a half-car .json file, got {which!r}")


def is_half(vehicle) -> bool:
    return vehicle.n_corners > 1




def metric_unit(name: str) -> str:
    """The unit of a metric, also of a corner's (`NAME_front`, `NAME_rear`) and a convoy
    vehicle's (`NAME_v2`, `NAME_v2_front`)."""
    import re

    from .._metrics import ALL_METRIC_UNITS as units

    base = re.sub(r"(_v\d+)?(_front|_rear)?$", "", name)
    return units[name] if name in units else units[base]


def describe_end_stops(vehicle) -> str:
    """One line: the end stops in use, or the travel only reported."""
    es = vehicle.end_stop
    if es is None:
        return (f"end stops: none (travel {float(vehicle.travel):g} m only reported: "
                "end_stop_fraction)")
    k = es.stiffness if es.stiffness is not None else 10.0 * vehicle.k_s
    return f"end stops: travel {float(es.travel):g} m, stiffness {float(k) / 1e3:g} kN/m"


def end_stops_dict(vehicle):
    """The end stops for a JSON record: None, or their travel (m) and stiffness (N/m)."""
    es = vehicle.end_stop
    if es is None:
        return None
    k = es.stiffness if es.stiffness is not None else 10.0 * vehicle.k_s
    return {"travel_m": float(es.travel), "stiffness_n_per_m": float(k)}


# The controllers whose gains --preview-params reads (the half car's: a per-corner Preview
# law, or the coupled law's K_state / K_road file, as `jaxsus tune` writes them).
PREVIEW_PARAMS_FOR = ("preview", "wheelbase", "coupled")


def _preview_params(args):
    import jaxsus as js

    path = getattr(args, "preview_params", None)
    if not path:
        return None
    if args.controller == "coupled":
        return js.CoupledPreview.from_json(path)
    return js.Preview.from_json(path)


def vic_params(path) -> dict:
    """`make_controller`'s keywords for the --vic-params file `path` (None: none): a
    per-corner VIC's (`vic`) or a modal VIC's (`modal`, keys heave and pitch)."""
    import jaxsus as js
    from ..controllers import is_modal_dict
    from .._validate import read_json

    if not path:
        return {}
    d = read_json(path, "VIC parameter file")
    if is_modal_dict(d):
        return {"modal": js.ModalVIC.from_dict(d, source=path)}
    return {"vic": js.VIC.from_dict(d, source=path)}


def model_from_args(args):
    """The `Model` the model options describe (default vehicle)."""
    import jaxsus as js

    if args.vic_params and args.controller not in ("vic", "modal"):
        raise JaxsusError("--vic-params only applies to --controller vic or modal")
    if getattr(args, "preview_params", None) and args.controller not in PREVIEW_PARAMS_FOR:
        raise JaxsusError("--preview-params only applies to --controller "
                          + ", ".join(PREVIEW_PARAMS_FOR))
    if getattr(args, "mlp_params", None) and args.controller != "mlp":
        raise JaxsusError("--mlp-params only applies to --controller mlp")
    refuse_rut_options(args, args.terrain == "rut")
    vehicle = vehicle_from_args(args)
    if args.terrain == "rut":
        terrain = rut_terrain_from_args(args)
    else:
        terrain = js.Rigid() if args.terrain == "rigid" else js.load_soil(args.soil)
    controller = make_controller(
        args.controller, vehicle, lqr_weights=args.lqr_weights, skyhook_c=args.skyhook_c,
        **vic_params(args.vic_params), preview=_preview_params(args), dt=args.dt,
        mlp=js.MLP.from_json(args.mlp_params) if getattr(args, "mlp_params", None) else None)
    return js.Model(vehicle=vehicle, terrain=terrain, controller=controller, dt=args.dt,
                    substeps=args.substeps, contact=args.contact,
                    actuator=actuator_from_args(args))


def describe_devices() -> str:
    """'2 CPU devices': what a sharded run uses."""
    import jax

    devs = jax.local_devices()
    return f"{len(devs)} {devs[0].platform.upper()} device{'s' if len(devs) > 1 else ''}"
