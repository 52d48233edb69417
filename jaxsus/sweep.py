"""Sensitivity sweeps: one parameter over many values, with d(metric)/d(parameter) at each.

A thin transformation of the one `simulate`: the parameter is set with
`eqx.tree_at`, `jax.jvp` with a unit tangent gives the metrics (the primal)
and their derivatives (the tangent) in one forward pass, and `jax.vmap` over
the values runs every value on every road as one compiled batch (`simulate`
itself vmaps, and shards over devices, along the roads).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._metrics import ALL_METRIC_UNITS, RANGE_METRICS, metric_names_for, metric_shape
from ._range import warn_if_out_of_range
from ._model import Model
from ._progress import Progress
from ._simulate import simulate
from ._soil import Soil
from .rut_soil import RutTerrain
from ._validate import JaxsusError, check_roads, warn
from .controllers import VIC, Passive
# Aliased: not this module's own API (docs/api.md lists every public module constant).
from .controllers.vic import DEFAULT_M_MAX as _M_MAX, VIC_KEYS as _VIC_FIELDS
from .controllers.vic import VIC_UNITS as _VIC_UNITS

DEFAULT_SWEEP_BATCH = 4096  # (value, road) runs per compiled call; past ~1000 throughput is flat

# The VIC keys of docs/model.md section 4 that are numbers (the ranges are pairs).
VIC_PARAMS = tuple(k for k in _VIC_FIELDS if not k.endswith("_range"))
VEHICLE_PARAMS = ("vehicle.m_s", "vehicle.m_u", "vehicle.k_s", "vehicle.c_s", "vehicle.k_t")
# The half car's (`HalfCar`): the body's mass, pitch inertia, centre of mass (l_f with
# l_r = L - l_f, or l_r with l_f = L - l_r) and wheelbase (l_f / L kept), and the corners'
# m_u, k_s, c_s, k_t (both corners the same value).
HALF_CAR_VEHICLE_PARAMS = ("vehicle.M", "vehicle.I_y", "vehicle.l_f", "vehicle.l_r",
                           "vehicle.L", "vehicle.m_u", "vehicle.k_s", "vehicle.c_s",
                           "vehicle.k_t")
SOIL_PARAMS = ("soil.n", "soil.k_c", "soil.k_phi")
SWEEP_PARAMS = VIC_PARAMS + VEHICLE_PARAMS + SOIL_PARAMS + tuple(
    k for k in HALF_CAR_VEHICLE_PARAMS if k not in VEHICLE_PARAMS)
# The wheelbase is static (it sets the delay N_L in whole samples): swept value by value,
# without a derivative (the metrics depend on L only through N_L: piecewise constant).
STATIC_PARAMS = ("vehicle.L",)

PARAM_UNITS = {**{k: _VIC_UNITS[k] for k in VIC_PARAMS},
               "vehicle.m_s": "kg", "vehicle.m_u": "kg", "vehicle.k_s": "N/m",
               "vehicle.c_s": "N s/m", "vehicle.k_t": "N/m",
               "soil.n": "1", "soil.k_c": "N/m^(n+1)", "soil.k_phi": "N/m^(n+2)",
               "vehicle.M": "kg", "vehicle.I_y": "kg m^2", "vehicle.l_f": "m",
               "vehicle.l_r": "m", "vehicle.L": "m"}


def sweep_params_for(vehicle) -> tuple[str, ...]:
    """The parameters `sweep` takes for `vehicle`: the VIC's, the vehicle's (the quarter
    car's `VEHICLE_PARAMS` or the half car's `HALF_CAR_VEHICLE_PARAMS`) and the soil's."""
    veh = HALF_CAR_VEHICLE_PARAMS if vehicle.n_corners > 1 else VEHICLE_PARAMS
    return VIC_PARAMS + veh + SOIL_PARAMS

# What --fixed-impedance zeroes: K_d, M_d, C_d are then the (clipped) base values.
ADAPTATION_GAINS = ("alpha", "beta", "gamma", "lambda", "epsilon")

# Where each parameter lives in a `Model`: the path of modules, then the field.
_PATHS = {**{k: (("controller",), _VIC_FIELDS[k]) for k in VIC_PARAMS},
          "vehicle.m_s": (("vehicle",), "m_s"), "vehicle.m_u": (("vehicle",), "m_u"),
          "vehicle.k_s": (("vehicle",), "k_s"), "vehicle.c_s": (("vehicle",), "c_s"),
          "vehicle.k_t": (("vehicle", "tire"), "k_t"),
          "soil.n": (("terrain",), "n"), "soil.k_c": (("terrain",), "k_c"),
          "soil.k_phi": (("terrain",), "k_phi"),
          "vehicle.M": (("vehicle",), "M"), "vehicle.I_y": (("vehicle",), "I_y"),
          "vehicle.l_f": (("vehicle",), "l_f"), "vehicle.l_r": (("vehicle",), "l_r"),
          "vehicle.L": (("vehicle",), "L")}
# Moving the centre of mass at a fixed wheelbase: the other arm follows.
_OTHER_ARM = {"vehicle.l_f": "l_r", "vehicle.l_r": "l_f"}


def _set(model, param: str, value):
    """`model` with the leaf of `param` set to `value` (traced; the half car's arms keep
    l_f + l_r = L)."""
    if param in _OTHER_ARM:
        name, other = _PATHS[param][1], _OTHER_ARM[param]
        return eqx.tree_at(lambda m: (getattr(m.vehicle, name), getattr(m.vehicle, other)),
                           model, (value, model.vehicle.L - value))
    return eqx.tree_at(_getter(param, model), model, value)


def _path(param: str, model) -> tuple[tuple[str, ...], str]:
    """Where `param` lives in `model`: the rut soil's Bekker soil is the terrain's
    `rut.soil`, the memoryless one the terrain itself."""
    path, name = _PATHS[param]
    if param in SOIL_PARAMS and isinstance(model.terrain, RutTerrain):
        path = ("terrain", "rut", "soil")
    return path, name


def _getter(param: str, model):
    path, name = _path(param, model)

    def get(model):
        obj = model
        for p in path:
            obj = getattr(obj, p)
        return getattr(obj, name)
    return get


def _replaced(model: Model, param: str, value) -> Model:
    """`model` with `param` = `value`, rebuilt through the constructors so that every
    construction check (ranges, warnings) of the library applies to the value."""
    path, name = _path(param, model)
    if param in _OTHER_ARM:
        veh = model.vehicle
        v = dataclasses.replace(veh, **{name: value, _OTHER_ARM[param]: veh.L - value})
        return dataclasses.replace(model, vehicle=v)
    if param == "vehicle.L":  # the centre of mass at the same fraction of the wheelbase
        veh = model.vehicle
        frac = float(veh.l_f) / veh.L
        v = dataclasses.replace(veh, L=value, l_f=frac * value, l_r=(1.0 - frac) * value)
        return dataclasses.replace(model, vehicle=v)

    def rebuild(obj, rest):
        if not rest:
            return dataclasses.replace(obj, **{name: value})
        return dataclasses.replace(obj, **{rest[0]: rebuild(getattr(obj, rest[0]), rest[1:])})
    return rebuild(model, path)


def fixed_impedance(vic: VIC) -> VIC:
    """`vic` with every adaptation gain (alpha, beta, gamma, lambda, epsilon) 0: constant
    K_d, M_d, C_d (the base values, clipped to their ranges), the paper's Figs 7-9 setting."""
    return dataclasses.replace(vic, **{_VIC_FIELDS[k]: 0.0 for k in ADAPTATION_GAINS})


def check_param(model: Model, param: str, *, fixed: bool = False) -> None:
    """`JaxsusError` unless `param` can be swept on `model` (a VIC key needs a VIC, a soil
    key soft soil; a gain cannot be swept with the gains fixed at 0)."""
    valid = sweep_params_for(model.vehicle)
    if param not in valid:
        what = "the half car" if model.vehicle.n_corners > 1 else "the quarter car"
        if param not in SWEEP_PARAMS:
            raise JaxsusError(f"unknown sweep parameter {param!r}; valid: {', '.join(valid)}")
        raise JaxsusError(f"sweep parameter {param!r} does not apply to {what}; valid for "
                          f"{what}: {', '.join(valid)}")
    if param in VIC_PARAMS and not isinstance(model.controller, VIC):
        raise JaxsusError(f"parameter {param} belongs to the VIC; the controller is "
                          f"{type(model.controller).__name__} (use --controller vic)")
    if param in SOIL_PARAMS and not isinstance(model.terrain, (Soil, RutTerrain)):
        raise JaxsusError(f"parameter {param} needs soft soil; the terrain is rigid "
                          "(use --terrain soft or rut)")
    if fixed and not isinstance(model.controller, VIC):
        raise JaxsusError("fixed impedance applies only to the VIC controller")
    if fixed and param in ADAPTATION_GAINS:
        raise JaxsusError(f"fixed impedance sets {param} to 0: it cannot be swept as well")


@dataclass(frozen=True)
class SweepResult:
    """What `sweep` returns (numpy arrays, SI units).

    **Fields:**
    - `param`, `unit`: the swept parameter and its unit.
    - `values`: `(n_values,)`.
    - `metrics`: metric name (every one of `METRIC_NAMES`; the half car's: also
      `HALF_CAR_METRICS`, per-corner ones with a trailing corner axis) -> `(n_values,
      n_roads[, 2])`.
    - `gradient`: the same names -> d metric / d param, `(n_values, n_roads)`, metric
      unit per parameter unit.
    - `passive`: the same names -> `(n_roads,)`, the passive car of the unswept model
      (same vehicle, terrain and roads).
    - `fixed_impedance`: whether the adaptation gains were 0.
    """

    param: str
    unit: str
    values: np.ndarray
    metrics: dict
    gradient: dict
    passive: dict
    fixed_impedance: bool = False
    info: dict = field(default_factory=dict)

    def relative(self, name: str) -> np.ndarray:
        """metric / passive per road, `(n_values, n_roads)`."""
        return self.metrics[name] / self.passive[name][None, :]

    def relative_gradient(self, name: str) -> np.ndarray:
        """d(metric / passive)/d param per road, `(n_values, n_roads)` (passive is fixed)."""
        return self.gradient[name] / self.passive[name][None, :]

    def to_json(self) -> dict:
        """The `jaxsus sweep --json` object: `param`, `values`, `metrics`, `gradient` (name ->
        list over values of lists over roads), `passive` (name -> list over roads), plus
        `unit`, `units`, `fixed_impedance` and `info`."""
        def lists(d):
            return {k: np.asarray(v, np.float64).tolist() for k, v in d.items()}
        return {"param": self.param, "unit": self.unit,
                "values": np.asarray(self.values, np.float64).tolist(),
                "metrics": lists(self.metrics), "gradient": lists(self.gradient),
                "passive": lists(self.passive),
                "units": {k: ALL_METRIC_UNITS[k] for k in self.metrics},
                "fixed_impedance": self.fixed_impedance, "info": dict(self.info)}


@eqx.filter_jit
def _value_batch(model, roads, values, param, devices):
    """Metrics and their tangents for every value x road: vmap over values of the jvp of
    `simulate` (which batches and shards the roads itself)."""
    def metrics_at(v):
        return simulate(_set(model, param, v), roads, throw=False, devices=devices).metrics

    def one(v):
        return jax.jvp(metrics_at, (v,), (jnp.ones_like(v),))
    return jax.vmap(one)(values)


def _hashable_devices(devices):
    if devices is None or isinstance(devices, str):
        return devices
    return tuple(devices)  # filter_jit needs a static argument it can hash


def sweep(model: Model, roads, param: str, values, *, fixed: bool = False,
          batch_size: int = DEFAULT_SWEEP_BATCH, progress: bool = False,
          devices="auto") -> SweepResult:
    """Sweep one parameter of `model` over `values` on every road, with the derivative.

    **Arguments:**
    - `model`: the base `Model`; `param` replaces one of its leaves.
    - `roads`: `(n_roads, n_steps)` (or `(n_steps,)`) elevations, m, one per period; the
      run's dtype is theirs.
    - `param`: a VIC key of docs/model.md section 4 (`M_base` ... `a_ref`; needs a `VIC`),
      `vehicle.m_s`, `vehicle.m_u`, `vehicle.k_s`, `vehicle.c_s`, `vehicle.k_t` (the
      tire's), or `soil.n`, `soil.k_c`, `soil.k_phi` (needs soft soil: a `Soil`, or a
      `RutTerrain`, where they are its Bekker soil's). See `SWEEP_PARAMS`.
      On a `HalfCar` (`sweep_params_for`): `vehicle.M`, `vehicle.I_y`, `vehicle.l_f` (l_r =
      L - l_f), `vehicle.l_r` (l_f = L - l_r), `vehicle.L` (l_f / L kept; static: one run
      per value on the same periods, gradient NaN) and the corners' `vehicle.m_u`,
      `vehicle.k_s`, `vehicle.c_s`, `vehicle.k_t` (both corners); roads hold N_L more
      samples than periods, at the car's speed.
    - `values`: 1-D, SI units; each is checked by the same constructor checks as a model
      built with it (e.g. masses > 0, soil.n in (0, 3)).
    - `fixed`: fixed impedance, the paper's Figs 7-9 setting: the VIC's adaptation gains
      alpha, beta, gamma, lambda, epsilon set to 0 (`fixed_impedance`).
    - `batch_size`: most (value, road) runs per compiled call. All of them run as one
      batch when they fit; otherwise values (and, if needed, roads) are split into
      equal, padded chunks (one compilation) with a progress bar if `progress`.
    - `devices`: as in `simulate`.

    **Returns:** `SweepResult`. A run that diverges keeps non-finite metrics and a
    `RuntimeWarning` names its value; if every run diverges that is a `JaxsusError`.

    Forward mode (`jax.jvp`, one tangent) costs about twice a plain run and no memory
    along the roads, so long roads need no checkpointing. Parameters that enter through
    a clip (a VIC base outside its range, say) have derivative 0 where clipped.
    """
    from .vehicles.convoy import refuse_convoy
    refuse_convoy(getattr(model, "vehicle", None), "sweep")
    if not isinstance(model, Model):
        raise JaxsusError(f"model must be a jaxsus Model, got {type(model).__name__}")
    check_param(model, param, fixed=fixed)
    vals = np.atleast_1d(np.asarray(values, dtype=np.float64))
    if vals.ndim != 1 or vals.size < 1:
        raise JaxsusError(f"values must be a non-empty 1-D list of numbers, got shape "
                          f"{vals.shape}")
    if not np.all(np.isfinite(vals)):
        raise JaxsusError(f"values of {param} must be finite, got {vals.tolist()}")
    if int(batch_size) != batch_size or batch_size < 1:
        raise JaxsusError(f"batch_size must be an integer >= 1, got {batch_size!r}")
    if fixed:
        model = dataclasses.replace(model, controller=fixed_impedance(model.controller))
    for v in vals:  # the library's own checks, value by value, before anything runs
        _replaced(model, param, float(v))
    if fixed and param in ("M_base", "C_base", "K_base"):
        _warn_if_clipped(model, param, vals)

    roads = check_roads(roads, batch=True)
    # JAX roads too (check_roads checks numpy ones): the runs below do not throw
    if isinstance(roads, jax.Array) and not bool(jnp.all(jnp.isfinite(roads))):
        raise JaxsusError("roads contain NaN or inf")
    roads = jnp.asarray(roads)
    n_roads = roads.shape[0]
    n_values = vals.size
    devs = _hashable_devices(devices)

    passive = simulate(dataclasses.replace(model, controller=Passive()), roads, throw=False,
                       devices=devices, range_warning=False).metrics.as_dict()
    names = metric_names_for(model.vehicle, model.terrain)  # the rut soil's: more
    shape = {k: metric_shape(k, model.vehicle) for k in names}
    if param in STATIC_PARAMS:
        return _static_sweep(model, roads, param, vals, passive, names, shape, fixed, devices)

    # Tiles of rb roads x vb values; the last of each is padded (a repeated road or
    # value, dropped afterwards), so every call has one shape and compiles once.
    rb = min(n_roads, int(batch_size))
    vb = max(1, min(n_values, int(batch_size) // rb))
    n_rt, n_vt = math.ceil(n_roads / rb), math.ceil(n_values / vb)
    metrics = {k: np.empty((n_values, n_roads) + shape[k]) for k in names}
    grads = {k: np.empty((n_values, n_roads) + shape[k]) for k in names}
    bar = Progress(n_values * n_roads, f"sweep {param}", "runs",
                   enabled=progress and n_rt * n_vt > 1, every_s=5.0)
    done = 0
    try:
        for i in range(n_rt):
            r0, r1 = i * rb, min(n_roads, (i + 1) * rb)
            rt = roads[r0:r1]
            if rt.shape[0] < rb:
                rt = jnp.concatenate([rt, jnp.repeat(rt[-1:], rb - rt.shape[0], axis=0)])
            for j in range(n_vt):
                v0, v1 = j * vb, min(n_values, (j + 1) * vb)
                vt = np.concatenate([vals[v0:v1], np.repeat(vals[v1 - 1], vb - (v1 - v0))])
                prim, tang = _value_batch(model, rt, jnp.asarray(vt, roads.dtype), param, devs)
                for k in names:
                    metrics[k][v0:v1, r0:r1] = np.asarray(getattr(prim, k))[:v1 - v0, :r1 - r0]
                    grads[k][v0:v1, r0:r1] = np.asarray(getattr(tang, k))[:v1 - v0, :r1 - r0]
                done += (v1 - v0) * (r1 - r0)
                bar.update(done)
    finally:
        bar.close()

    return _finish(model, roads, param, vals, metrics, grads, passive, fixed, n_rt * n_vt)


def _finish(model, roads, param, vals, metrics, grads, passive, fixed, calls,
            derivative=True) -> SweepResult:
    _report_nonfinite(param, vals, metrics, grads if derivative else metrics)
    # the model's range: one warning for every (value, road) run together
    fin = np.all([_per_run(np.isfinite(v)) for v in metrics.values()], axis=0)
    warn_if_out_of_range({k: metrics[k][fin] for k in RANGE_METRICS}, model.vehicle,
                         what="run")
    info = {"n_roads": int(roads.shape[0]),
            "n_steps": int(roads.shape[1]) - model.vehicle.delay_steps,
            "dt_s": float(model.dt), "controller": type(model.controller).__name__,
            "terrain": getattr(model.terrain, "name", "rigid"),
            "compiled_calls": calls}
    if model.vehicle.n_corners > 1:
        info["vehicle"] = model.vehicle.describe()
    return SweepResult(param=param, unit=PARAM_UNITS[param], values=vals, metrics=metrics,
                       gradient=grads, passive=passive, fixed_impedance=bool(fixed), info=info)


def _per_run(x):
    """(values, roads[, corners]) -> (values, roads): all over the half car's corners."""
    x = np.asarray(x)
    return x if x.ndim == 2 else x.all(axis=tuple(range(2, x.ndim)))


def _static_sweep(model, roads, param, vals, passive, names, shape, fixed, devices):
    """A static parameter (the half car's wheelbase L): one `simulate` per value, each on
    the same periods (the roads trimmed so that n - N_L is the shortest wheelbase's), no
    derivative (NaN: the metrics are piecewise constant in L, through N_L); passive is the
    unswept car's on the same periods."""
    models = [_replaced(model, param, float(v)) for v in vals]
    # every value's and the unswept car's (passive's) periods the same
    n_max = max([m.vehicle.delay_steps for m in models] + [model.vehicle.delay_steps])
    n = roads.shape[1]
    if n <= n_max:
        raise JaxsusError(f"the roads hold {n} samples; the longest wheelbase swept needs more "
                          f"than N_L = {n_max}")
    metrics = {k: np.empty((vals.size, roads.shape[0]) + shape[k]) for k in names}
    for i, m in enumerate(models):
        r = roads[:, :n - n_max + m.vehicle.delay_steps]
        out = simulate(m, r, throw=False, devices=devices, range_warning=False).metrics
        for k in names:
            metrics[k][i] = np.asarray(getattr(out, k))
    grads = {k: np.full_like(v, np.nan) for k, v in metrics.items()}
    info_roads = roads[:, :n - n_max + model.vehicle.delay_steps]
    # passive of the unswept car on the same periods
    passive = simulate(dataclasses.replace(model, controller=Passive()), info_roads,
                       throw=False, devices=devices, range_warning=False).metrics.as_dict()
    res = _finish(model, info_roads, param, vals, metrics, grads, passive, fixed, len(models),
                  derivative=False)
    res.info["derivative"] = ("none: the wheelbase sets N_L = round(L / (v dt)) whole samples "
                              "(gradient NaN)")
    return res


def _warn_if_clipped(model: Model, param: str, vals: np.ndarray) -> None:
    """With fixed impedance a base outside its admissible range is clipped: flat curve,
    derivative 0 there. Say so rather than let it look like physics."""
    vic = model.controller
    lo, hi = {"K_base": lambda: vic.K_range, "C_base": lambda: vic.C_range,
              "M_base": lambda: (model.vehicle.m_s, _M_MAX) if vic.M_range is None
              else vic.M_range}[param]()
    lo, hi = float(lo), float(hi)
    out = vals[(vals < lo) | (vals > hi)]
    if out.size:
        warn(f"{param} value(s) {', '.join(f'{v:g}' for v in out)} lie outside the VIC's "
             f"admissible range [{lo:g}, {hi:g}] {PARAM_UNITS[param]}: the impedance is clipped "
             "there (flat curve, derivative 0)")


def _report_nonfinite(param, vals, metrics, grads) -> None:
    ok = np.all([_per_run(np.isfinite(metrics[k]) & np.isfinite(grads[k])) for k in metrics],
                axis=0)  # (n_values, n_roads)
    if ok.all():
        return
    if not ok.any():
        raise JaxsusError(f"every run of the {param} sweep diverged (non-finite metrics: check "
                          "dt, gains and ranges)")
    bad = np.unique(vals[~ok.all(axis=1)])
    warn(f"{param} sweep: non-finite metrics or derivatives (a diverged run) at value(s) "
         f"{', '.join(f'{v:g}' for v in bad)}; those entries are NaN/inf")


PLOT_METRICS = (("rms_body_acc", "RMS body acceleration"),
                ("rms_susp_defl", "RMS suspension deflection"))
# The half car's: its body's heave at the centre of mass and its pitch (one value per road).
HALF_CAR_PLOT_METRICS = (("rms_acc_cg", "RMS heave acceleration at the CoM"),
                         ("rms_acc_pitch", "RMS pitch acceleration"))


def plot_metrics_for(result) -> tuple:
    """The two metrics `plot_sweep` and `jaxsus sweep` show: `PLOT_METRICS`, or for a half
    car's sweep `HALF_CAR_PLOT_METRICS`."""
    return HALF_CAR_PLOT_METRICS if "rms_acc_cg" in result.metrics else PLOT_METRICS


def _tangent_halfwidth(x: np.ndarray) -> float:
    """Half-length of a tangent mark along x: a third of the closest spacing."""
    gaps = np.diff(np.unique(x))
    if gaps.size:
        return float(gaps.min()) / 3.0
    return 0.05 * abs(float(x[0])) or 0.05


def plot_sweep(results, path: str, *, title: str | None = None) -> str:
    """Relative RMS body acceleration and suspension deflection (% of passive) against the
    parameter: mean over roads, 5-95 % band, and the tangent from the jvp at every value.

    `results`: a `SweepResult`, or `[(label, SweepResult), ...]` of one parameter drawn
    together (e.g. fixed impedance and adaptive). Writes a PNG; returns `path`.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from ._io import ensure_parent

    if isinstance(results, SweepResult):
        results = [("fixed impedance" if results.fixed_impedance else
                    results.info.get("controller", "controller"), results)]
    param, unit = results[0][1].param, results[0][1].unit
    if any(r.param != param for _, r in results):
        raise JaxsusError("plot_sweep draws one parameter at a time")
    fig = Figure(figsize=(11, 4.3), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2)
    colors = ("tab:red", "tab:blue", "tab:green", "tab:purple")
    for ax, (name, label) in zip(axes, plot_metrics_for(results[0][1])):
        for (lab, r), c in zip(results, colors):
            x = r.values
            rel = 100 * r.relative(name)  # (values, roads)
            slope = 100 * np.mean(r.relative_gradient(name), axis=1)  # of the mean curve
            mean = rel.mean(axis=1)
            lo, hi = np.percentile(rel, [5, 95], axis=1)
            ax.fill_between(x, lo, hi, color=c, alpha=0.15, lw=0,
                            label=f"{lab}: 5-95 % of {rel.shape[1]} roads")
            ax.plot(x, mean, "o-", color=c, ms=4, lw=1.2, label=f"{lab}: mean")
            h = _tangent_halfwidth(x)
            for k, (xi, yi, si) in enumerate(zip(x, mean, slope)):
                ax.plot([xi - h, xi + h], [yi - si * h, yi + si * h], color="k", lw=1.6,
                        label="tangent d/d" + param + " (jvp)" if (k == 0 and c == colors[0])
                        else None)
        ax.axhline(100, color="0.5", lw=0.8, ls="--", label="passive")
        ax.set(xlabel=f"{param} [{unit}]", ylabel=f"{label} [% of passive]",
               title=f"{label} vs {param}")
        ax.legend(fontsize=7)
    r0 = results[0][1]
    fig.suptitle(title or (f"jaxsus sweep: {param} on {r0.info.get('terrain', '')} terrain, "
                           f"{r0.info.get('n_roads', '')} roads x "
                           f"{r0.info.get('n_steps', 0) * r0.info.get('dt_s', 0):g} s"))
    fig.savefig(ensure_parent(path), dpi=110)
    return path
