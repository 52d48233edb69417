"""Plate-sinkage (Bevameter) test data: the CSV format, its checks, and a synthetic Bevameter.

A plate test is a set of readings (plate radius b, sinkage z, pressure sigma),
one row per reading, from at least two circular plates of different radius
(paper section 2, Fig. 2). In the Bekker law sigma = (k_c/b + k_phi) z^n the
size b of a circular plate is its RADIUS.

CSV layout (SI units, one header row, any column order, extra columns
ignored, blank lines and lines starting with `#` skipped):

    plate_radius_m,sinkage_m,pressure_pa
    0.05,0.0025,40412.3
    ...

Rows with the same `plate_radius_m` value form one plate.

The synthetic Bevameter (`synthetic_plate_test`) pushes each plate to a grid
of true sinkages z_i and records, with the noise model of `BevameterNoise`,

    z_meas     = z_i + e_z,                      e_z ~ N(0, sinkage_m^2)
    sigma_meas = sigma_i (1 + e_r) + e_a,        e_r ~ N(0, rel^2),  e_a ~ N(0, abs_pa^2)

with sigma_i = (k_c/b + k_phi) z_i^n the soil's true pressure and every e
independent. Readings whose recorded sinkage or pressure is not positive
cannot enter a log fit and are dropped (their count is in `meta`).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
from collections.abc import Sequence

import numpy as np

from ._soil import Soil
from ._validate import JaxsusError

__all__ = [
    "PLATE_TEST_COLUMNS",
    "PlateTest",
    "read_plate_test",
    "write_plate_test",
    "BevameterNoise",
    "DEFAULT_BEVAMETER_NOISE",
    "DEFAULT_PLATE_RADII",
    "synthetic_plate_test",
]

#: Required CSV columns (SI units: m, m, Pa).
PLATE_TEST_COLUMNS = ("plate_radius_m", "sinkage_m", "pressure_pa")
_UNITS = {"plate_radius_m": "m", "sinkage_m": "m", "pressure_pa": "Pa"}

#: Default plate radii of the synthetic Bevameter, m (two plates, as in the paper).
DEFAULT_PLATE_RADII = (0.05, 0.10)


def _check_column(col: str, values: np.ndarray, labels: Sequence[str] | None) -> None:
    """Finite and > 0, else a JaxsusError naming the column, the row and the valid range."""
    unit = _UNITS[col]

    def first(bad):
        i = int(np.argmax(bad))
        return i, (labels[i] if labels is not None else f"reading {i}")

    bad = ~np.isfinite(values)
    if bad.any():
        i, where = first(bad)
        raise JaxsusError(
            f"column {col}: {values[i]!r} at {where}; values must be finite numbers "
            f"in (0, inf) {unit}"
        )
    bad = values <= 0
    if bad.any():
        i, where = first(bad)
        raise JaxsusError(
            f"column {col} must be in (0, inf) {unit}, got {values[i]:g} {unit} at {where} "
            f"({int(bad.sum())} non-positive value(s) in all)"
        )


@dataclasses.dataclass(frozen=True, eq=False)
class PlateTest:
    """Readings of a plate-sinkage test (SI units), validated at construction.

    **Fields:**
    - `radius`: plate radius b of each reading, m, shape (N,), > 0.
    - `sinkage`: plate sinkage z, m, shape (N,), > 0.
    - `pressure`: plate pressure sigma = load / plate area, Pa, shape (N,), > 0.
    - `source`: where the data came from (a path or a description).
    - `meta`: free-form provenance (the synthetic Bevameter stores soil, noise and seed).
    - `labels`: optional per-reading labels used in error messages (`read_plate_test`
      passes "line K of FILE").

    At least two distinct radii are needed (k_c and k_phi are separated only by
    the plate-size dependence), and each plate needs two distinct sinkages.
    Construction raises `JaxsusError` otherwise, naming the column and range.
    """

    radius: np.ndarray
    sinkage: np.ndarray
    pressure: np.ndarray
    source: str = "memory"
    meta: dict = dataclasses.field(default_factory=dict)
    labels: tuple | None = dataclasses.field(default=None, repr=False)

    def __post_init__(self):
        arrays = {}
        for col, field in zip(PLATE_TEST_COLUMNS, ("radius", "sinkage", "pressure")):
            try:
                a = np.asarray(getattr(self, field), dtype=np.float64).ravel()
            except (TypeError, ValueError):
                raise JaxsusError(f"column {col} must hold numbers ({_UNITS[col]})") from None
            arrays[col] = a
            object.__setattr__(self, field, a)
        sizes = {len(a) for a in arrays.values()}
        if len(sizes) != 1:
            raise JaxsusError(
                "columns plate_radius_m, sinkage_m and pressure_pa must have the same length, "
                f"got {', '.join(str(len(a)) for a in arrays.values())}"
            )
        if len(self.radius) == 0:
            raise JaxsusError(
                f"plate test from {self.source} has no readings; need rows of "
                f"{', '.join(PLATE_TEST_COLUMNS)} from at least 2 plate radii"
            )
        labels = self.labels
        for col, a in arrays.items():
            _check_column(col, a, labels)
        radii = np.unique(self.radius)
        if len(radii) < 2:
            raise JaxsusError(
                f"column plate_radius_m: need at least 2 distinct plate radii, got {len(radii)} "
                f"({', '.join(f'{r:g} m' for r in radii)}); k_c and k_phi are separated only by "
                "testing plates of different size"
            )
        for r in radii:
            zs = self.sinkage[self.radius == r]
            if len(np.unique(zs)) < 2:
                raise JaxsusError(
                    f"plate of radius {r:g} m has {len(zs)} reading(s) with "
                    f"{len(np.unique(zs))} distinct sinkage(s); column sinkage_m needs at "
                    "least 2 distinct values per plate to fit the exponent n"
                )

    # --- plate bookkeeping -------------------------------------------------
    @property
    def plate_radii(self) -> np.ndarray:
        """Distinct plate radii, m, ascending, shape (P,)."""
        return np.unique(self.radius)

    @property
    def plate_index(self) -> np.ndarray:
        """Index into `plate_radii` of each reading, shape (N,)."""
        return np.searchsorted(self.plate_radii, self.radius)

    @property
    def n_plates(self) -> int:
        return len(self.plate_radii)

    @property
    def n_readings(self) -> int:
        return len(self.radius)

    def plate(self, j: int) -> tuple[np.ndarray, np.ndarray]:
        """(sinkage m, pressure Pa) of plate j (radius `plate_radii[j]`)."""
        sel = self.plate_index == j
        return self.sinkage[sel], self.pressure[sel]

    def to_csv(self, path: str, comment: str | None = None) -> None:
        """Write the readings to `path` (see `write_plate_test`)."""
        write_plate_test(self, path, comment=comment)


def read_plate_test(path: str) -> PlateTest:
    """Read a plate-test CSV (columns `plate_radius_m, sinkage_m, pressure_pa`, SI units).

    Blank lines and lines starting with `#` are skipped; the first other line is
    the header. Raises `JaxsusError` for a missing file or column, a non-number,
    NaN/inf, a non-positive sinkage, pressure or radius, fewer than two plate
    radii, or a plate with fewer than two distinct sinkages; the message names
    the column, the line and the valid range.
    """
    try:
        fh = open(path, newline="", encoding="utf-8-sig")  # tolerate a spreadsheet BOM
    except FileNotFoundError:
        raise JaxsusError(f"plate-test file not found: {path}") from None
    except IsADirectoryError:
        raise JaxsusError(f"plate-test path is a directory, not a CSV file: {path}") from None
    with fh:
        try:
            lines = [(i + 1, ln) for i, ln in enumerate(fh)
                     if ln.strip() and not ln.lstrip().startswith("#")]
        except UnicodeDecodeError as e:
            raise JaxsusError(f"plate-test file {path} is not a text CSV file: {e}") from None
    if not lines:
        raise JaxsusError(
            f"plate-test file {path} is empty; expected a header row "
            f"{','.join(PLATE_TEST_COLUMNS)} and one row per reading"
        )
    rows = list(csv.reader([ln for _, ln in lines]))
    header = [h.strip() for h in rows[0]]
    missing = [c for c in PLATE_TEST_COLUMNS if c not in header]
    if missing:
        raise JaxsusError(
            f"plate-test file {path} lacks column(s) {', '.join(missing)}; the header row must "
            f"name {', '.join(PLATE_TEST_COLUMNS)} (SI units: m, m, Pa), got "
            f"{', '.join(header) if any(header) else '(empty header)'}"
        )
    cols = {c: header.index(c) for c in PLATE_TEST_COLUMNS}
    data = {c: [] for c in PLATE_TEST_COLUMNS}
    labels = []
    for (lineno, _), row in zip(lines[1:], rows[1:]):
        if len(row) < len(header):
            raise JaxsusError(
                f"plate-test file {path}, line {lineno}: {len(row)} field(s), the header has "
                f"{len(header)}"
            )
        for c, k in cols.items():
            s = row[k].strip()
            try:
                data[c].append(float(s))
            except ValueError:
                raise JaxsusError(
                    f"plate-test file {path}, line {lineno}: column {c}: {s!r} is not a number "
                    f"(expected a value in (0, inf) {_UNITS[c]})"
                ) from None
        labels.append(f"line {lineno} of {path}")
    return PlateTest(radius=data["plate_radius_m"], sinkage=data["sinkage_m"],
                     pressure=data["pressure_pa"], source=path, labels=tuple(labels))


def write_plate_test(test: PlateTest, path: str, comment: str | None = None) -> None:
    """Write `test` as a plate-test CSV (shortest round-trip digits: reading it back is exact).

    `comment` (may span lines) is written first as `#` lines, e.g. provenance.
    """
    d = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(d):
        raise JaxsusError(f"output directory does not exist: {d}")
    with open(path, "w", newline="") as fh:
        if comment:
            for ln in comment.splitlines():
                fh.write(f"# {ln}\n")
        fh.write(",".join(PLATE_TEST_COLUMNS) + "\n")
        for b, z, s in zip(test.radius, test.sinkage, test.pressure):
            fh.write(f"{float(b)!r},{float(z)!r},{float(s)!r}\n")


@dataclasses.dataclass(frozen=True)
class BevameterNoise:
    """Noise model of the synthetic Bevameter (standard deviations, all >= 0).

    **Fields:**
    - `rel`: relative pressure noise, fraction of the true pressure (load-cell gain
      error, soil heterogeneity). sigma_meas = sigma (1 + e_r) + e_a.
    - `abs_pa`: absolute pressure noise, Pa (load-cell offset / resolution noise).
    - `sinkage_m`: sinkage sensor noise, m (the recorded z is z_true + e_z).
    """

    rel: float = 0.0
    abs_pa: float = 0.0
    sinkage_m: float = 0.0

    def __post_init__(self):
        for name, unit in (("rel", "(fraction)"), ("abs_pa", "Pa"), ("sinkage_m", "m")):
            v = getattr(self, name)
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise JaxsusError(f"noise {name} must be a number in [0, inf) {unit}") from None
            if not math.isfinite(v) or v < 0:
                raise JaxsusError(f"noise {name} must be in [0, inf) {unit}, got {v:g}")
            object.__setattr__(self, name, v)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


#: Default synthetic noise: 2 % relative + 1 kPa absolute pressure noise, 0.2 mm sinkage noise.
DEFAULT_BEVAMETER_NOISE = BevameterNoise(rel=0.02, abs_pa=1000.0, sinkage_m=2e-4)


def _sinkage_grid(z_min, z_max, n_points) -> np.ndarray:
    if n_points is None or int(n_points) != n_points or n_points < 2:
        raise JaxsusError(f"n_points must be an integer in [2, inf), got {n_points!r}")
    n_points = int(n_points)
    if not (math.isfinite(z_max) and z_max > 0):
        raise JaxsusError(f"z_max must be in (0, inf) m, got {z_max:g} m")
    if z_min is None:
        z_min = z_max / n_points
    if not (math.isfinite(z_min) and 0 < z_min < z_max):
        raise JaxsusError(f"z_min must be in (0, z_max = {z_max:g}) m, got {z_min:g} m")
    return np.linspace(z_min, z_max, n_points)


def _check_radii(radii) -> np.ndarray:
    try:
        r = np.asarray(radii, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise JaxsusError("radii must be numbers, m") from None
    if not np.all(np.isfinite(r)) or np.any(r <= 0):
        raise JaxsusError(f"radii must be in (0, inf) m, got {r.tolist()}")
    if len(np.unique(r)) < 2 or len(np.unique(r)) != len(r):
        raise JaxsusError(f"radii must hold at least 2 distinct plate radii (m), got {r.tolist()}")
    return r


def _soil_floats(soil: Soil) -> tuple[float, float, float]:
    if not isinstance(soil, Soil):
        raise JaxsusError(f"soil must be a jaxsus.Soil, got {type(soil).__name__}")
    return float(soil.n), float(soil.k_c), float(soil.k_phi)


def synthetic_plate_test(
    soil: Soil,
    radii: Sequence[float] = DEFAULT_PLATE_RADII,
    *,
    z_max: float = 0.05,
    n_points: int = 20,
    z_min: float | None = None,
    noise: BevameterNoise = BevameterNoise(),
    seed: int | Sequence[int] = 0,
) -> PlateTest:
    """A synthetic Bevameter plate test of a known soil.

    Each plate of radius b in `radii` (m) is read at the `n_points` true sinkages
    `linspace(z_min, z_max, n_points)` (m; `z_min` defaults to z_max/n_points),
    true pressure sigma = (k_c/b + k_phi) z^n (Pa), and the recorded values get
    the noise of `noise` (module docstring). Readings with a recorded sinkage or
    pressure <= 0 are dropped and counted in `meta["dropped"]`.

    `seed` is an int or a sequence of ints for `numpy.random.default_rng`: replicate
    r of a study can use `seed=(base, r)`, the same whatever the number of replicates.
    Noise-free (`noise=BevameterNoise()`, the default) the data lie exactly on the law.
    """
    n, k_c, k_phi = _soil_floats(soil)
    r = _check_radii(radii)
    z = _sinkage_grid(float(z_min) if z_min is not None else None, float(z_max), n_points)
    if not isinstance(noise, BevameterNoise):
        raise JaxsusError(f"noise must be a BevameterNoise, got {type(noise).__name__}")
    rng = np.random.default_rng(seed)
    P, M = len(r), len(z)
    b = np.repeat(r, M)
    zt = np.tile(z, P)
    sig = (k_c / b + k_phi) * zt ** n
    # Draw order is fixed (sinkage, relative, absolute), whatever the noise levels.
    e_z = rng.standard_normal(P * M) * noise.sinkage_m
    e_r = rng.standard_normal(P * M) * noise.rel
    e_a = rng.standard_normal(P * M) * noise.abs_pa
    zm = zt + e_z
    sm = sig * (1.0 + e_r) + e_a
    keep = (zm > 0) & (sm > 0)
    meta = {
        "generator": "jaxsus.synthetic_plate_test",
        "soil": soil.to_dict(),
        "radii_m": r.tolist(),
        "z_min_m": float(z[0]),
        "z_max_m": float(z[-1]),
        "n_points": int(M),
        "noise": noise.as_dict(),
        "seed": seed if isinstance(seed, int) else list(seed),
        "dropped": int((~keep).sum()),
    }
    return PlateTest(radius=b[keep], sinkage=zm[keep], pressure=sm[keep],
                     source=f"synthetic Bevameter ({soil.name})", meta=meta)
