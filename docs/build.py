"""Assemble the documentation site's sources into .docs_build/ and build it (`make docs`).

The pages are docs/*.md as written, with two additions made here so that no number
is pasted by hand: a line `<!-- include: PATH -->` is replaced by the file at PATH
(a table an experiment or benchmark wrote, relative to the repository root), and
the figures of experiments/out/ and benchmarks/out/ (`figures/`) and the executed
notebooks (`notebooks/`) are copied in. Then `mkdocs build --strict` writes site/.

    python docs/build.py [--no-build]
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BUILD = ROOT / ".docs_build"
INCLUDE = re.compile(r"^<!-- include: (\S+) -->$", re.M)


def _include(text: str, page: Path) -> str:
    def one(m):
        path = ROOT / m.group(1)
        if not path.exists():
            raise SystemExit(f"{page.name}: the included file {m.group(1)} does not exist "
                             "(run the command that writes it)")
        return (f"*Generated: `{m.group(1)}`.*\n\n" + path.read_text().strip())
    return INCLUDE.sub(one, text)


def assemble() -> None:
    if BUILD.exists():
        shutil.rmtree(BUILD)
    BUILD.mkdir()
    for page in sorted((ROOT / "docs").glob("*.md")):
        (BUILD / page.name).write_text(_include(page.read_text(), page))
    fig = BUILD / "figures"
    fig.mkdir()
    for folder in ("experiments/out", "benchmarks/out"):
        for png in sorted((ROOT / folder).glob("*.png")):
            shutil.copy2(png, fig / png.name)
    nb = BUILD / "notebooks"
    nb.mkdir()
    for ipynb in sorted((ROOT / "notebooks").glob("*.ipynb")):
        shutil.copy2(ipynb, nb / ipynb.name)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--no-build", action="store_true", help="assemble only")
    args = p.parse_args(argv)
    subprocess.run([sys.executable, str(ROOT / "docs" / "make_api.py")], check=True)
    assemble()
    if args.no_build:
        return 0
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict"],
                          cwd=ROOT).returncode


if __name__ == "__main__":
    sys.exit(main())
