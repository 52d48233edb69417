"""Output files: one rule for every writer (library and CLI).

A missing parent folder is created (as `mkdir -p` would); the caller then
prints or returns the path written. An existing file is overwritten.
"""

from __future__ import annotations

import math
import os

from ._validate import JaxsusError


def json_safe(x):
    """`x` (nested dicts, lists, tuples) with every NaN or inf float as None: valid JSON,
    which has no NaN (`json.dumps` would write the non-standard `NaN`)."""
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def ensure_parent(path: str) -> str:
    """Create the folder that will hold `path` if it is missing; return `path`."""
    d = os.path.dirname(os.fspath(path))
    if d:
        try:
            os.makedirs(d, exist_ok=True)
        except OSError as e:
            raise JaxsusError(f"cannot create the folder {d} for {path}: {e.strerror}") from None
    return os.fspath(path)


def check_writable_dir(path: str, flag: str = "--out") -> str:
    """Fail now, before any work, if the folder `path` could not be created or written to
    (a file in the way, no permission); creates nothing. Returns `path`."""
    p = os.path.abspath(os.fspath(path))
    while not os.path.exists(p) and os.path.dirname(p) != p:
        p = os.path.dirname(p)  # the nearest folder that exists: the one written into
    if not os.path.isdir(p):
        raise JaxsusError(f"cannot write to {flag} {path}: {p} is not a folder")
    if not os.access(p, os.W_OK | os.X_OK):
        raise JaxsusError(f"cannot write to {flag} {path}: permission denied in {p}")
    return os.fspath(path)


def check_suffix(path: str, suffixes: tuple[str, ...], flag: str = "--out") -> str:
    """The lower-case extension of `path`, or a `JaxsusError` naming `flag` and the choices."""
    ext = os.path.splitext(os.fspath(path))[1].lower()
    if ext not in suffixes:
        raise JaxsusError(f"{flag} must end in {' or '.join(suffixes)}, got {path}")
    return ext
