"""Plate-sinkage (Bevameter) test data: the `PlateTest` type and its CSV format.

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
"""

from __future__ import annotations

import csv
import dataclasses
from collections.abc import Sequence

import numpy as np

from .._data import PLATE_TEST_EXAMPLE, data_path
from .._io import ensure_parent
from .._validate import JaxsusError

#: Required CSV columns (SI units: m, m, Pa).
PLATE_TEST_COLUMNS = ("plate_radius_m", "sinkage_m", "pressure_pa")
_UNITS = {"plate_radius_m": "m", "sinkage_m": "m", "pressure_pa": "Pa"}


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


def example_plate_test_path() -> str:
    """The path of the shipped example plate test (`jaxsus/data/plate_test_example.csv`,
    installed with the package): synthetic readings of sandy_loam_15 on plates of radius
    50 and 100 mm (docs/identification.md), for `read_plate_test`."""
    return str(data_path(PLATE_TEST_EXAMPLE))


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

    `comment` (may span lines) is written first as `#` lines, e.g. provenance. A missing
    parent folder is created (the output rule of every jaxsus writer, `jaxsus._io`).
    """
    lines = [f"# {ln}\n" for ln in (comment or "").splitlines()]
    lines.append(",".join(PLATE_TEST_COLUMNS) + "\n")
    lines += [f"{float(b)!r},{float(z)!r},{float(s)!r}\n"
              for b, z, s in zip(test.radius, test.sinkage, test.pressure)]
    try:
        with open(ensure_parent(path), "w", newline="") as fh:
            fh.writelines(lines)
    except OSError as e:
        raise JaxsusError(f"cannot write plate test {path}: {e.strerror or e}") from None
