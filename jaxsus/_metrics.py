"""Performance metrics (docs/model.md section 6).

Per road, over periods k = 0..N-1 sampled at the start of each period:
rms_body_acc (m/s^2), rms_susp_defl (m), peak_susp_defl (m), rms_tire_defl (m,
dynamic: (W - W_s)/k_t), mean_abs_power (W, mean |F (v_s - v_u)|) and
mean_pos_power (W, mean max(F (v_s - v_u), 0)); and for the actuator
(section 10) rms_force (N, the applied force) and saturation_fraction (the
share of periods whose command a force or power limit cut; 0 for the ideal
actuator). F is always the applied force. And for ride comfort per ISO 2631-1
(section 9, `_comfort.py`): wk_rms_body_acc (m/s^2, RMS of a_s weighted by Wk)
and vdv_body_acc (m/s^1.75, the vibration dose value (sum a_w^4 dt)^(1/4)).
And for the model's range (section 14): liftoff_fraction (the share of periods whose
period-start tire force W is 0: the wheel is off the ground), end_stop_fraction (the
share of periods whose period-start |z_s - z_u| exceeds the travel, with or without end
stops) and peak_end_stop_force (N, the largest period-start end-stop force; 0 without
end stops).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._validate import JaxsusError

METRIC_NAMES = ("rms_body_acc", "rms_susp_defl", "peak_susp_defl", "rms_tire_defl",
                "mean_abs_power", "mean_pos_power", "rms_force", "saturation_fraction",
                "liftoff_fraction", "end_stop_fraction", "peak_end_stop_force",
                "wk_rms_body_acc", "vdv_body_acc")
METRIC_UNITS = {"rms_body_acc": "m/s^2", "rms_susp_defl": "m", "peak_susp_defl": "m",
                "rms_tire_defl": "m", "mean_abs_power": "W", "mean_pos_power": "W",
                "rms_force": "N", "saturation_fraction": "1", "liftoff_fraction": "1",
                "end_stop_fraction": "1", "peak_end_stop_force": "N", "wk_rms_body_acc": "m/s^2",
                "vdv_body_acc": "m/s^1.75"}
# The half car's own (docs/model.md, "The half car"): body heave and pitch at the centre of
# mass, and per wheel (trailing corner axis) sinkage and damper power.
HALF_CAR_METRICS = ("rms_acc_cg", "rms_acc_pitch", "mean_sink", "rms_dyn_sink", "damper_power")
HALF_CAR_UNITS = {"rms_acc_cg": "m/s^2", "rms_acc_pitch": "rad/s^2", "mean_sink": "m",
                  "rms_dyn_sink": "m", "damper_power": "W"}
# Per wheel, on any vehicle that sinks (the half car's own, and the quarter car's on rut soil).
WHEEL_METRICS = ("mean_sink", "rms_dyn_sink", "damper_power")
# The rut soil's (docs/rut-soil.md, "Metrics"): per wheel, from the cells it released and
# the work of its sub-steps.
RUT_METRICS = ("rut_depth", "compaction_resistance", "compaction_power",
               "vertical_hysteresis_power")
RUT_UNITS = {"rut_depth": "m", "compaction_resistance": "N", "compaction_power": "W",
             "vertical_hysteresis_power": "W"}
BASE_METRIC_NAMES = METRIC_NAMES + HALF_CAR_METRICS  # `Metrics`' fields
ALL_METRIC_NAMES = BASE_METRIC_NAMES + RUT_METRICS  # and `RutMetrics`'
ALL_METRIC_UNITS = {**METRIC_UNITS, **HALF_CAR_UNITS, **RUT_UNITS}
# Per corner (a trailing corner axis on the half car): all but the body's heave and pitch.
BODY_METRICS = ("rms_acc_cg", "rms_acc_pitch")
# The model's range (docs/model.md section 14): where these are non-zero the model's
# assumptions (contact kept, travel not exceeded) fail somewhere on the road.
RANGE_METRICS = ("liftoff_fraction", "end_stop_fraction", "peak_end_stop_force")
# The six of docs/model.md section 6 (the paper's): what the compiled peers of the benchmark
# compute. `simulate(..., metrics=CORE_METRICS)` leaves out the actuator and comfort metrics.
CORE_METRICS = METRIC_NAMES[:6]


def metric_names_for(vehicle, terrain=None) -> tuple[str, ...]:
    """Every metric a vehicle's run gives: `METRIC_NAMES`, and for a vehicle of several
    corners (the half car) also `HALF_CAR_METRICS`; on a rut soil (`terrain` a
    `RutTerrain`) also the wheel's sinkage and damper power (`WHEEL_METRICS`) and
    `RUT_METRICS`."""
    return metric_names(vehicle.n_corners, _is_rut(terrain))


def metric_names(n_corners: int = 1, rut: bool = False) -> tuple[str, ...]:
    """`metric_names_for` of a vehicle of `n_corners` corners, on rut soil or not."""
    names = METRIC_NAMES if n_corners == 1 else METRIC_NAMES + HALF_CAR_METRICS
    if rut:
        names = names + (WHEEL_METRICS if n_corners == 1 else ()) + RUT_METRICS
    return names


def _is_rut(terrain) -> bool:
    from .rut_soil import RutTerrain

    return isinstance(terrain, RutTerrain)


def metric_shape(name: str, vehicle) -> tuple[int, ...]:
    """The shape of one road's value of metric `name` for `vehicle`: () for the quarter car
    and the half car's heave and pitch, (corners,) for its per-corner metrics; a `Convoy`'s
    with a leading vehicle axis."""
    from .vehicles import Convoy

    if isinstance(vehicle, Convoy):
        return (vehicle.n,) + metric_shape(name, vehicle.vehicle)
    return () if vehicle.n_corners == 1 or name in BODY_METRICS else (vehicle.n_corners,)


def check_metric_names(metrics, available=METRIC_NAMES) -> tuple[str, ...]:
    """The `metrics=` argument of `simulate` as a tuple in `available` order (default
    `METRIC_NAMES`; `metric_names_for(vehicle)` for a vehicle's).

    None means all; a string is one name. Canonical order (and no repeats) so that the
    same selection always hits the same compiled program.
    """
    if metrics is None:
        return available
    names = (metrics,) if isinstance(metrics, str) else tuple(metrics)
    bad = [k for k in names if k not in available]
    if bad or not names:
        got = f"unknown name(s) {bad}" if bad else "an empty selection"
        raise JaxsusError(f"metrics must be None (all) or a non-empty selection of "
                          f"{', '.join(available)}; got {got}")
    return tuple(k for k in available if k in names)


class Metrics(eqx.Module):
    """The metrics of docs/model.md sections 6, 10, 14 and 9, in `METRIC_NAMES` order (arrays: one
    value per road when batched). Units: `METRIC_UNITS`.

    A metric left out by `simulate(..., metrics=...)` is None; `names` lists those present.
    """

    rms_body_acc: Float[Array, "..."]
    rms_susp_defl: Float[Array, "..."]
    peak_susp_defl: Float[Array, "..."]
    rms_tire_defl: Float[Array, "..."]
    mean_abs_power: Float[Array, "..."]
    mean_pos_power: Float[Array, "..."]
    rms_force: Float[Array, "..."]
    saturation_fraction: Float[Array, "..."]
    liftoff_fraction: Float[Array, "..."]  # share of periods with W = 0 at the start
    end_stop_fraction: Float[Array, "..."]  # share of periods with |z_s - z_u| > travel
    peak_end_stop_force: Float[Array, "..."]  # largest |end-stop force|, N
    wk_rms_body_acc: Float[Array, "..."]  # ISO 2631-1 Wk-weighted RMS of a_s, m/s^2
    vdv_body_acc: Float[Array, "..."]  # vibration dose value of the weighted a_s, m/s^1.75
    # the half car's (`HALF_CAR_METRICS`); None for the quarter car
    rms_acc_cg: Float[Array, "..."] | None = None  # RMS heave acceleration at the CoM, m/s^2
    rms_acc_pitch: Float[Array, "..."] | None = None  # RMS pitch acceleration, rad/s^2
    mean_sink: Float[Array, "..."] | None = None  # mean sinkage z_0 per wheel, m
    rms_dyn_sink: Float[Array, "..."] | None = None  # RMS of z_0 - z_static per wheel, m
    damper_power: Float[Array, "..."] | None = None  # mean c_s (v_s - v_u)^2 per corner, W

    @classmethod
    def from_values(cls, values: dict) -> "Metrics":
        """Metrics from a name -> value mapping; names not in it are None (absent). A
        `RutMetrics` where a rut soil's metric (`RUT_METRICS`) is among them."""
        bad = [k for k in values if k not in ALL_METRIC_NAMES]
        if bad:
            raise JaxsusError(f"unknown metric name(s) {bad}; expected some of "
                              f"{ALL_METRIC_NAMES}")
        if any(values.get(k) is not None for k in RUT_METRICS):
            return RutMetrics(*(values.get(k) for k in ALL_METRIC_NAMES))
        return Metrics(*(values.get(k) for k in BASE_METRIC_NAMES))

    @property
    def names(self) -> tuple[str, ...]:
        """The metrics present (not None), in `METRIC_NAMES` order (then `HALF_CAR_METRICS`,
        then `RUT_METRICS`)."""
        return tuple(k for k in ALL_METRIC_NAMES if getattr(self, k, None) is not None)

    def select(self, names) -> "Metrics":
        """Only the metrics `names` (see `check_metric_names`); the others None."""
        keep = check_metric_names(names, ALL_METRIC_NAMES)
        return Metrics.from_values({k: getattr(self, k, None) if k in keep else None
                                    for k in ALL_METRIC_NAMES})

    def _map(self, fn, *others) -> "Metrics":
        """`fn` over every metric present in self and in all of `others`; None elsewhere."""
        def one(k):
            xs = (getattr(self, k, None), *(getattr(o, k, None) for o in others))
            return None if any(x is None for x in xs) else fn(*xs)
        return Metrics.from_values({k: one(k) for k in ALL_METRIC_NAMES})

    def as_dict(self) -> dict[str, np.ndarray]:
        """The metrics present, as numpy arrays."""
        return {k: np.asarray(getattr(self, k)) for k in self.names}

    def relative_to(self, reference: "Metrics") -> "Metrics":
        """Ratios to a reference run on the same roads (e.g. passive), dimensionless; None
        where either lacks the metric. One compiled program for every metric."""
        return _ratio(self, reference)

    def mean(self) -> "Metrics":
        """Average over the road axis (the leading one: a half car's corners stay apart).
        One compiled program for every metric."""
        return _mean(self)

    def all_finite(self) -> Array:
        """True when every metric present is finite (for every road). One compiled program
        for every metric."""
        return _all_finite(self)


# One compiled program per call, not one per metric (inside a caller's trace they are
# inlined). On CPU host devices each eager operation on sharded metrics is a program over
# every device, and XLA's CPU runtime deadlocks once more than 32 of them are queued
# unfinished (its per-device in-flight cap; docs/performance.md, "Sharded runs"): a
# notebook's loop of `mean()` and `relative_to()` over two results, at about 40 programs
# per round, hung that way.
_ratio = jax.jit(lambda m, ref: m._map(lambda a, b: a / b, ref))
_mean = jax.jit(lambda m: m._map(lambda x: jnp.mean(x, axis=0) if jnp.ndim(x) > 1
                                 else jnp.mean(x)))
_all_finite = jax.jit(lambda m: jnp.all(jnp.stack([jnp.all(jnp.isfinite(getattr(m, k)))
                                                   for k in m.names])))


class RutMetrics(Metrics):
    """`Metrics` of a run on rut soil (a `RutTerrain`): also the rut soil's own
    (`RUT_METRICS`, units `RUT_UNITS`; one value per wheel on the half car), and the
    wheel's `mean_sink`, `rms_dyn_sink` and `damper_power` on the quarter car too."""

    rut_depth: Float[Array, "..."] | None = None  # mean rebound depth of released cells, m
    compaction_resistance: Float[Array, "..."] | None = None  # dissipated energy / track, N
    compaction_power: Float[Array, "..."] | None = None  # speed x compaction_resistance, W
    vertical_hysteresis_power: Float[Array, "..."] | None = None  # (W - W_s) dz / T, W
