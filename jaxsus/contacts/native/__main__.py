"""`python -m jaxsus.contacts.native build [--force]`: build the native contact kernel.

Run by `make install`. A failed build is recorded and reported, not an error (the
pure-JAX solver runs instead): the exit status is 0 unless `--strict`.
"""

from __future__ import annotations

import argparse
import sys

from . import build, status


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m jaxsus.contacts.native",
                                description="Build the optional native contact kernel.")
    p.add_argument("command", choices=["build", "status"])
    p.add_argument("--force", action="store_true", help="retry variants whose build failed")
    p.add_argument("--strict", action="store_true", help="exit 1 if no variant this CPU runs "
                   "could be built")
    args = p.parse_args(argv)
    if args.command == "build":
        for name, got in build(force=args.force).items():
            print(f"{name}: {got}")
    st = status()
    print(f"kernel: {st['variant']} ({st['path']})" if st["available"]
          else f"kernel not available: {st['reason']}; the pure-JAX solver runs")
    return 1 if args.strict and not st["available"] else 0


if __name__ == "__main__":
    sys.exit(main())
