"""`jaxsus soil-test`: a synthetic Bevameter writing plate-sinkage data from a known soil.

    jaxsus soil-test --soil NAME --out FILE.csv [--noise none | rel=F abs=PA sinkage=M]
                     [--radii R1 R2 ...] [--z-max M] [--points N] [--seed S]
"""

from __future__ import annotations

import argparse

from .._io import ensure_parent
from .._soil import DEFAULT_SOIL, load_soil
from .._validate import JaxsusError
from ..identification import (DEFAULT_BEVAMETER_NOISE, DEFAULT_N_POINTS, DEFAULT_PLATE_RADII,
                              DEFAULT_Z_MAX, BevameterNoise,
                              synthetic_plate_test, write_plate_test)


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


def run(args) -> int:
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
    write_plate_test(test, ensure_parent(args.out), comment=comment)
    print(f"wrote {args.out}: {test.n_readings} readings from {test.n_plates} plates "
          f"(soil {soil.name}, noise rel={noise.rel:g} abs={noise.abs_pa:g} Pa "
          f"sinkage={noise.sinkage_m:g} m, seed {args.seed})")
    return 0


def register(subparsers) -> None:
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
    q.add_argument("--out", required=True, metavar="FILE.csv",
                   help="CSV to write (a missing folder is created)")
    q.add_argument("--noise", nargs="+", default=None, metavar="SPEC",
                   help="'none', 'default' (rel=0.02 abs=1000 sinkage=2e-4), or key=value "
                        "pairs rel=FRACTION abs=PA sinkage=M (standard deviations; keys left "
                        "out are 0)")
    q.add_argument("--radii", nargs="+", type=float, default=list(DEFAULT_PLATE_RADII), metavar="R",
                   help="plate radii, m (at least 2 distinct)")
    q.add_argument("--z-max", type=float, default=DEFAULT_Z_MAX, help="deepest true sinkage, m")
    q.add_argument("--points", type=int, default=DEFAULT_N_POINTS, help="readings per plate")
    q.add_argument("--seed", type=int, default=0, help="noise seed")
    q.set_defaults(func=run)
