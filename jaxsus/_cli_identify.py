"""`jaxsus identify` and `jaxsus soil-test`: soil identification from plate-sinkage tests.

    jaxsus identify FILE.csv [--method wls|ols|nls] [--bootstrap N] [--seed S] [--level L]
                             [--json] [--out SOIL.json] [--name NAME] [--plot OUT.png]
    jaxsus soil-test --soil NAME --out FILE.csv [--noise none | rel=F abs=PA sinkage=M]
                     [--radii R1 R2 ...] [--z-max M] [--points N] [--seed S]

`register(subparsers)` adds both to the main parser; handlers return an exit code
and raise `JaxsusError` for user errors (the main CLI prints "jaxsus: error: ...").
"""

from __future__ import annotations

import argparse
import os
import sys

from ._bevameter import (DEFAULT_BEVAMETER_NOISE, DEFAULT_PLATE_RADII, BevameterNoise,
                         read_plate_test,
                         synthetic_plate_test, write_plate_test)
from ._identify import IDENTIFY_METHODS, format_table1, identify, plot_identification
from ._soil import DEFAULT_SOIL, load_soil
from ._validate import JaxsusError


def _warn(msg: str) -> None:
    print(f"jaxsus: warning: {msg}", file=sys.stderr)


def _parse_noise(tokens) -> BevameterNoise:
    """`none`, `default`, or key=value pairs rel=F abs=PA sinkage=M (missing keys are 0)."""
    if tokens is None:
        return DEFAULT_BEVAMETER_NOISE
    if len(tokens) == 1 and tokens[0] in ("none", "0"):
        return BevameterNoise()
    if len(tokens) == 1 and tokens[0] == "default":
        return DEFAULT_BEVAMETER_NOISE
    keys = {"rel": "rel", "abs": "abs_pa", "sinkage": "sinkage_m"}
    vals = {}
    for tok in tokens:
        k, sep, v = tok.partition("=")
        if not sep or k not in keys:
            raise JaxsusError(
                f"--noise: cannot read {tok!r}; use 'none', 'default', or key=value pairs "
                "rel=FRACTION abs=PA sinkage=M (e.g. --noise rel=0.02 abs=1000 sinkage=2e-4)"
            )
        try:
            vals[keys[k]] = float(v)
        except ValueError:
            raise JaxsusError(
                f"--noise {k}: {v!r} is not a number (valid range [0, inf))") from None
    return BevameterNoise(**vals)


def _identify(args) -> int:
    if args.bootstrap is not None and args.bootstrap < 2:
        raise JaxsusError(f"--bootstrap must be an integer in [2, inf), got {args.bootstrap}")
    if not 0 < args.level < 1:
        raise JaxsusError(f"--level must be in (0, 1), got {args.level:g}")
    test = read_plate_test(args.file)
    res = identify(test, args.method, bootstrap=args.bootstrap or 0, seed=args.seed,
                   level=args.level)
    name = args.name or f"{os.path.splitext(os.path.basename(args.file))[0]}_{args.method}"
    if res.method == "nls" and not res.info.get("converged", True):
        _warn(f"Levenberg-Marquardt did not converge in {res.info.get('iterations')} iterations")
    if not res.physical:
        _warn(f"identified n = {res.n:.4g}, k_c = {res.k_c:.4g} N/m^(n+1), k_phi = "
              f"{res.k_phi:.4g} N/m^(n+2) is not a physical soil (need 0 < n < 3, k_c >= 0, "
              "k_phi >= 0): the data do not resolve these parameters; the simulator will "
              "refuse this soil")
    if res.ci is not None and res.ci["n_failed"]:
        _warn(f"{res.ci['n_failed']} of {res.ci['n_boot']} bootstrap resamples failed and were "
              "left out")
    text = res.to_json(name)
    if args.out:
        try:
            with open(args.out, "w") as fh:
                fh.write(text + "\n")
        except OSError as e:
            raise JaxsusError(f"cannot write --out {args.out}: {e}") from None
    if args.plot:
        plot_identification(test, res, args.plot)
    if args.json:
        print(text)
    else:
        print(format_table1(res))
        if args.out:
            print(f"\nwrote {args.out} (use it as --soil {args.out})")
        if args.plot:
            print(f"wrote {args.plot} (Fig. 2: measured points and fitted curves)")
    return 0


def _soil_test(args) -> int:
    soil = load_soil(args.soil)
    noise = _parse_noise(args.noise)
    test = synthetic_plate_test(soil, args.radii, z_max=args.z_max, n_points=args.points,
                                noise=noise, seed=args.seed)
    comment = (
        f"synthetic Bevameter plate test (jaxsus soil-test), SI units\n"
        f"soil {soil.name}: n = {float(soil.n):.17g}, k_c = {float(soil.k_c):.17g} N/m^(n+1), "
        f"k_phi = {float(soil.k_phi):.17g} N/m^(n+2)\n"
        f"plate radii {', '.join(f'{r:g}' for r in test.meta['radii_m'])} m; "
        f"{test.meta['n_points']} true sinkages from {test.meta['z_min_m']:g} to "
        f"{test.meta['z_max_m']:g} m per plate\n"
        f"noise: sigma_meas = sigma (1 + N(0, {noise.rel:g}^2)) + N(0, ({noise.abs_pa:g} Pa)^2), "
        f"z_meas = z + N(0, ({noise.sinkage_m:g} m)^2); seed {args.seed}; "
        f"{test.meta['dropped']} non-positive reading(s) dropped"
    )
    write_plate_test(test, args.out, comment=comment)
    print(f"wrote {args.out}: {test.n_readings} readings from {test.n_plates} plates "
          f"(soil {soil.name}, noise rel={noise.rel:g} abs={noise.abs_pa:g} Pa "
          f"sinkage={noise.sinkage_m:g} m, seed {args.seed})")
    return 0


def register(subparsers) -> None:
    """Add the `identify` and `soil-test` subcommands to an argparse subparsers object."""
    p = subparsers.add_parser(
        "identify",
        help="identify Bekker n, k_c, k_phi from a plate-sinkage CSV (paper Table 1, Fig. 2)",
        description=(
            "Identify the Bekker parameters n, k_c, k_phi from plate-sinkage (Bevameter) data: "
            "a CSV with columns plate_radius_m, sinkage_m, pressure_pa (SI units, one row per "
            "reading, >= 2 plate radii). Prints the paper's Table 1 (k_c in kN/m^(n+1), k_phi "
            "in kN/m^(n+2)); --json prints SI units instead, loadable with --soil."),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("file", metavar="FILE.csv", help="plate-test CSV")
    p.add_argument("--method", choices=IDENTIFY_METHODS, default="wls",
                   help="wls: paper's log-linear WLS (W_i = sigma_i^2); ols: log-linear OLS; "
                        "nls: nonlinear least squares on sigma (Levenberg-Marquardt)")
    p.add_argument("--bootstrap", type=int, default=None, metavar="N",
                   help="bootstrap resamples for percentile CIs (readings resampled within "
                        "each plate)")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    p.add_argument("--level", type=float, default=0.95, help="confidence level of the CIs")
    p.add_argument("--json", action="store_true",
                   help="print a JSON object (n, k_c, k_phi in SI units, ci if bootstrapped) "
                        "instead of the table")
    p.add_argument("--out", metavar="SOIL.json", default=None,
                   help="also write the JSON to this file (usable as --soil SOIL.json)")
    p.add_argument("--name", default=None, help="soil name in the JSON (default: FILE_method)")
    p.add_argument("--plot", metavar="OUT.png", default=None,
                   help="draw the paper's Fig. 2 (measured points per plate, fitted curves)")
    p.set_defaults(func=_identify)

    q = subparsers.add_parser(
        "soil-test",
        help="write synthetic plate-sinkage data from a known soil (synthetic Bevameter)",
        description=(
            "Synthetic Bevameter: push circular plates into a known soil and record noisy "
            "readings, sigma_meas = sigma (1 + e_rel) + e_abs and z_meas = z + e_sink with "
            "independent Gaussian e's; readings that come out <= 0 are dropped. Writes a "
            "plate-test CSV for `jaxsus identify`."),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    q.add_argument("--soil", default=DEFAULT_SOIL,
                   help="built-in soil name (see jaxsus.soil_names()) or a soil JSON file")
    q.add_argument("--out", required=True, metavar="FILE.csv", help="CSV to write")
    q.add_argument("--noise", nargs="+", default=None, metavar="SPEC",
                   help="'none', 'default' (rel=0.02 abs=1000 sinkage=2e-4), or key=value "
                        "pairs rel=FRACTION abs=PA sinkage=M (standard deviations; keys left "
                        "out are 0)")
    q.add_argument("--radii", nargs="+", type=float, default=list(DEFAULT_PLATE_RADII), metavar="R",
                   help="plate radii, m (at least 2 distinct)")
    q.add_argument("--z-max", type=float, default=0.05, help="deepest true sinkage, m")
    q.add_argument("--points", type=int, default=20, help="readings per plate")
    q.add_argument("--seed", type=int, default=0, help="noise seed")
    q.set_defaults(func=_soil_test)


def _main(argv=None) -> int:  # stand-alone entry for testing; the package CLI wires register()
    parser = argparse.ArgumentParser(prog="jaxsus")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except JaxsusError as e:
        print(f"jaxsus: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(_main())
