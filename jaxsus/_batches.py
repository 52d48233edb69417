"""Long runs: many roads in fixed-size batches, with a progress bar and a resumable checkpoint.

`simulate_batches` calls `simulate` (sharded over all local devices) on one
batch of roads at a time. Every batch has the same shape (the last is padded
with copies of its last road, then trimmed), so the whole run compiles once.
With `checkpoint=path` the metrics computed so far are written after every
batch; calling again with the same model and roads continues where the last
call stopped (the batch size may change in between, e.g. after running out of
memory).
"""

from __future__ import annotations

import hashlib
import os
import sys
import tempfile
import warnings
from pathlib import Path

import jax
import numpy as np

from ._io import ensure_parent
from ._metrics import METRIC_NAMES, Metrics, check_metric_names
from ._model import Model
from ._progress import Progress
from ._simulate import simulate
from ._validate import JaxsusError

DEFAULT_BATCH_SIZE = 4096  # roads; throughput is flat from ~1024 roads up (benchmarks/)
CHECKPOINT_VERSION = 2  # 2: the ISO 2631-1 comfort metrics added


def _source_digest() -> bytes:
    """The jaxsus sources: a checkpoint written by other code is not resumed."""
    h = hashlib.blake2b(digest_size=16)
    for f in sorted(Path(__file__).parent.rglob("*.py")):
        h.update(f.read_bytes())
    return h.digest()


def _fingerprint(model: Model, roads: np.ndarray, names=METRIC_NAMES) -> str:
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


def _save(path: str, fingerprint: str, done: int, out: dict) -> None:
    if jax.process_index() != 0:  # several hosts, one file: process 0 writes it
        return
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)), suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:  # a file object: numpy adds no ".npz" to the name
            np.savez(fh, fingerprint=np.asarray(fingerprint), done=np.asarray(done), **out)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)  # atomic: an interrupted write never leaves a torn checkpoint
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def _load(path: str, fingerprint: str, n_roads: int, names=METRIC_NAMES) -> tuple[int, dict]:
    try:
        with np.load(path, allow_pickle=False) as z:
            fp, done = str(z["fingerprint"]), int(z["done"])
            # Another run's file (e.g. from before a metric was added) may lack some metrics:
            # that is "another run", not "unreadable".
            out = ({k: np.array(z[k]) for k in names} if fp == fingerprint
                   and all(k in z.files for k in names) else None)
    except Exception as e:  # noqa: BLE001 - numpy raises many types for a bad file
        raise JaxsusError(f"checkpoint {path} could not be read ({e}); delete it to start "
                          "over") from None
    if out is None or any(v.shape != (n_roads,) for v in out.values()):
        raise JaxsusError(f"checkpoint {path} belongs to another run (different model, roads "
                          "or jaxsus version); delete it or choose another checkpoint path")
    return done, out


def _resume_or_start(checkpoint, fp, n: int, dtype, progress: bool, what: str = "roads",
                     names=METRIC_NAMES):
    """`(done, per-road arrays of the metrics `names`)`: from `checkpoint` (fingerprint `fp`)
    if it exists, else nothing done and NaN arrays of length `n` (the checkpoint's folder
    created)."""
    if checkpoint and os.path.exists(checkpoint):
        done, out = _load(checkpoint, fp, n, names)
        if progress:
            print(f"resuming from {checkpoint}: {done}/{n} {what} already done",
                  file=sys.stderr, flush=True)
        return done, out
    if checkpoint:
        ensure_parent(checkpoint)
    return 0, {k: np.full(n, np.nan, dtype) for k in names}


def simulate_batches(model: Model, roads, *, metrics=None, batch_size: int = DEFAULT_BATCH_SIZE,
                     checkpoint: str | None = None, progress: bool = True,
                     devices="auto") -> Metrics:
    """Every metric of `METRIC_NAMES` (or of the selection `metrics`) for each road of `roads`
    `(n_roads, n_steps)` (m), one batch at a time.

    **Arguments:**
    - `metrics`: as in `simulate` (None: all; e.g. `CORE_METRICS`, 1.2-1.4 x faster on
      one CPU device).
    - `batch_size`: roads per `simulate` call (>= 1; default 4096). Memory per
      call grows with it; throughput does not, past about a thousand roads.
    - `checkpoint`: optional `.npz` path. Written after every batch; if it
      exists, the run resumes from it, whatever the batch size (a checkpoint
      of another model, other roads or other jaxsus code is refused). It holds
      the finished metrics when the run completes.
    - `progress`: a progress bar on stderr (roads done, M road-steps/s, time left).
    - `devices`: as in `simulate`.

    **Returns:** `Metrics` of numpy arrays `(n_roads,)` in the roads' dtype (a
    1-D road counts as one road: shape `(1,)`), the same as
    `simulate(model, roads).metrics` up to rounding (a few ulp). A road whose
    run diverges keeps its non-finite metrics and a `RuntimeWarning` names it; the other
    roads are still simulated.
    """
    roads = np.asarray(roads)
    if roads.ndim == 1:
        roads = roads[None, :]
    if roads.ndim != 2:
        raise JaxsusError(f"roads must have shape (n_roads, n_steps), got {roads.shape}")
    if not np.issubdtype(roads.dtype, np.floating):
        roads = roads.astype(np.float64)
    if not np.all(np.isfinite(roads)):
        raise JaxsusError("roads contain NaN or inf")
    try:
        bs = int(batch_size)
    except (TypeError, ValueError):
        raise JaxsusError(f"batch_size must be an integer >= 1, got {batch_size!r}") from None
    if bs < 1 or bs != batch_size:
        raise JaxsusError(f"batch_size must be an integer >= 1, got {batch_size!r}")
    n_roads, n_steps = roads.shape
    bs = min(bs, n_roads)

    names = check_metric_names(metrics)
    # the selection is part of the run: a checkpoint of another selection is another run's
    fp = _fingerprint(model, roads, names) if checkpoint else ""
    done, out = _resume_or_start(checkpoint, fp, n_roads, roads.dtype, progress, names=names)

    n_batches = -(-n_roads // bs)
    bar = Progress(n_roads, "simulate", "roads", enabled=progress and n_batches > 1,
                   rate_scale=n_steps,
                   rate_unit="road-steps", start=done)
    bar.update(done)
    try:
        while done < n_roads:
            stop = min(done + bs, n_roads)
            batch = roads[done:stop]
            if len(batch) < bs:  # same shape every call: one compilation for the whole run
                batch = np.concatenate([batch, np.repeat(batch[-1:], bs - len(batch), axis=0)])
            # throw=False: one diverged road must not stop (or, resumed, block) the rest
            m = simulate(model, batch, metrics=names, devices=devices,
                         throw=False).metrics.as_dict()
            for k in names:
                out[k][done:stop] = np.asarray(m[k])[:stop - done]
            done = stop
            if checkpoint:
                _save(checkpoint, fp, done, out)
            bar.update(done)
    finally:
        bar.close()
    bad = np.flatnonzero(~np.all([np.isfinite(out[k]) for k in names], axis=0))
    if bad.size:
        shown = ", ".join(str(i) for i in bad[:10]) + (", ..." if bad.size > 10 else "")
        warnings.warn(f"{bad.size} of {n_roads} road(s) diverged (non-finite metrics): "
                      f"road {shown}. Check dt, gains and ranges.", RuntimeWarning, stacklevel=2)
    return Metrics(**{k: out.get(k) for k in METRIC_NAMES})
