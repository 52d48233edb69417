"""Generate jaxsus/data/plate_test_example.csv, the shipped example plate-sinkage data set.

A synthetic Bevameter test (jaxsus.synthetic_plate_test) of the simulator's default
soil, sandy loam 15 % moisture (Wong Table 2.3: n = 0.7, k_c = 5.27 kN/m^(n+1),
k_phi = 1515.04 kN/m^(n+2)), two circular plates of radius 50 mm and 100 mm, 20
readings each at true sinkages 2.5 ... 50 mm, with the default noise model
jaxsus.DEFAULT_BEVAMETER_NOISE (2 % relative + 1 kPa absolute pressure noise, 0.2 mm sinkage
sensor noise) and seed 0.

    python jaxsus/data/make_plate_test_example.py     # rewrites jaxsus/data/plate_test_example.csv
    python jaxsus/data/make_plate_test_example.py --out X.csv

Kept out of the wheel (pyproject.toml): it is how the shipped file was made, not an API.
"""

import argparse
import os

import jax

jax.config.update("jax_enable_x64", True)  # the shipped data were drawn in float64

import jaxsus  # noqa: E402

SOIL = "sandy_loam_15"
RADII = (0.05, 0.10)  # m
Z_MAX = 0.05  # m
POINTS = 20  # readings per plate
SEED = 0


def make(out: str) -> jaxsus.PlateTest:
    soil = jaxsus.get_soil(SOIL)
    noise = jaxsus.DEFAULT_BEVAMETER_NOISE
    test = jaxsus.synthetic_plate_test(soil, RADII, z_max=Z_MAX, n_points=POINTS,
                                       noise=noise, seed=SEED)
    comment = (
        "jaxsus example plate-sinkage (Bevameter) test: SYNTHETIC data, made by "
        "jaxsus/data/make_plate_test_example.py\n"
        f"soil {SOIL}: n = {float(soil.n):g}, k_c = {float(soil.k_c):g} N/m^(n+1), "
        f"k_phi = {float(soil.k_phi):g} N/m^(n+2)\n"
        f"plate radii {RADII[0]:g} m and {RADII[1]:g} m, {POINTS} true sinkages "
        f"{Z_MAX / POINTS:g}..{Z_MAX:g} m per plate\n"
        f"noise: sigma_meas = sigma (1 + N(0, {noise.rel:g}^2)) + N(0, ({noise.abs_pa:g} Pa)^2), "
        f"z_meas = z + N(0, ({noise.sinkage_m:g} m)^2); seed {SEED}; "
        f"{test.meta['dropped']} reading(s) dropped"
    )
    jaxsus.write_plate_test(test, out, comment=comment)
    return test


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                                  "plate_test_example.csv"))
    a = ap.parse_args()
    t = make(a.out)
    print(f"wrote {a.out}: {t.n_readings} readings, {t.n_plates} plates")
