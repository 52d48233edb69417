"""The model's range (docs/model.md section 14): one warning per run when a road leaves it.

The quarter car is a point-contact, linear-tire, small-sinkage model that keeps its
contact: where the wheel leaves the ground for more than a few periods, or the
suspension travels past its end stops (and none are modelled), its numbers are not
physics. `range_warning` says so in one line for the whole run, naming how many roads
and which metric to look at; `warn_if_out_of_range` emits it (concrete values only:
never under `jit`/`grad` tracing, where the metrics are not numbers yet).
"""

from __future__ import annotations

import numpy as np

from ._validate import is_concrete, warn

LIFTOFF_WARN_FRACTION = 0.01  # a road with lift-off in more than 1 % of its periods warns


def range_warning(metrics: dict, end_stops: bool, travel: float, what: str = "road"
                  ) -> str | None:
    """The warning for per-road metrics `metrics` (name -> array, one value per road; any
    of liftoff_fraction and end_stop_fraction may be absent), or None inside the range.
    `end_stops`: whether the run models end stops (then exceeding the travel is physics,
    not a warning); `travel`: s_max, m; `what`: what one value is ("road", "run")."""
    parts, bad = [], None
    def per_road(x):  # the half car's corners: a road counts once (its worst corner)
        x = np.atleast_1d(np.asarray(x, np.float64))
        return x if x.ndim == 1 else x.max(axis=tuple(range(1, x.ndim)))

    lift = metrics.get("liftoff_fraction")
    if lift is not None:
        lift = per_road(lift)
        off = lift > LIFTOFF_WARN_FRACTION
        bad = off
        if off.any():
            parts.append(f"lift-off in over {100 * LIFTOFF_WARN_FRACTION:g} % of the periods "
                         f"on {off.sum()} (liftoff_fraction up to {lift.max():.2f})")
    stop = metrics.get("end_stop_fraction")
    if stop is not None and not end_stops:
        stop = per_road(stop)
        over = stop > 0
        bad = over if bad is None else bad | over
        if over.any():
            parts.append(f"the {travel:g} m travel exceeded without end stops on "
                         f"{over.sum()} (end_stop_fraction up to {stop.max():.2f})")
    if not parts:
        return None
    n = bad.size
    return (f"{bad.sum()} of {n} {what}{'s' if n > 1 else ''} outside the model's range "
            "(docs/model.md section 14): " + "; ".join(parts) + ". The model keeps contact "
            "and has no travel limit: results there are not physics (look at "
            "liftoff_fraction and end_stop_fraction"
            + (")" if end_stops else "; end stops: EndStop, --end-stops)"))


def warn_if_out_of_range(metrics: dict, vehicle, what: str = "road") -> None:
    """`range_warning` as one `RuntimeWarning` at the caller's line (nothing when traced or
    inside the range). `vehicle`: the run's `Vehicle` (its end stops and travel; a
    `Convoy`'s vehicle)."""
    vehicle = getattr(vehicle, "vehicle", vehicle)  # a Convoy: its vehicles' travel
    vals = [v for v in metrics.values() if v is not None]
    if not all(is_concrete(v) for v in vals) or not is_concrete(vehicle.travel):
        return
    travel = np.asarray(vehicle.travel)
    if travel.shape != ():  # batched vehicles (a sweep over the travel): the largest
        travel = travel.max()
    msg = range_warning(metrics, vehicle.end_stop is not None, float(travel), what)
    if msg is not None:
        warn(msg)
