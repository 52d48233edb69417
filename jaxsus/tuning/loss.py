"""The tuning objective: a weighted sum of metrics relative to passive, plus constraint penalties.

For a batch of roads (docs/model.md section 12):

    L = w_acc J_acc + w_defl J_defl + w_tire J_tire + w_power P / P_ref [+ w_wk J_wk] + penalties,

J_x the mean over roads of the per-road ratio of RMS metric x to the passive
suspension on the same road (J_wk: the ISO 2631-1 Wk-weighted RMS body
acceleration, docs/model.md section 9; its term is left out when w_wk = 0, so
the loss is then exactly the four-weight one), P the mean |power| in W (passive has none, so it
is scaled by `POWER_REF_W`). Constraints enter as quadratic penalties
mu relu(g)^2 on the relative violation g:

- rattle space: the largest peak suspension deflection over the roads (every
  road, the true max, not a surrogate) within `rattle` m;
- road holding: J_tire <= 1 (on average over the roads);
- optional power budget: P <= `power_budget` W (on average).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp

from .._metrics import Metrics
from .._validate import JaxsusError

POWER_REF_W = 100.0  # W: scale of the power term (passive uses none)
DEFAULT_RATTLE = 0.075  # m (docs/model.md section 12.3)
DEFAULT_PENALTY = 100.0  # mu: a 10 % violation costs as much as 1 unit of relative RMS


class Objective(eqx.Module):
    """Weights and constraints of the tuning loss (static configuration, SI units).

    **Fields:** `w_acc`, `w_defl`, `w_tire`, `w_power`, `w_wk` (>= 0, not all 0; default
    comfort only: 1, 0, 0, 0, 0; `w_wk` weighs the relative Wk-weighted RMS body acceleration
    of ISO 2631-1); `rattle` m (> 0, default 0.075); `road_holding` (keep J_tire <= 1,
    default True); `power_budget` W (> 0) or None; `penalty` mu (> 0).
    """

    w_acc: float = eqx.field(static=True, default=1.0)
    w_defl: float = eqx.field(static=True, default=0.0)
    w_tire: float = eqx.field(static=True, default=0.0)
    w_power: float = eqx.field(static=True, default=0.0)
    w_wk: float = eqx.field(static=True, default=0.0)  # after the others: positional calls hold
    rattle: float = eqx.field(static=True, default=DEFAULT_RATTLE)
    road_holding: bool = eqx.field(static=True, default=True)
    power_budget: float | None = eqx.field(static=True, default=None)
    penalty: float = eqx.field(static=True, default=DEFAULT_PENALTY)

    def __check_init__(self):
        ws = (self.w_acc, self.w_defl, self.w_tire, self.w_power, self.w_wk)
        for name, w in zip(("w_acc", "w_defl", "w_tire", "w_power", "w_wk"), ws):
            if not (math.isfinite(w) and w >= 0):
                raise JaxsusError(f"tuning weight {name} must be a finite number >= 0, got {w}")
        if not any(w > 0 for w in ws):
            raise JaxsusError("tuning weights must not all be 0 (nothing to minimise)")
        if not (math.isfinite(self.rattle) and self.rattle > 0):
            raise JaxsusError(f"rattle space must be > 0 m, got {self.rattle}")
        if self.power_budget is not None and not (math.isfinite(self.power_budget)
                                                  and self.power_budget > 0):
            raise JaxsusError(f"power budget must be > 0 W, got {self.power_budget}")
        if not (math.isfinite(self.penalty) and self.penalty > 0):
            raise JaxsusError(f"penalty must be > 0, got {self.penalty}")

    def metric_names(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """The metrics `terms` reads: `(the controller's, passive's)`, for `simulate`'s
        `metrics=`. The Wk-weighted one only when `w_wk` > 0: its filter is the costly part
        of a run (leaving it out makes tuning 1.2-1.4 x faster on CPU)."""
        wk = ("wk_rms_body_acc",) if self.w_wk else ()
        rel = ("rms_body_acc", "rms_susp_defl", "rms_tire_defl")
        # the range fractions are reported (history), never optimised: no gradient flows
        return (rel + ("peak_susp_defl", "mean_abs_power", "liftoff_fraction",
                       "end_stop_fraction") + wk, rel + wk)

    def terms(self, metrics: Metrics, passive: Metrics) -> dict:
        """Every term of the loss (dimensionless) and the quantities behind the constraints,
        from per-road metrics of the controller and of passive on the same roads (at least
        `metric_names()`; `rel_wk_rms_body_acc` only where both have the Wk metric)."""
        rel = lambda k: jnp.mean(getattr(metrics, k) / getattr(passive, k))
        J = {"acc": rel("rms_body_acc"), "defl": rel("rms_susp_defl"),
             "tire": rel("rms_tire_defl")}
        has_wk = metrics.wk_rms_body_acc is not None and passive.wk_rms_body_acc is not None
        if has_wk:
            J["wk"] = rel("wk_rms_body_acc")
        power = jnp.mean(metrics.mean_abs_power)
        peak = jnp.max(metrics.peak_susp_defl)
        relu2 = lambda g: jnp.maximum(g, 0.0) ** 2
        pen_rattle = self.penalty * relu2(peak / self.rattle - 1.0)
        pen_tire = self.penalty * relu2(J["tire"] - 1.0) if self.road_holding else 0.0 * power
        pen_power = (self.penalty * relu2(power / self.power_budget - 1.0)
                     if self.power_budget is not None else 0.0 * power)
        objective = (self.w_acc * J["acc"] + self.w_defl * J["defl"] + self.w_tire * J["tire"]
                     + self.w_power * power / POWER_REF_W)
        if self.w_wk:  # static: with w_wk = 0 the loss (and its gradient) is bitwise as before
            if not has_wk:
                raise JaxsusError("w_wk > 0 needs wk_rms_body_acc in both runs' metrics")
            objective = objective + self.w_wk * J["wk"]
        out = {"loss": objective + pen_rattle + pen_tire + pen_power, "objective": objective,
               "rel_rms_body_acc": J["acc"], "rel_rms_susp_defl": J["defl"],
               "rel_rms_tire_defl": J["tire"]}
        if has_wk:
            out["rel_wk_rms_body_acc"] = J["wk"]
        # the model's range (docs/model.md section 14), where the run computed it: a rattle
        # constraint judged on a run whose wheel keeps leaving the ground is not physics
        for k in ("liftoff_fraction", "end_stop_fraction"):
            if getattr(metrics, k) is not None:
                out[k] = jnp.mean(getattr(metrics, k))
        return {**out, "mean_abs_power_w": power,
                "max_peak_susp_defl_m": peak, "penalty_rattle": pen_rattle,
                "penalty_road_holding": pen_tire, "penalty_power": pen_power}

    def __call__(self, metrics: Metrics, passive: Metrics):
        """The scalar loss."""
        return self.terms(metrics, passive)["loss"]


class LQObjective(eqx.Module):
    """The LQ cost as a tuning loss (docs/model.md section 4.5): the mean over roads of
    q1 ms(a_s) + q2 ms(z_s - z_u) + q3 ms(tire deflection), ms the mean square over the
    periods (the RMS metrics squared). No passive run and no penalties: on a rigid road the
    LQ-optimal preview law (`jaxsus.preview_lqr`) minimises exactly this.

    **Fields:** `q1` (s^4/m^2), `q2`, `q3` (1/m^2), each >= 0, not all 0.
    """

    q1: float = eqx.field(static=True, default=1.0)
    q2: float = eqx.field(static=True, default=3e4)
    q3: float = eqx.field(static=True, default=3e4)

    def __check_init__(self):
        qs = (self.q1, self.q2, self.q3)
        for name, q in zip(("q1", "q2", "q3"), qs):
            if not (math.isfinite(q) and q >= 0):
                raise JaxsusError(f"LQ weight {name} must be a finite number >= 0, got {q}")
        if not any(q > 0 for q in qs):
            raise JaxsusError("LQ weights must not all be 0 (nothing to minimise)")

    def metric_names(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """`(the controller's metrics, passive's)`: passive is not needed."""
        return ("rms_body_acc", "rms_susp_defl", "rms_tire_defl", "peak_susp_defl",
                "mean_abs_power"), ()

    def terms(self, metrics: Metrics, passive=None) -> dict:
        ms = lambda k: jnp.mean(getattr(metrics, k) ** 2)  # noqa: E731
        parts = {"lq_acc": self.q1 * ms("rms_body_acc"),
                 "lq_defl": self.q2 * ms("rms_susp_defl"),
                 "lq_tire": self.q3 * ms("rms_tire_defl")}
        J = parts["lq_acc"] + parts["lq_defl"] + parts["lq_tire"]
        return {"loss": J, "objective": J, **parts,
                "mean_abs_power_w": jnp.mean(metrics.mean_abs_power),
                "max_peak_susp_defl_m": jnp.max(metrics.peak_susp_defl)}

    def __call__(self, metrics: Metrics, passive=None):
        return self.terms(metrics, passive)["loss"]
