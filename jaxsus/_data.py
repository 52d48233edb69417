"""Files shipped inside the package (jaxsus/data/), found wherever jaxsus is installed.

A path relative to the repository (`data/...`) exists only in a source checkout; an
installed wheel has its data next to its code, which `importlib.resources` finds.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

PLATE_TEST_EXAMPLE = "plate_test_example.csv"  # synthetic, made by make_plate_test_example.py
TUNED_VIC = "vic_tuned.json"  # `jaxsus tune` with its defaults (jaxsus/paper/report.py)


def data_path(name: str) -> Path:
    """The path of `name` in jaxsus/data/ (a real file: pip installs wheels unzipped)."""
    return Path(str(files("jaxsus") / "data" / name))
