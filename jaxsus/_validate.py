"""Construction-time checks shared by every parameter pytree.

Checks run only on concrete values: inside `jit`/`vmap`/`grad` the leaves are
tracers and equinox rebuilds modules without calling `__init__`, so a check
that needs a number simply does not run there (run-time problems are reported
by the simulator instead).
"""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np


class JaxsusError(ValueError):
    """A bad parameter or input. Subclasses `ValueError` so callers may catch either."""


def is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


FLOAT32_MESSAGE = ("float64 roads run in float32: JAX's float64 is off (call jaxsus.configure() "
                   "or jax.config.update('jax_enable_x64', True) before any computation)")


def float_roads(roads):
    """Road elevations as numpy or a JAX array of a floating dtype (integers become the
    default float). Numpy roads are checked for NaN and inf here, on the host, where it
    is cheap; JAX arrays stay where they are (the run's finite check covers them)."""
    if not isinstance(roads, jax.Array):
        roads = np.asarray(roads)
    if not jnp.issubdtype(roads.dtype, jnp.floating):
        roads = roads.astype(jnp.result_type(float))
    if roads.dtype == np.float64 and not jax.config.jax_enable_x64:
        # JAX would convert them silently: say which precision runs, and how to get float64.
        warn(FLOAT32_MESSAGE)
        roads = roads.astype(np.float32)
    if isinstance(roads, np.ndarray) and not np.all(np.isfinite(roads)):
        raise JaxsusError("roads contain NaN or inf")
    return roads


def check_roads(roads, *, batch: bool = False):
    """`float_roads`, in the shape every entry point takes: one road `(n_steps,)` or a batch
    `(n_roads, n_steps)`, at least one sample per road. With `batch` a single road comes
    back as a batch of one, `(1, n_steps)`."""
    roads = float_roads(roads)
    if batch and roads.ndim == 1:
        roads = roads[None, :]
    if roads.ndim not in (1, 2):
        raise JaxsusError(f"roads must have shape (n_steps,) or (n_roads, n_steps), "
                          f"got {roads.shape}")
    if roads.shape[-1] < 1:
        raise JaxsusError("roads must hold at least one sample per road")
    return roads


def _as_float(name: str, value) -> float | None:
    if not is_concrete(value):
        return None
    arr = np.asarray(value)
    if arr.shape != ():
        # Batched parameter sets (vmap over vehicles, say) are checked elementwise.
        if not np.all(np.isfinite(arr)):
            raise JaxsusError(f"{name} must be finite, got {value!r}")
        return None
    v = float(arr)
    if not math.isfinite(v):
        raise JaxsusError(f"{name} must be a finite number, got {v!r}")
    return v


def check_range(name: str, value, lo: float = -math.inf, hi: float = math.inf,
                *, lo_open: bool = True, hi_open: bool = True, unit: str = "") -> None:
    """Raise `JaxsusError` unless lo < value < hi (bounds open or closed as asked)."""
    if is_concrete(value) and np.asarray(value).shape != ():
        arr = np.asarray(value)
        for v in arr.ravel():
            check_range(name, float(v), lo, hi, lo_open=lo_open, hi_open=hi_open, unit=unit)
        return
    v = _as_float(name, value)
    if v is None:
        return
    ok_lo = v > lo if lo_open else v >= lo
    ok_hi = v < hi if hi_open else v <= hi
    if not (ok_lo and ok_hi):
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        u = f" {unit}" if unit else ""
        raise JaxsusError(
            f"{name} must be in {lb}{_fmt(lo)}, {_fmt(hi)}{rb}{u}, got {v:g}{u}"
        )


def check_positive(name: str, value, unit: str = "") -> None:
    check_range(name, value, 0.0, math.inf, unit=unit)


def check_nonnegative(name: str, value, unit: str = "") -> None:
    check_range(name, value, 0.0, math.inf, lo_open=False, unit=unit)


def _fmt(x: float) -> str:
    if x == math.inf:
        return "inf"
    if x == -math.inf:
        return "-inf"
    return f"{x:g}"


def read_json(path: str, what: str) -> dict:
    """A JSON object from `path`; `JaxsusError` naming `what` if missing or malformed."""
    try:
        with open(path) as fh:
            d = json.load(fh)
    except FileNotFoundError:
        raise JaxsusError(f"{what} not found: {path}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise JaxsusError(f"{what} {path} is not valid JSON: {e}") from None
    if not isinstance(d, dict):
        raise JaxsusError(f"{what} {path} must hold a JSON object")
    return d


def _internal_dirs() -> tuple[str, ...]:
    import os

    import equinox

    dirs = [os.path.dirname(os.path.abspath(__file__))]
    for mod in (equinox, jax):
        dirs.append(os.path.dirname(os.path.abspath(mod.__file__)))
    return tuple(d + os.sep for d in dirs)


def warn(message: str, category=RuntimeWarning) -> None:
    """`warnings.warn` pointing at the user's line: the first frame outside jaxsus, equinox
    and jax (a parameter check runs several frames deep inside equinox's `__init__`)."""
    import sys
    import warnings

    skip = _internal_dirs()

    def internal(frame) -> bool:
        name = frame.f_code.co_filename
        if name.startswith("<"):  # generated code (dataclass __init__): judge by its module
            return frame.f_globals.get("__name__", "").split(".")[0] in ("jaxsus", "equinox", "jax")
        return name.startswith(skip)

    level, frame = 2, sys._getframe(1)
    while frame is not None and internal(frame):
        frame, level = frame.f_back, level + 1
    warnings.warn(message, category, stacklevel=level)
