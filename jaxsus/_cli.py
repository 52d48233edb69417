"""The `jaxsus` command line. Every subcommand is a thin layer over the library."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings

import numpy as np

from ._validate import JaxsusError

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error in one line (no usage dump, no traceback)."""

    def error(self, message):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def _number(name, cast=float, lo=0.0, strict=True):
    """argparse type: a finite number > lo (strict) or >= lo, errors naming the flag."""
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


def _positive_float(name):
    return _number(name)


def _nonnegative_float(name):
    return _number(name, strict=False)


def _positive_int(name):
    return _number(name, cast=int, lo=1, strict=False)


def _build_controller(name, vehicle, args):
    import jaxsus as js

    if name == "passive":
        return js.Passive()
    if name == "lqr":
        return js.LQR.design(vehicle, *args.lqr_weights)
    if name == "vic":
        return js.VIC.from_json(args.vic_params) if args.vic_params else js.VIC()
    if name == "skyhook":
        return js.Skyhook(c_sky=args.skyhook_c)
    raise JaxsusError(f"unknown controller {name!r}")


def _check_metrics_out(path) -> None:
    if path is not None and os.path.splitext(path)[1].lower() not in (".csv", ".json"):
        raise JaxsusError(f"--out must end in .csv or .json, got {path}")


def _write_metrics(path, metrics, units) -> None:
    """Per-road metrics to .csv (a header row with units) or .json (lists)."""
    _check_metrics_out(path)
    ext = os.path.splitext(path)[1].lower()
    d = os.path.dirname(path)
    if d:
        os.makedirs(d, exist_ok=True)
    names = list(metrics)
    if ext == ".json":
        with open(path, "w") as fh:
            json.dump({"units": units, **{k: np.asarray(metrics[k], np.float64).tolist()
                                          for k in names}}, fh)
        return
    cols = np.column_stack([np.arange(len(metrics[names[0]]))]
                           + [np.asarray(metrics[k], np.float64) for k in names])
    header = ",".join(["road"] + [f"{k} [{units[k]}]" for k in names])
    np.savetxt(path, cols, delimiter=",", header=header, comments="",
               fmt=["%d"] + ["%.17g"] * len(names))


def _cmd_simulate(args) -> int:
    import jax

    import jaxsus as js

    if args.vic_params and args.controller != "vic":
        raise JaxsusError("--vic-params only applies to --controller vic")
    _check_metrics_out(args.out)  # before the run, not after it
    roads = js.load_roads(args.road)
    vehicle = js.Vehicle()
    terrain = js.Rigid() if args.terrain == "rigid" else js.load_soil(args.soil)
    controller = _build_controller(args.controller, vehicle, args)
    model = js.Model(vehicle=vehicle, terrain=terrain, controller=controller, dt=args.dt,
                     substeps=args.substeps, contact=args.contact)
    n_roads, n_steps = roads.shape
    devs = jax.local_devices()
    where = f"{len(devs)} {devs[0].platform.upper()} device{'s' if len(devs) > 1 else ''}"
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        metrics = js.simulate_batches(model, roads, batch_size=args.batch_size,
                                      checkpoint=args.checkpoint,
                                      progress=not args.no_progress and not args.json).as_dict()
    elapsed = time.perf_counter() - t0
    finite = np.all([np.isfinite(metrics[k]) for k in js.METRIC_NAMES], axis=0)
    if not finite.any():
        raise JaxsusError("non-finite metrics on every road (the run diverged: check dt, gains "
                          "and ranges)")
    for w in caught:  # e.g. some roads diverged: one line each, the results still follow
        print(f"jaxsus: warning: {w.message}", file=sys.stderr)
    if args.out:
        _write_metrics(args.out, metrics, js.METRIC_UNITS)
    if args.json:
        print(json.dumps({k: np.asarray(metrics[k], dtype=np.float64).tolist()
                          for k in js.METRIC_NAMES}))
        return 0
    print(f"{args.controller} on {args.terrain} ground"
          + (f" ({terrain.name})" if args.terrain == "soft" else "")
          + f": {n_roads} road(s) x {n_steps} periods of {args.dt:g} s "
          f"({n_steps * args.dt:g} s), {elapsed:.2f} s wall on {where}")
    print(f"{'road':>5}" + "".join(f"{k:>17}" for k in js.METRIC_NAMES))
    print(f"{'':>5}" + "".join(f"{'[' + js.METRIC_UNITS[k] + ']':>17}" for k in js.METRIC_NAMES))
    shown = range(n_roads) if args.out is None else range(0)
    for i in shown:
        print(f"{i:>5}" + "".join(f"{metrics[k][i]:>17.6g}" for k in js.METRIC_NAMES))
    if n_roads > 1 or args.out:
        print(f"{'mean':>5}" + "".join(f"{np.mean(metrics[k]):>17.6g}" for k in js.METRIC_NAMES))
    if args.out:
        print(f"wrote {args.out} (one row per road)")
    return 0


def _cmd_road(args) -> int:
    import jaxsus as js

    road = js.iso_road(args.road_class, args.speed, args.f_min, args.gain)
    n_steps = js.n_steps_for(args.duration, args.dt)
    roads = js.generate_roads(args.seed, road, args.n_roads, n_steps, args.dt)
    js.save_roads(args.out, roads)
    print(f"wrote {args.out}: {args.n_roads} ISO 8608 class {args.road_class.upper()} road(s), "
          f"{n_steps} samples each (dt {args.dt:g} s, {args.speed:g} m/s, seed {args.seed}), "
          f"elevation in m; RMS {np.sqrt(np.mean(np.asarray(roads) ** 2)) * 1e3:.1f} mm")
    return 0


def _cmd_lqr(args) -> int:
    import jaxsus as js

    d = js.lqr_design(js.Vehicle(), *args.weights)
    K, S, E = np.asarray(d.K), np.asarray(d.S), d.closed_loop_eigenvalues
    E = E[np.lexsort((E.imag, E.real))]
    if args.json:
        print(json.dumps({"K": K.tolist(), "S": S.tolist(),
                          "E": [[float(e.real), float(e.imag)] for e in E]}))
        return 0
    q1, q2, q3 = args.weights
    print(f"LQR on the rigid-road quarter car (default vehicle), q1={q1:g}, q2={q2:g}, q3={q3:g}")
    print("state x = [z_s - z_u (m), v_s (m/s), (z_u - z_u0) - (z_r - z_r0) (m), v_u (m/s)], "
          "u = F = -K x (N)")
    units = ["N/m", "N s/m", "N/m", "N s/m"]
    print("K = [" + ", ".join(f"{k:.6g} {u}" for k, u in zip(K, units)) + "]")
    print("S (Riccati solution) =")
    for row in S:
        print("  [" + ", ".join(f"{v:14.6g}" for v in row) + "]")
    print("closed-loop eigenvalues (1/s):")
    for e in E:
        f = abs(e) / (2 * np.pi)
        print(f"  {e.real:12.6g} {e.imag:+12.6g}j   (|.|/2pi = {f:.3g} Hz)")
    return 0


def _cmd_compare(args) -> int:
    import jaxsus as js
    from ._compare import compare_json, compare_table, run_compare
    from ._plots import plot_compare

    soil = js.load_soil(args.soil)
    t0 = time.perf_counter()
    res = run_compare(n_roads=args.n_roads, duration=args.duration, dt=args.dt, seed=args.seed,
                      soil=soil, progress=True)
    print(compare_table(res))
    os.makedirs(args.out_dir, exist_ok=True)
    jpath = os.path.join(args.out_dir, "compare.json")
    with open(jpath, "w") as fh:
        json.dump(compare_json(res), fh, indent=1)
    print(f"\nwrote {jpath}")
    if not args.no_plot:
        ppath = plot_compare(res, os.path.join(args.out_dir, "compare.png"))
        print(f"wrote {ppath}")
    print(f"done in {time.perf_counter() - t0:.1f} s")
    return 0


def _cmd_soils(args) -> int:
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
    print("Built-in soils (Wong, Theory of Ground Vehicles, Table 2.3); static sinkage and soil "
          "stiffness under the default quarter car (W_s = 4660 N, b 0.30 m, D 0.90 m)")
    print(f"{'name':<28}{'n':>6}{'k_c':>10}{'k_phi':>10}{'z0_static':>11}{'k_soil':>10}  description")
    print(f"{'':<28}{'':>6}{'kN/m^n+1':>10}{'kN/m^n+2':>10}{'mm':>11}{'kN/m':>10}")
    for name, s, z, k in rows:
        print(f"{name:<28}{float(s.n):>6.2f}{float(s.k_c) / 1e3:>10.2f}{float(s.k_phi) / 1e3:>10.1f}"
              f"{z * 1e3:>11.2f}{k / 1e3:>10.1f}  {js.soil_description(name)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="jaxsus", description="Differentiable quarter-car active-suspension "
                "simulation on Bekker soil (SI units throughout).")
    p.add_argument("--version", action="version", version="jaxsus 0.1.0")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    s = sub.add_parser("simulate", help="simulate roads from a file; print the six metrics")
    s.add_argument("--road", required=True, help="road file .npy/.csv, (n_roads, n_steps) or "
                   "(n_steps,), elevation in m, one sample per period")
    s.add_argument("--controller", default="passive", choices=["passive", "lqr", "vic", "skyhook"])
    s.add_argument("--terrain", default="soft", choices=["rigid", "soft"])
    s.add_argument("--dt", type=_positive_float("--dt"), default=1e-3,
                   help="control period, s (default 0.001)")
    s.add_argument("--soil", default="sandy_loam_15",
                   help="built-in soil name (see 'jaxsus soils') or a soil JSON file")
    s.add_argument("--vic-params", help="VIC parameter JSON (keys of MODEL.md, SI units)")
    s.add_argument("--lqr-weights", type=float, nargs=3, default=[0.8, 1000.0, 1000.0],
                   metavar=("Q1", "Q2", "Q3"), help="LQR weights (default 0.8 1000 1000)")
    s.add_argument("--skyhook-c", type=_nonnegative_float("--skyhook-c"), default=5000.0,
                   help="skyhook damping, N s/m (default 5000)")
    s.add_argument("--contact", default="exact", choices=["exact", "unit_delay"])
    s.add_argument("--substeps", type=_positive_int("--substeps"), default=1,
                   help="RK4 sub-steps per period (default 1)")
    s.add_argument("--json", action="store_true", help="print one JSON object of metric lists")
    s.add_argument("--out", help="also write the per-road metrics to a .csv or .json file "
                   "(the table then shows only the mean)")
    s.add_argument("--batch-size", type=_positive_int("--batch-size"),
                   default=4096, help="roads per compiled call (default 4096)")
    s.add_argument("--checkpoint", help="resumable run: save progress to this .npz after every "
                   "batch; rerunning the same command continues from it")
    s.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    s.set_defaults(func=_cmd_simulate)

    r = sub.add_parser("road", help="generate ISO 8608 random roads")
    r.add_argument("--class", dest="road_class", default="C", help="ISO class A-H (default C)")
    r.add_argument("--speed", type=_positive_float("--speed"), default=20.0, help="m/s")
    r.add_argument("--duration", type=_positive_float("--duration"), default=10.0, help="s")
    r.add_argument("--dt", type=_positive_float("--dt"), default=1e-3, help="s")
    r.add_argument("--n-roads", type=_positive_int("--n-roads"), default=4)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--f-min", type=_positive_float("--f-min"), default=0.01, help="Hz")
    r.add_argument("--gain", choices=["iso", "paper"], default="iso",
                   help="iso: ISO 8608 PSD (default); paper: the paper's literal gain (2x PSD)")
    r.add_argument("--out", required=True, help="output .npy or .csv")
    r.set_defaults(func=_cmd_road)

    q = sub.add_parser("lqr", help="LQR gain, Riccati solution and closed-loop eigenvalues")
    q.add_argument("--weights", type=float, nargs=3, default=[0.8, 1000.0, 1000.0],
                   metavar=("Q1", "Q2", "Q3"))
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=_cmd_lqr)

    c = sub.add_parser("compare", help="passive vs LQR vs VIC on ISO C, rigid and soft "
                       "(the main job)")
    c.add_argument("--n-roads", type=_positive_int("--n-roads"), default=16)
    c.add_argument("--duration", type=_positive_float("--duration"), default=10.0, help="s")
    c.add_argument("--dt", type=_positive_float("--dt"), default=1e-3, help="s")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--soil", default="sandy_loam_15")
    c.add_argument("--out-dir", default="jaxsus_out")
    c.add_argument("--no-plot", action="store_true")
    c.set_defaults(func=_cmd_compare)

    so = sub.add_parser("soils", help="list the built-in soils")
    so.add_argument("--json", action="store_true")
    so.set_defaults(func=_cmd_soils)

    try:
        from ._cli_identify import register
    except ImportError:  # soil identification not installed in this build
        register = None
    if register is not None:
        register(sub)
    return p


def main(argv=None) -> int:
    # Split the CPU into one XLA device per core before JAX starts, so batches shard
    # across all cores (a no-op on GPUs, or when XLA_FLAGS already sets a count).
    from ._simulate import use_host_devices

    use_host_devices()
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:  # `jaxsus soils | head`: the reader left; not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except (JaxsusError, OSError) as e:
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        print(f"jaxsus: error: {msg}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        ck = getattr(args, "checkpoint", None)
        saved = bool(ck) and os.path.exists(ck)
        print("jaxsus: interrupted" + (f"; finished batches are in {ck}: rerun the same command "
                                       "to resume" if saved else ""), file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
