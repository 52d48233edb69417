"""The XLA option jaxsus turns on when it is imported, before JAX's backend starts.

`--xla_cpu_copy_insertion_use_region_analysis=true` makes XLA's CPU compiler use
its more precise alias analysis when it decides which loop-carried buffers need a
copy. The simulation's loop body then copies 9 buffers per period instead of 21
(5 instead of 9 with `CORE_METRICS`), and the forward runs 1.04-1.07 x faster on CPU
(in-process A/B; the gradient is unchanged). The arithmetic is unchanged, and so
are the results, bit for bit (tests/test_xla_flags.py, docs/performance.md).

The flag is added to `XLA_FLAGS` only when:
- the backend has not started yet (XLA reads `XLA_FLAGS` once, when it starts);
- the user's `XLA_FLAGS` does not already name it (theirs wins);
- `JAXSUS_NO_XLA_FLAGS` is not `1`;
- the installed jaxlib knows the flag. XLA aborts the whole process on an
  unknown flag in `XLA_FLAGS`, so the flag's name is looked up in jaxlib's
  libraries first (a memory-mapped search, about 10 ms).
"""

from __future__ import annotations

import mmap
import os
from pathlib import Path

from ._sharding import _backend_started

FLAGS = {"xla_cpu_copy_insertion_use_region_analysis": "true"}
OPT_OUT = "JAXSUS_NO_XLA_FLAGS"


def _jaxlib_knows(name: str) -> bool:
    """Is `name` a flag of the installed jaxlib? Searches its shared libraries for the name."""
    try:
        import jaxlib

        libs = sorted(Path(jaxlib.__file__).parent.rglob("*.so"))
    except Exception:  # noqa: BLE001 - no jaxlib to search: do not risk an unknown flag
        return False
    needle = name.encode()
    for path in libs:
        try:
            with open(path, "rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as m:
                if m.find(needle) >= 0:
                    return True
        except (OSError, ValueError):  # unreadable or empty file
            continue
    return False


def apply_xla_flags() -> list[str]:
    """Add `FLAGS` to `XLA_FLAGS` where allowed (see the module docstring); returns those added."""
    if os.environ.get(OPT_OUT, "") == "1" or _backend_started():
        return []
    current = os.environ.get("XLA_FLAGS", "")
    added = [f"--{name}={value}" for name, value in FLAGS.items()
             if name not in current and _jaxlib_knows(name)]
    if added:
        os.environ["XLA_FLAGS"] = " ".join([current, *added]).strip()
    return added


ADDED = apply_xla_flags()  # on import (jaxsus/__init__.py imports this module first)
