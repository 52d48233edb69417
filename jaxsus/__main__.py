"""`python -m jaxsus`: the same entry point as the `jaxsus` console script."""

import sys

from .cli import main

sys.exit(main())
