"""Resumable checkpoints: the one atomic `.npz` writer, and the per-road metrics file that
`simulate_batches` and `montecarlo` share (fingerprint, save, resume).

`write_npz` is the only way a checkpoint reaches the disk (also `tuning.tune`'s): a
temporary file in the same folder, flushed, fsynced and renamed over the old one, so a
killed run never leaves a torn file.
"""

from __future__ import annotations

import hashlib
import os
import sys
import tempfile
from pathlib import Path

import jax
import numpy as np

from ._io import ensure_parent
from ._metrics import METRIC_NAMES
from ._validate import JaxsusError

CHECKPOINT_VERSION = 3  # 2: the ISO 2631-1 comfort metrics added; 3: the range metrics


def write_npz(path: str, **arrays) -> None:
    """`np.savez(path, **arrays)`, atomically: a reader sees the old file or the new one."""
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)), suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:  # a file object: numpy adds no ".npz" to the name
            np.savez(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)  # atomic: an interrupted write never leaves a torn checkpoint
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def _source_digest() -> bytes:
    """The jaxsus sources: a checkpoint written by other code is not resumed. The native
    kernel's C++ source too (its build flags are in a .py file)."""
    h = hashlib.blake2b(digest_size=16)
    root = Path(__file__).parent
    for f in sorted([*root.rglob("*.py"), *root.rglob("*.cc")]):
        h.update(f.read_bytes())
    return h.digest()


def fingerprint(model, roads: np.ndarray, names=METRIC_NAMES) -> str:
    """Digest of everything the results depend on: model (values and structure), roads, code,
    and the metrics computed (all: the digest of earlier versions)."""
    h = hashlib.blake2b(digest_size=16)
    h.update(_source_digest())
    h.update(str(bool(jax.config.jax_enable_x64)).encode())
    leaves, treedef = jax.tree.flatten(model)
    h.update(str(treedef).encode())
    for x in leaves:
        a = np.asarray(x)
        h.update(str((a.dtype, a.shape)).encode())
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(str((roads.dtype, roads.shape, CHECKPOINT_VERSION)).encode())
    h.update(np.ascontiguousarray(roads))
    if tuple(names) != METRIC_NAMES:
        h.update(",".join(names).encode())
    return h.hexdigest()


def save(path: str, fp: str, done: int, out: dict) -> None:
    """The per-road metrics `out` of the first `done` runs, with fingerprint `fp`."""
    if jax.process_index() != 0:  # several hosts, one file: process 0 writes it
        return
    write_npz(path, fingerprint=np.asarray(fp), done=np.asarray(done), **out)


def _load(path: str, fp: str, n_roads: int, names=METRIC_NAMES, shapes=None
          ) -> tuple[int, dict]:
    try:
        # our own handle: np.load leaks the one it opens when the file is not a zip
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:
            got, done = str(z["fingerprint"]), int(z["done"])
            # Another run's file (e.g. from before a metric was added) may lack some metrics:
            # that is "another run", not "unreadable".
            out = ({k: np.array(z[k]) for k in names} if got == fp
                   and all(k in z.files for k in names) else None)
    except Exception as e:  # noqa: BLE001 - numpy raises many types for a bad file
        raise JaxsusError(f"checkpoint {path} could not be read ({e}); delete it to start "
                          "over") from None
    shapes = shapes or {}
    if out is None or any(v.shape != (n_roads,) + shapes.get(k, ()) for k, v in out.items()):
        raise JaxsusError(f"checkpoint {path} belongs to another run (different model, roads "
                          "or jaxsus version); delete it or choose another checkpoint path")
    return done, out


def resume_or_start(checkpoint, fp, n: int, dtype, progress: bool, what: str = "roads",
                    names=METRIC_NAMES, shapes=None):
    """`(done, per-road arrays of the metrics `names`)`: from `checkpoint` (fingerprint `fp`)
    if it exists, else nothing done and NaN arrays of length `n` (the checkpoint's folder
    created). `shapes`: name -> one road's value's shape (default (): a number; the half
    car's per-corner metrics (2,))."""
    shapes = shapes or {}
    if checkpoint and os.path.exists(checkpoint):
        done, out = _load(checkpoint, fp, n, names, shapes)
        if progress:
            print(f"resuming from {checkpoint}: {done}/{n} {what} already done",
                  file=sys.stderr, flush=True)
        return done, out
    if checkpoint:
        ensure_parent(checkpoint)
    return 0, {k: np.full((n,) + shapes.get(k, ()), np.nan, dtype) for k in names}
