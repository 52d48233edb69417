"""`python -m jaxsus`: the same entry point as the `jaxsus` console script."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
