"""`jaxsus identify`: Bekker n, k_c, k_phi from a plate-sinkage (Bevameter) CSV.

    jaxsus identify FILE.csv [--method wls|ols|nls] [--bootstrap N] [--seed S] [--level L]
                             [--json] [--out SOIL.json] [--name NAME] [--plot OUT.png]
"""

from __future__ import annotations

import argparse
import os
import warnings

from .._io import ensure_parent
from .._validate import JaxsusError
from ..identification import (IDENTIFY_METHODS, format_table1, identify, plot_identification,
                              read_plate_test)


def _warn(msg: str) -> None:
    # Through `warnings`, so `main` prints it as one line like every other warning.
    warnings.warn(msg, RuntimeWarning, stacklevel=2)


def run(args) -> int:
    if args.bootstrap is not None and args.bootstrap < 2:
        raise JaxsusError(f"--bootstrap must be an integer in [2, inf), got {args.bootstrap}")
    if not 0 < args.level < 1:
        raise JaxsusError(f"--level must be in (0, 1), got {args.level:g}")
    test = read_plate_test(args.file)
    res = identify(test, args.method, bootstrap=args.bootstrap or 0, seed=args.seed,
                   level=args.level)
    name = args.name or f"{os.path.splitext(os.path.basename(args.file))[0]}_{args.method}"
    if res.method == "nls" and not res.info.get("converged", True):
        _warn(f"Levenberg-Marquardt did not converge ({res.info.get('status')}: "
              f"{res.info.get('message')}, {res.info.get('iterations')} iterations); the "
              "printed values are its last iterate, not an estimate")
    if not res.physical:
        _warn(f"identified n = {res.n:.4g}, k_c = {res.k_c:.4g} N/m^(n+1), k_phi = "
              f"{res.k_phi:.4g} N/m^(n+2) is not a physical soil (need 0 < n < 3, k_c >= 0, "
              "k_phi >= 0): the data do not resolve these parameters; the simulator will "
              "refuse this soil")
    if res.ci is not None and res.ci["n_failed"]:
        why = ", ".join(f"{k} {v}" for k, v in res.ci.get("failures", {}).items())
        _warn(f"{res.ci['n_failed']} of {res.ci['n_boot']} bootstrap resamples failed and were "
              "left out" + (f" ({why})" if why else ""))
    text = res.to_json(name)
    if args.out:
        try:
            with open(ensure_parent(args.out), "w") as fh:
                fh.write(text + "\n")
        except OSError as e:
            raise JaxsusError(f"cannot write --out {args.out}: {e.strerror or e}") from None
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


def register(subparsers) -> None:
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
                        "nls: nonlinear least squares on sigma (Levenberg-Marquardt, "
                        "0 < n < 3, k_c, k_phi >= 0)")
    p.add_argument("--bootstrap", type=int, default=None, metavar="N",
                   help="bootstrap resamples for percentile CIs (readings resampled within "
                        "each plate)")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    p.add_argument("--level", type=float, default=0.95, help="confidence level of the CIs")
    p.add_argument("--json", action="store_true",
                   help="print a JSON object (n, k_c, k_phi in SI units, ci if bootstrapped) "
                        "instead of the table")
    p.add_argument("--out", metavar="SOIL.json", default=None,
                   help="also write the JSON to this file (usable as --soil SOIL.json; a "
                        "missing folder is created)")
    p.add_argument("--name", default=None, help="soil name in the JSON (default: FILE_method)")
    p.add_argument("--plot", metavar="OUT.png", default=None,
                   help="draw the paper's Fig. 2 (measured points per plate, fitted curves; "
                        "a missing folder is created)")
    p.set_defaults(func=run)
