"""The tuning objective: a weighted sum of metrics relative to passive, plus constraint penalties.

For a batch of roads (docs/model.md section 12):

    L = w_acc J_acc + w_defl J_defl + w_tire J_tire + w_power P / P_ref [+ w_wk J_wk] + penalties,

J_x the mean over roads of the per-road ratio of RMS metric x to the passive
suspension on the same road (J_wk: the ISO 2631-1 Wk-weighted RMS body
acceleration, docs/model.md section 9; its term is left out when w_wk = 0, so
the loss is then exactly the four-weight one), P the mean |power| in W (passive has none, so it
is scaled by `POWER_REF_W`). The constraints, each as a relative value g <= 0:

- rattle space: the largest peak suspension deflection over the roads (every
  road, the true max, not a surrogate) within `rattle` m: g = peak / rattle - 1;
- road holding: J_tire <= 1 on average over the roads, held with a margin of
  `margin_se` standard errors of that mean (its spread over the training roads,
  so the margin shrinks as the batch grows): g = J_tire + z SE(J_tire) - 1;
- optional power budget: P <= `power_budget` W, with the same margin.

On the half car (metrics with a trailing corner axis, front and rear) every constraint
holds per corner: the rattle peak is the largest over roads and both corners, and the
road-holding and power constraints are each corner's (its mean over the roads plus its
margin), g the worse corner's (one multiplier per constraint, on the corner that binds).
The J_x terms average over the roads and both corners, and two more weights read the
body's own comfort metrics: `w_cg` the relative RMS heave acceleration at the centre of
mass (`rms_acc_cg`), `w_pitch` the relative RMS pitch acceleration (`rms_acc_pitch`);
`half_car_objective` gives the half car's defaults (docs/tuning.md).

They enter by an augmented Lagrangian (Powell-Hestenes-Rockafellar form for
inequalities) with multipliers lambda >= 0 and penalty mu:

    (1 / (4 mu)) (relu(lambda + 2 mu g)^2 - lambda^2),

which is mu relu(g)^2 (the fixed quadratic penalty) at lambda = 0. The tuning loop
updates lambda <- relu(lambda + `dual_step` g) after every step (`update_multipliers`),
so that a constraint that binds is held at g = 0 (on the training roads' average, up
to the margin) instead of being violated by lambda* / (2 mu) as under a fixed penalty.
`constraints="penalty"` keeps every multiplier 0: the fixed penalty.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp

from .._metrics import Metrics
from .._sharding import is_traced
from .._validate import JaxsusError

POWER_REF_W = 100.0  # W: scale of the power term (passive uses none)
DEFAULT_RATTLE = 0.075  # m (docs/model.md section 12.3)
DEFAULT_PENALTY = 100.0  # mu: a 10 % violation costs as much as 1 unit of relative RMS
DEFAULT_MARGIN_SE = 2.0  # standard errors: a mean constraint met at its bound holds on
# as many held-out roads with probability ~98 % (one-sided normal)
DEFAULT_DUAL_STEP = 20.0  # lambda per unit of g and step: a tenth of the classical 2 mu,
# because each step measures g on fresh (noisy) roads
CONSTRAINTS = ("rattle", "road_holding", "power")  # the multipliers' order
CONSTRAINT_METHODS = ("lagrangian", "penalty")
CORNER_NAMES = ("front", "rear")  # the half car's corners, in its metrics' order
# The half car's default loss weights (docs/tuning.md): the body's heave at the centre of
# mass and its pitch, each relative to passive, equally; the corners' constraints.
HALF_CAR_WEIGHTS = {"w_acc": 0.0, "w_cg": 1.0, "w_pitch": 1.0}


def half_car_objective(**kwargs) -> "Objective":
    """The half car's default `Objective`: `HALF_CAR_WEIGHTS` (w_cg = w_pitch = 1, w_acc = 0:
    the relative RMS heave acceleration at the centre of mass plus the relative RMS pitch
    acceleration), the constraints per corner; `kwargs` override any field."""
    return Objective(**{**HALF_CAR_WEIGHTS, **kwargs})


class Objective(eqx.Module):
    """Weights and constraints of the tuning loss (static configuration, SI units).

    **Fields:** `w_acc`, `w_defl`, `w_tire`, `w_power`, `w_wk`, `w_cg`, `w_pitch` (>= 0, not
    all 0; default comfort only: 1, 0, 0, 0, 0, 0, 0; `w_wk` weighs the relative Wk-weighted
    RMS body acceleration of ISO 2631-1; `w_cg` and `w_pitch`, the half car's only, its
    relative RMS heave acceleration at the centre of mass and RMS pitch acceleration);
    `rattle` m (> 0, default 0.075); `road_holding` (keep J_tire <= 1,
    default True); `power_budget` W (> 0) or None; `penalty` mu (> 0); `constraints`
    "lagrangian" (multipliers updated by the tuner, default) or "penalty" (the fixed
    quadratic penalty); `margin_se` z (>= 0, default 2): the mean constraints are held
    with z standard errors to spare; `dual_step` (> 0): the multiplier update's step.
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
    constraints: str = eqx.field(static=True, default="lagrangian")
    margin_se: float = eqx.field(static=True, default=DEFAULT_MARGIN_SE)
    dual_step: float = eqx.field(static=True, default=DEFAULT_DUAL_STEP)
    # the half car's body comfort (relative RMS heave at the CoM and pitch acceleration)
    w_cg: float = eqx.field(static=True, default=0.0)
    w_pitch: float = eqx.field(static=True, default=0.0)

    def __check_init__(self):
        ws = (self.w_acc, self.w_defl, self.w_tire, self.w_power, self.w_wk, self.w_cg,
              self.w_pitch)
        for name, w in zip(("w_acc", "w_defl", "w_tire", "w_power", "w_wk", "w_cg",
                            "w_pitch"), ws):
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
        if self.constraints not in CONSTRAINT_METHODS:
            raise JaxsusError(f"constraints must be one of {', '.join(CONSTRAINT_METHODS)}, "
                              f"got {self.constraints!r}")
        if not (math.isfinite(self.margin_se) and self.margin_se >= 0):
            raise JaxsusError(f"constraint margin must be >= 0 standard errors, got "
                              f"{self.margin_se}")
        if not (math.isfinite(self.dual_step) and self.dual_step > 0):
            raise JaxsusError(f"dual_step must be > 0, got {self.dual_step}")

    def metric_names(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """The metrics `terms` reads: `(the controller's, passive's)`, for `simulate`'s
        `metrics=`. The Wk-weighted one only when `w_wk` > 0: its filter is the costly part
        of a run (leaving it out makes tuning 1.2-1.4 x faster on CPU)."""
        wk = ("wk_rms_body_acc",) if self.w_wk else ()
        body = tuple(k for k, w in (("rms_acc_cg", self.w_cg), ("rms_acc_pitch", self.w_pitch))
                     if w)  # the half car's
        rel = ("rms_body_acc", "rms_susp_defl", "rms_tire_defl")
        # the range fractions are reported (history), never optimised: no gradient flows
        return (rel + ("peak_susp_defl", "mean_abs_power", "liftoff_fraction",
                       "end_stop_fraction") + wk + body, rel + wk + body)

    def terms(self, metrics: Metrics, passive: Metrics, multipliers=None) -> dict:
        """Every term of the loss (dimensionless) and the quantities behind the constraints,
        from per-road metrics of the controller and of passive on the same roads (at least
        `metric_names()`; `rel_wk_rms_body_acc` only where both have the Wk metric).
        `multipliers`: lambda, shape (3,) in `CONSTRAINTS` order (default 0: the fixed
        penalty). `g_*` are the constraint values (with the margin), `penalty_*` their
        augmented-Lagrangian terms. Called outside a trace it is one compiled program
        (`_compiled_terms`)."""
        if not is_traced(metrics, passive, multipliers):
            return _compiled_terms(self, metrics, passive, multipliers)
        rel = lambda k: jnp.mean(getattr(metrics, k) / getattr(passive, k))

        def se(x):  # standard error of the mean over the roads (0 for a single road)
            n = x.shape[0] if x.ndim else 1
            if n == 1:
                return 0.0 * jnp.sum(x)
            var = jnp.var(x, ddof=1)  # sqrt's derivative at 0 is infinite: where twice
            pos = var > 0
            return jnp.where(pos, jnp.sqrt(jnp.where(pos, var, 1.0)), 0.0) / math.sqrt(n)

        J = {"acc": rel("rms_body_acc"), "defl": rel("rms_susp_defl"),
             "tire": rel("rms_tire_defl")}
        has_wk = metrics.wk_rms_body_acc is not None and passive.wk_rms_body_acc is not None
        if has_wk:
            J["wk"] = rel("wk_rms_body_acc")
        power = jnp.mean(metrics.mean_abs_power)
        peak = jnp.max(metrics.peak_susp_defl)
        z = self.margin_se
        tire_ratio = metrics.rms_tire_defl / passive.rms_tire_defl
        corners = jnp.ndim(tire_ratio) == 2  # the half car: (roads, corners)
        per_corner = {}
        if corners:  # each corner's constraint; g the worse corner's
            def worst(x):  # per corner: mean over the roads plus z standard errors
                return jnp.max(jnp.stack([jnp.mean(x[:, c]) + (z * se(x[:, c]) if z else 0.0)
                                          for c in range(x.shape[1])]))
            g_tire = worst(tire_ratio) - 1.0
            g_power = (worst(metrics.mean_abs_power) / self.power_budget - 1.0
                       if self.power_budget is not None else 0.0 * power)
            for c, name in enumerate(CORNER_NAMES):
                per_corner[f"rel_rms_tire_defl_{name}"] = jnp.mean(tire_ratio[:, c])
                per_corner[f"max_peak_susp_defl_m_{name}"] = jnp.max(
                    metrics.peak_susp_defl[:, c])
                per_corner[f"mean_abs_power_w_{name}"] = jnp.mean(metrics.mean_abs_power[:, c])
            per_corner["worst_rel_rms_tire_defl"] = jnp.max(jnp.mean(tire_ratio, axis=0))
            per_corner["worst_mean_abs_power_w"] = jnp.max(
                jnp.mean(metrics.mean_abs_power, axis=0))
        else:
            g_tire = J["tire"] + (z * se(tire_ratio) if z else 0.0) - 1.0
            g_power = ((power + (z * se(metrics.mean_abs_power) if z else 0.0))
                       / self.power_budget - 1.0) if self.power_budget is not None \
                else 0.0 * power
        g = {"rattle": peak / self.rattle - 1.0, "road_holding": g_tire, "power": g_power}
        active = dict(zip(CONSTRAINTS, self.active()))
        lam = (jnp.zeros(len(CONSTRAINTS), power.dtype) if multipliers is None
               else jnp.asarray(multipliers, power.dtype))
        mu = self.penalty

        def lagrangian(gi, li):  # PHR: mu relu(g)^2 at lambda = 0
            return (jnp.maximum(li + 2.0 * mu * gi, 0.0) ** 2 - li ** 2) / (4.0 * mu)

        pen = {c: lagrangian(g[c], lam[i]) if active[c] else 0.0 * power
               for i, c in enumerate(CONSTRAINTS)}
        pen_rattle, pen_tire, pen_power = (pen[c] for c in CONSTRAINTS)
        objective = (self.w_acc * J["acc"] + self.w_defl * J["defl"] + self.w_tire * J["tire"]
                     + self.w_power * power / POWER_REF_W)
        if self.w_wk:  # static: with w_wk = 0 the loss (and its gradient) is bitwise as before
            if not has_wk:
                raise JaxsusError("w_wk > 0 needs wk_rms_body_acc in both runs' metrics")
            objective = objective + self.w_wk * J["wk"]
        for k, w in (("rms_acc_cg", self.w_cg), ("rms_acc_pitch", self.w_pitch)):
            if w:  # static, as w_wk
                if getattr(metrics, k) is None or getattr(passive, k) is None:
                    raise JaxsusError(f"w_{k.removeprefix('rms_acc_')} > 0 needs {k} in both "
                                      "runs' metrics (a half car's run)")
                J[k] = rel(k)
                objective = objective + w * J[k]
        out = {"loss": objective + pen_rattle + pen_tire + pen_power, "objective": objective,
               "rel_rms_body_acc": J["acc"], "rel_rms_susp_defl": J["defl"],
               "rel_rms_tire_defl": J["tire"]}
        if has_wk:
            out["rel_wk_rms_body_acc"] = J["wk"]
        for k in ("rms_acc_cg", "rms_acc_pitch"):
            if k in J:
                out[f"rel_{k}"] = J[k]
        out.update(per_corner)
        # the model's range (docs/model.md section 14), where the run computed it: a rattle
        # constraint judged on a run whose wheel keeps leaving the ground is not physics
        for k in ("liftoff_fraction", "end_stop_fraction"):
            if getattr(metrics, k) is not None:
                out[k] = jnp.mean(getattr(metrics, k))
        return {**out, "mean_abs_power_w": power,
                "max_peak_susp_defl_m": peak, "penalty_rattle": pen_rattle,
                "penalty_road_holding": pen_tire, "penalty_power": pen_power,
                **{f"g_{c}": g[c] if active[c] else 0.0 * power for c in CONSTRAINTS}}

    def __call__(self, metrics: Metrics, passive: Metrics, multipliers=None):
        """The scalar loss."""
        return self.terms(metrics, passive, multipliers)["loss"]

    def active(self) -> tuple[bool, ...]:
        """Which of `CONSTRAINTS` this objective imposes."""
        return (True, self.road_holding, self.power_budget is not None)

    def update_multipliers(self, multipliers, terms):
        """lambda <- relu(lambda + dual_step g) for each imposed constraint, from `terms`
        (those of `terms`, or their mean over a population); unchanged (0) with
        `constraints="penalty"`. Works on numpy and JAX arrays alike."""
        lam = jnp.asarray(multipliers)
        if self.constraints == "penalty":
            return lam
        g = jnp.stack([jnp.asarray(terms[f"g_{c}"], lam.dtype) for c in CONSTRAINTS])
        on = jnp.asarray(self.active())
        return jnp.where(on, jnp.maximum(lam + self.dual_step * g, 0.0), 0.0)

    def violation(self, terms):
        """The sum of relu(g) over the imposed constraints (0: every one met), from `terms`
        (arrays broadcast: one value per candidate)."""
        return sum(jnp.maximum(jnp.asarray(terms[f"g_{c}"]), 0.0)
                   for c, on in zip(CONSTRAINTS, self.active()) if on)

    def constraint_report(self, values: dict) -> dict:
        """Each imposed constraint's value against its bound (no margin: the constraint as
        stated), from `values` with keys `max_peak_susp_defl_m` (m), `rel_rms_tire_defl`
        (mean ratio to passive) and `mean_abs_power_w` (W), e.g. the held-out terms (for
        the half car `worst_rel_rms_tire_defl` and `worst_mean_abs_power_w`, the worse
        corner's, take their place where present).
        Returns {name: {"value", "bound", "unit", "holds", "margin"}}, margin the
        fraction of the bound to spare (negative: violated by that much)."""
        # the half car's: the worse corner's (`worst_*`, where `terms` gave them)
        rows = {"rattle": (values["max_peak_susp_defl_m"], self.rattle, "m"),
                "road_holding": (values.get("worst_rel_rms_tire_defl",
                                            values["rel_rms_tire_defl"]), 1.0,
                                 "RMS tire deflection / passive"),
                "power": (values.get("worst_mean_abs_power_w", values["mean_abs_power_w"]),
                          self.power_budget, "W")}
        return {c: {"value": float(rows[c][0]), "bound": float(rows[c][1]), "unit": rows[c][2],
                    "holds": bool(float(rows[c][0]) <= float(rows[c][1])),
                    "margin": float(1.0 - float(rows[c][0]) / float(rows[c][1]))}
                for c, on in zip(CONSTRAINTS, self.active()) if on}


@eqx.filter_jit
def _compiled_terms(objective, metrics, passive, multipliers):
    """`objective.terms(...)` as one program. Eager, each of its few dozen jnp operations on
    metrics sharded over several CPU devices is a program of its own over all of them, and
    more than 32 of those queued between two reads can deadlock XLA's CPU runtime
    (docs/performance.md, "Sharded runs"); inside the tuning step's trace the terms are
    traced in place."""
    return objective.terms(metrics, passive, multipliers)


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

    def terms(self, metrics: Metrics, passive=None, multipliers=None) -> dict:
        """The loss and its three parts (no constraints: `multipliers` is ignored). Called
        outside a trace it is one compiled program (`_compiled_terms`)."""
        if not is_traced(metrics):
            return _compiled_terms(self, metrics, None, None)
        ms = lambda k: jnp.mean(getattr(metrics, k) ** 2)  # noqa: E731
        parts = {"lq_acc": self.q1 * ms("rms_body_acc"),
                 "lq_defl": self.q2 * ms("rms_susp_defl"),
                 "lq_tire": self.q3 * ms("rms_tire_defl")}
        J = parts["lq_acc"] + parts["lq_defl"] + parts["lq_tire"]
        return {"loss": J, "objective": J, **parts,
                "mean_abs_power_w": jnp.mean(metrics.mean_abs_power),
                "max_peak_susp_defl_m": jnp.max(metrics.peak_susp_defl)}

    def __call__(self, metrics: Metrics, passive=None, multipliers=None):
        """The scalar loss."""
        return self.terms(metrics, passive)["loss"]

    def active(self) -> tuple[bool, ...]:
        """No constraint is imposed."""
        return (False, False, False)

    def update_multipliers(self, multipliers, terms):
        """No constraints: the multipliers stay as they are."""
        return jnp.asarray(multipliers)

    def violation(self, terms):
        """No constraints: 0."""
        return 0.0 * jnp.asarray(terms["loss"])

    def constraint_report(self, values: dict) -> dict:
        """No constraints: an empty report."""
        return {}
