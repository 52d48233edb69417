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

import warnings

import numpy as np

from ._checkpoint import fingerprint, resume_or_start, save
from ._metrics import (ALL_METRIC_NAMES, RANGE_METRICS, Metrics, check_metric_names,
                       metric_names_for, metric_shape)
from ._model import Model
from ._progress import Progress
from ._range import warn_if_out_of_range
from ._simulate import simulate
from ._validate import JaxsusError, check_roads

DEFAULT_BATCH_SIZE = 4096  # roads; throughput is flat from ~1024 roads up (benchmarks/)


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
    # numpy: the batches are sliced on the host, and checked for NaN there up front
    roads = check_roads(np.asarray(roads), batch=True)
    try:
        bs = int(batch_size)
    except (TypeError, ValueError):
        raise JaxsusError(f"batch_size must be an integer >= 1, got {batch_size!r}") from None
    if bs < 1 or bs != batch_size:
        raise JaxsusError(f"batch_size must be an integer >= 1, got {batch_size!r}")
    n_roads, n_steps = roads.shape
    bs = min(bs, n_roads)

    names = check_metric_names(metrics, metric_names_for(model.vehicle, model.terrain))
    # the selection is part of the run: a checkpoint of another selection is another run's
    fp = fingerprint(model, roads, names) if checkpoint else ""
    shapes = {k: metric_shape(k, model.vehicle) for k in names}
    done, out = resume_or_start(checkpoint, fp, n_roads, roads.dtype, progress, names=names,
                                shapes=shapes)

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
            m = simulate(model, batch, metrics=names, devices=devices, throw=False,
                         range_warning=False).metrics.as_dict()
            for k in names:
                out[k][done:stop] = np.asarray(m[k])[:stop - done]
            done = stop
            if checkpoint:
                save(checkpoint, fp, done, out)
            bar.update(done)
    finally:
        bar.close()
    def finite(k):  # per road (all of a half car's corners)
        f = np.isfinite(out[k])
        return f if f.ndim == 1 else f.all(axis=tuple(range(1, f.ndim)))

    bad = np.flatnonzero(~np.all([finite(k) for k in names], axis=0))
    if bad.size:
        shown = ", ".join(str(i) for i in bad[:10]) + (", ..." if bad.size > 10 else "")
        warnings.warn(f"{bad.size} of {n_roads} road(s) diverged (non-finite metrics): "
                      f"road {shown}. Check dt, gains and ranges.", RuntimeWarning, stacklevel=2)
    # the model's range: one warning for the whole run, not one per batch
    ok = np.all([finite(k) for k in names], axis=0)
    warn_if_out_of_range({k: out[k][ok] for k in RANGE_METRICS if k in out}, model.vehicle)
    return Metrics.from_values({k: out.get(k) for k in ALL_METRIC_NAMES})
