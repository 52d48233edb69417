"""Metric observers: what the step accumulates per period, chosen by the metrics asked for.

An observer has `init(dtype)` (its carry at k = 0), `update(carry, obs, weight)` (one
period's `Observation`; weight 0 masks a padded period) and `finalise(carry, n, dt)` (its
metrics after n periods of dt s). The step runs only the observers of the metrics
asked for (`observers_for`), so a run without the comfort metrics never runs the ISO
2631-1 Wk filter:

- `Moments`: running sums of squares, absolute values and counts (the RMS and mean
  metrics of docs/model.md sections 6 and 10), only those asked for;
- `Peak`: the largest |suspension deflection|;
- `PeakEndStop`: the largest |end-stop force| (docs/model.md section 14);
- `Comfort`: the Wk filter (its constant coefficients are the observer's fields, not
  scan state) and the sums of a_w^2 and a_w^4 (section 9);
- `HalfCarMoments`: the half car's heave, pitch, sinkage and damper-power sums.

On a vehicle of several corners (the half car) each carry has a trailing corner axis.

A new metric is a new observer (or a new entry of `Moments`), and a name in
`METRIC_NAMES`.
"""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp

from ._comfort import ComfortSums, _coefficients, comfort_metrics
from ._select import at_least


def rms(x, n):
    """sqrt(x / n) with a finite gradient at x = 0 (a flat road); NaN/inf pass through."""
    zero = x == 0
    return jnp.where(zero, 0.0, jnp.sqrt(jnp.where(zero, 1.0, x) / n))


class AbstractObserver(eqx.Module):
    """Base class of the metric observers (see the module docstring)."""

    provides: eqx.AbstractClassVar[tuple[str, ...]]  # the metric names it can finalise

    @abc.abstractmethod
    def init(self, dtype):
        """The carry at k = 0."""

    @abc.abstractmethod
    def update(self, carry, obs, weight):
        """`(carry, a_w or None)` after one period with observation `obs`."""

    @abc.abstractmethod
    def finalise(self, carry, n_periods, dt) -> dict:
        """Metric name -> value after `n_periods` periods of `dt` s."""


# Moments: metric -> (the per-period term from an Observation, how the sum ends up).
def _tire_defl(obs, static_load, k_t):
    return (obs.W - static_load) / k_t  # dynamic tire deflection, m


_TERMS = {
    "rms_body_acc": lambda o, ob: o.a_s**2,
    "rms_susp_defl": lambda o, ob: o.susp_defl**2,
    "rms_tire_defl": lambda o, ob: _tire_defl(o, ob.static_load, ob.k_t)**2,
    "mean_abs_power": lambda o, ob: jnp.abs(o.power),
    "mean_pos_power": lambda o, ob: at_least(o.power, 0.0),
    "rms_force": lambda o, ob: o.F**2,
    "saturation_fraction": lambda o, ob: o.saturated,
    # the model's range (section 14): the wheel off the ground, the travel exceeded
    "liftoff_fraction": lambda o, ob: o.W <= 0.0,
    "end_stop_fraction": lambda o, ob: jnp.abs(o.susp_defl) > ob.travel,
}
_RMS = ("rms_body_acc", "rms_susp_defl", "rms_tire_defl", "rms_force")


class Moments(AbstractObserver):
    """Running sums for the RMS and mean metrics in `names` (SI units)."""

    provides: ClassVar[tuple[str, ...]] = tuple(_TERMS)
    names: tuple[str, ...] = eqx.field(static=True)
    static_load: jnp.ndarray  # W_s, N
    k_t: jnp.ndarray  # tire stiffness, N/m
    travel: jnp.ndarray  # suspension travel s_max, m (end_stop_fraction)
    shape: tuple[int, ...] = eqx.field(static=True, default=())  # the corners': () for one

    def init(self, dtype):
        return {k: jnp.zeros(self.shape, dtype) for k in self.names}

    def update(self, carry, obs, weight):
        out = {}
        for k in self.names:
            term = _TERMS[k](obs, self)
            if term.dtype == jnp.bool_:
                term = term.astype(carry[k].dtype)
            out[k] = carry[k] + weight * term
        return out, None

    def finalise(self, carry, n_periods, dt):
        return {k: rms(v, n_periods) if k in _RMS else v / n_periods for k, v in carry.items()}


class Peak(AbstractObserver):
    """The largest |z_s - z_u| over the run, m."""

    provides: ClassVar[tuple[str, ...]] = ("peak_susp_defl",)
    shape: tuple[int, ...] = eqx.field(static=True, default=())  # the corners': () for one

    def init(self, dtype):
        return jnp.zeros(self.shape, dtype)

    def update(self, carry, obs, weight):
        return at_least(weight * jnp.abs(obs.susp_defl), carry), None

    def finalise(self, carry, n_periods, dt):
        return {"peak_susp_defl": carry}


class PeakEndStop(AbstractObserver):
    """The largest |end-stop force| at a period start over the run, N (0 without stops)."""

    provides: ClassVar[tuple[str, ...]] = ("peak_end_stop_force",)
    shape: tuple[int, ...] = eqx.field(static=True, default=())  # the corners': () for one

    def init(self, dtype):
        return jnp.zeros(self.shape, dtype)

    def update(self, carry, obs, weight):
        return at_least(weight * jnp.abs(obs.end_stop_force), carry), None

    def finalise(self, carry, n_periods, dt):
        return {"peak_end_stop_force": carry}


class Comfort(AbstractObserver):
    """ISO 2631-1: a_s weighted by Wk (transposed direct form II, four second-order
    sections, started at rest), and the sums for its RMS and vibration dose value."""

    provides: ClassVar[tuple[str, ...]] = ("wk_rms_body_acc", "vdv_body_acc")
    coef: tuple  # 4 sections x (b0, b1, b2, a1, a2), dimensionless; constants of the run
    shape: tuple[int, ...] = eqx.field(static=True, default=())  # the corners': () for one

    def init(self, dtype):
        zero = jnp.zeros(self.shape, dtype)
        return (zero,) * 8, ComfortSums.zeros(dtype, self.shape)

    def update(self, carry, obs, weight):
        z_in, sums = carry
        x = obs.a_s
        z = []
        for (b0, b1, b2, a1, a2), s1, s2 in zip(self.coef, z_in[0::2], z_in[1::2],
                                                strict=True):
            y = b0 * x + s1
            z += [b1 * x - a1 * y + s2, b2 * x - a2 * y]
            x = y
        return (tuple(z), sums.add(x, weight)), x

    def finalise(self, carry, n_periods, dt):
        m = comfort_metrics(carry[1], n_periods, dt)
        return {"wk_rms_body_acc": m.wk_rms_body_acc, "vdv_body_acc": m.vdv_body_acc}


class HalfCarMoments(AbstractObserver):
    """The half car's own running sums (`HALF_CAR_METRICS`, SI units): heave and pitch
    acceleration of the body, from the corners' a_s (a_cg = (l_r a_f + l_f a_r) / L,
    alpha = (a_f - a_r) / L), and per wheel the sinkage, its deviation from the static
    sinkage and the damper's power c_s (v_s - v_u)^2."""

    provides: ClassVar[tuple[str, ...]] = ("rms_acc_cg", "rms_acc_pitch", "mean_sink",
                                           "rms_dyn_sink", "damper_power")
    names: tuple[str, ...] = eqx.field(static=True)
    l_f: jnp.ndarray  # m (the dynamics' arms, L_eff scaled)
    l_r: jnp.ndarray  # m
    c_s: jnp.ndarray  # N s/m per corner
    z_static: jnp.ndarray  # static sinkage per wheel, m
    shape: tuple[int, ...] = eqx.field(static=True, default=(2,))

    def init(self, dtype):
        return {k: jnp.zeros(() if k in ("rms_acc_cg", "rms_acc_pitch") else self.shape, dtype)
                for k in self.names}

    def update(self, carry, obs, weight):
        a_f, a_r = obs.a_s[..., 0], obs.a_s[..., 1]
        L = self.l_f + self.l_r
        terms = {
            "rms_acc_cg": lambda: ((self.l_r * a_f + self.l_f * a_r) / L)**2,
            "rms_acc_pitch": lambda: ((a_f - a_r) / L)**2,
            "mean_sink": lambda: obs.sinkage,
            "rms_dyn_sink": lambda: (obs.sinkage - self.z_static)**2,
            "damper_power": lambda: self.c_s * (obs.v_s - obs.v_u)**2,
        }
        return {k: carry[k] + weight * terms[k]() for k in self.names}, None

    def finalise(self, carry, n_periods, dt):
        return {k: rms(v, n_periods) if k.startswith("rms_") else v / n_periods
                for k, v in carry.items()}


class RutMoments(AbstractObserver):
    """The rut soil's running sums (SI units, docs/rut-soil.md "Metrics"): per wheel the
    sinkage at period starts and its deviation from the static (steady) sinkage, the
    damper's power c_s (v_s - v_u)^2 (these three on the quarter car; the half car's come
    from `HalfCarMoments`), and from each period's `Observation.soil` (`SoilSignals`) the
    released cells' rebound depths, the plastic work and the vertical work of the
    sub-steps (the track length is v dt per period)."""

    provides: ClassVar[tuple[str, ...]] = ("mean_sink", "rms_dyn_sink", "damper_power",
                                           "rut_depth", "compaction_resistance",
                                           "compaction_power", "vertical_hysteresis_power")
    names: tuple[str, ...] = eqx.field(static=True)
    c_s: jnp.ndarray  # N s/m
    z_static: jnp.ndarray  # static sinkage, m
    speed: float = eqx.field(static=True)  # m/s (compaction power)
    shape: tuple[int, ...] = eqx.field(static=True, default=())

    def _sums(self):  # the running sums the metrics asked for need
        need = set()
        for k in self.names:
            need |= {"mean_sink": {"sink"}, "rms_dyn_sink": {"dyn"}, "damper_power": {"damper"},
                     "rut_depth": {"rebound", "released"},
                     "compaction_resistance": {"energy"}, "compaction_power": {"energy"},
                     "vertical_hysteresis_power": {"vertical_work"}}[k]
        return tuple(sorted(need))

    def init(self, dtype):
        return {k: jnp.zeros(self.shape, dtype) for k in self._sums()}

    def update(self, carry, obs, weight):
        soil = obs.soil
        terms = {
            "sink": lambda: obs.sinkage,
            "dyn": lambda: (obs.sinkage - self.z_static)**2,
            "damper": lambda: self.c_s * (obs.v_s - obs.v_u)**2,
            "rebound": lambda: soil.rebound, "released": lambda: soil.released,
            "energy": lambda: soil.energy,
            "vertical_work": lambda: soil.vertical_work,
        }
        return {k: carry[k] + weight * terms[k]() for k in carry}, None

    def finalise(self, carry, n_periods, dt):
        out = {}
        for k in self.names:
            if k == "mean_sink":
                out[k] = carry["sink"] / n_periods
            elif k == "rms_dyn_sink":
                out[k] = rms(carry["dyn"], n_periods)
            elif k == "damper_power":
                out[k] = carry["damper"] / n_periods
            elif k == "rut_depth":
                out[k] = carry["rebound"] / carry["released"]
            elif k == "compaction_resistance":
                # the track rolled, v dt per period, not the running sum of the cells'
                # lengths: in float32 that sum of a constant drifts (1.3e-5 in 1000 periods)
                out[k] = carry["energy"] / (n_periods * dt * self.speed)
            elif k == "compaction_power":
                out[k] = carry["energy"] / (n_periods * dt)
            else:  # vertical_hysteresis_power
                out[k] = carry["vertical_work"] / (n_periods * dt)
        return out


def observers_for(names, model, dtype) -> tuple[AbstractObserver, ...]:
    """The observers that compute the metrics `names` (a tuple of `METRIC_NAMES`, and for
    the half car `HALF_CAR_METRICS`) for `model`, in a fixed order (so one selection is one
    compiled program)."""
    out = []
    veh = model.vehicle
    shape = () if veh.n_corners == 1 else (veh.n_corners,)
    moments = tuple(k for k in _TERMS if k in names)
    if moments:
        out.append(Moments(names=moments, static_load=veh.static_load, k_t=veh.tire.k_t,
                           travel=veh.travel, shape=shape))
    if "peak_susp_defl" in names:
        out.append(Peak(shape=shape))
    if "peak_end_stop_force" in names:
        out.append(PeakEndStop(shape=shape))
    if any(k in names for k in Comfort.provides):
        out.append(Comfort(coef=_coefficients(model.dt, dtype), shape=shape))
    half = tuple(k for k in HalfCarMoments.provides if k in names) if veh.n_corners > 1 else ()
    if half:
        z_static = model.contact_strategy.static_sinkage(veh, model.terrain)
        out.append(HalfCarMoments(names=half, l_f=veh.l_f_eff, l_r=veh.l_r_eff,
                                  c_s=veh.c_s * jnp.ones(shape, dtype), z_static=z_static))
    rut = tuple(k for k in RutMoments.provides if k in names and k not in half)
    if rut:
        z_static = model.contact_strategy.static_sinkage(veh, model.terrain)
        out.append(RutMoments(names=rut, c_s=veh.c_s * jnp.ones(shape, dtype), z_static=z_static,
                              speed=model.terrain.speed, shape=shape))
    return tuple(out)


def finalise(observers, carries, n_periods, dt) -> dict:
    """Every observer's metrics, merged: name -> value."""
    out = {}
    for ob, c in zip(observers, carries, strict=True):
        out.update(ob.finalise(c, n_periods, dt))
    return out
