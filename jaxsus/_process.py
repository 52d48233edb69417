"""Process-wide JAX settings, changed only when asked: `configure` and `use_host_devices`.

Importing jaxsus changes nothing outside it: not JAX's precision, not `XLA_FLAGS`.
These functions are for a program's entry point (the `jaxsus` CLI calls `configure()`
first; scripts and notebooks do the same), because each setting acts on the whole
process, the user's other JAX code included:

- float64 (`jax_enable_x64`): jaxsus follows its inputs' dtype, so without it every
  run is float32 (a float64 numpy road is then converted, with one warning);
- one XLA CPU device per core, so batches shard across cores;
- one XLA CPU option, `--xla_cpu_copy_insertion_use_region_analysis=true`: XLA's more
  precise alias analysis, which lets the simulation's loop body copy 9 buffers per period
  instead of 21 (the forward runs 1.04-1.07 x faster; results bit-identical,
  tests/test_process.py).

XLA reads `XLA_FLAGS` once, when its backend starts: the last two only act when called
before the first computation, and never override what the user's `XLA_FLAGS` says.
"""

from __future__ import annotations

import math
import mmap
import os
from pathlib import Path

import jax

from ._validate import JaxsusError

XLA_OPTIONS = {"xla_cpu_copy_insertion_use_region_analysis": "true"}


def backend_started() -> bool:
    """Has JAX started its backends (after which `XLA_FLAGS` is no longer read)?"""
    try:
        # No public API says this; a private one moving must not break jaxsus, so any
        # failure reads as "started" and nothing is changed.
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except Exception:  # noqa: BLE001
        return True


def available_cpus() -> int:
    """The CPUs this process may run on: its affinity mask, capped by a cgroup CPU quota
    (a container's limit), at least 1. `os.cpu_count()` counts the whole machine."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        n = os.cpu_count() or 1
    try:  # cgroup v2: "max 100000" (no limit) or "200000 100000" (2 CPUs)
        quota, period = Path("/sys/fs/cgroup/cpu.max").read_text().split()[:2]
        if quota != "max":
            n = min(n, max(1, math.ceil(int(quota) / int(period))))
    except (OSError, ValueError):
        pass
    return max(1, n)


def use_host_devices(n: int | None = None) -> int:
    """Split the CPU into `n` XLA devices (default: the CPUs this process may use) so batches
    shard across cores.

    Must run before JAX first touches a device (before any computation); afterwards it
    changes nothing and returns the current device count. Equivalent to setting
    `XLA_FLAGS=--xla_force_host_platform_device_count=n` before starting Python; an
    `XLA_FLAGS` that already sets a count wins. Returns the device count in effect.
    """
    n = available_cpus() if n is None else int(n)
    if n < 1:
        raise JaxsusError(f"n must be >= 1, got {n}")
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags and not backend_started():
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()
    return n if not backend_started() else jax.local_device_count()


def _jaxlib_knows(name: str) -> bool:
    """Is `name` a flag of the installed jaxlib? Searches its shared libraries for the name.

    XLA aborts the whole process on an unknown flag in `XLA_FLAGS`, so a flag is only set
    when the installed jaxlib names it (a memory-mapped search, about 10 ms)."""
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


def use_xla_options() -> list[str]:
    """Add `XLA_OPTIONS` to `XLA_FLAGS` (see the module docstring); returns those added.

    Nothing is added once the backend has started, for a flag the user's `XLA_FLAGS`
    already names, or one the installed jaxlib does not know."""
    if backend_started():
        return []
    current = os.environ.get("XLA_FLAGS", "")
    added = [f"--{name}={value}" for name, value in XLA_OPTIONS.items()
             if name not in current and _jaxlib_knows(name)]
    if added:
        os.environ["XLA_FLAGS"] = " ".join([current, *added]).strip()
    return added


def configure(*, float64: bool = True, host_devices: int | str | None = "all",
              xla_options: bool = True) -> dict:
    """Set up this process for jaxsus, as the `jaxsus` CLI does: call it first, before any
    computation.

    **Arguments:**
    - `float64`: turn on JAX's float64 (`jax_enable_x64`), for the whole process. jaxsus
      checks its physics in float64; without it every run is float32.
    - `host_devices`: "all" (default): one XLA CPU device per CPU this process may use;
      an int: that many; None: leave the device count alone.
    - `xla_options`: add jaxsus's XLA CPU option (module docstring) to `XLA_FLAGS`.

    **Returns:** `{"float64": bool, "host_devices": int or None, "xla_flags_added": [...]}`,
    what is in effect. Devices and XLA options only act before JAX's backend starts.
    """
    if host_devices not in ("all", None) and not (
            isinstance(host_devices, int) and not isinstance(host_devices, bool)
            and host_devices >= 1):
        raise JaxsusError(f'host_devices must be "all", None or an integer >= 1, '
                          f"got {host_devices!r}")
    if float64:
        jax.config.update("jax_enable_x64", True)
    added = use_xla_options() if xla_options else []
    n = None
    if host_devices is not None:
        n = use_host_devices(None if host_devices == "all" else host_devices)
    return {"float64": bool(jax.config.jax_enable_x64), "host_devices": n,
            "xla_flags_added": added}
