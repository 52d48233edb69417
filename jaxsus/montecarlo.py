"""Monte Carlo over road classes, speeds, terrains and controllers (`jaxsus montecarlo`).

Every combination runs on the same N road realisations (common random numbers):
realisation i of every class and speed is drawn from `fold_in(PRNGKey(seed), i)`,
so it is road i of `generate_roads(seed, iso_road(class, speed), ...)`, and since
the road is sigma(G_d, v) times one normalised Ornstein-Uhlenbeck path
(docs/model.md section 3.2), classes and speeds differ by a scale factor only.
Passive is always run (rows are emitted only when asked for): relative metrics
are the mean of per-road ratios to passive on the same road and terrain
(docs/model.md section 12.1).

**Memory.** Roads are never stored. Each batch of roads is simulated segment by
segment: a segment's samples come from `road_stream_next` (bit for bit those of
`generate_roads`) and `_simulate.run` (simulate's own runner) reads them from that
road source, carrying the simulation state and the stream from one segment to the next.
Memory is one batch x one segment, whatever the road length or count (plus the
per-road metrics, a few floats per road and combination).

**Reuse.** The physics is the one `init_state`/`step` and the metric observers;
the loop is `_simulate.run`, the one `simulate` runs, fed from the road stream
instead of an array (a test checks each row against `simulate` on `generate_roads`). Batches
shard over local devices with `_sharding.run_sharded`, and the checkpoint is
`_checkpoint`'s (atomic `.npz`, fingerprint of models, roads and code).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import warnings
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._actuator import Actuator
from ._batches import DEFAULT_BATCH_SIZE
from ._checkpoint import fingerprint, resume_or_start, save
from ._io import ensure_parent, json_safe
from ._metrics import RANGE_METRICS, metric_names, metric_shape
from ._range import warn_if_out_of_range
from ._model import DEFAULT_DT, TERRAINS, Model
from .vehicles import Vehicle
from .vehicles.half_car import flatten_corners
from ._progress import Progress
from ._road import (
    DEFAULT_F_MIN,
    ISO_CLASSES,
    iso_road,
    n_steps_for,
    road_stream,
    road_stream_next,
)
from ._sharding import resolve_devices, road_mesh, run_sharded
from ._simulate import cast_model, lookahead_source, lookahead_steps, metrics_of
from ._soil import DEFAULT_SOIL, AbstractTerrain, Rigid, get_soil
from ._stats import mean_ci, t975 as t975  # t975: this module's API before _stats existed
from ._validate import JaxsusError
from .controllers import CONTROLLERS, DEFAULT_C_SKY, PAPER_WEIGHTS, VIC, make_controller
from .rut_soil import RutSoil, RutTerrain

DEFAULT_CLASSES = ("A", "B", "C", "D", "E")
DEFAULT_SPEEDS = (10.0, 20.0, 30.0)  # m/s
DEFAULT_TERRAINS = ("rigid", "soft")
DEFAULT_CONTROLLERS = ("passive", "lqr", "vic")
DEFAULT_SEGMENT = 1000  # periods per road segment: memory ~ batch x segment
REFERENCE = "passive"
RUT = "rut"  # the soil with memory: a terrain choice beside TERRAINS
MC_TERRAINS = TERRAINS + (RUT,)

@dataclasses.dataclass(frozen=True)
class MonteCarloResult:
    """Output of `montecarlo`.

    **Fields:**
    - `rows`: one dict per (class, speed, terrain, controller) asked for, in that nesting
      order (a half car's per-corner metrics as NAME_front and NAME_rear): `class`,
      `speed` (m/s), `terrain`, `controller`, `n_roads` (roads with
      finite metrics for this controller and passive), `mean` (metric -> SI value),
      `ci95` (metric -> [lo, hi], Student-t interval of the mean; None for one road),
      `relative_to_passive` (metric -> mean of per-road ratios; None where passive is
      0 on some road, e.g. power and force).
    - `metrics`: `(class, speed, terrain, controller)` -> metric -> per-road numpy array
      `(n_roads,)` (the half car's per-corner ones `(n_roads, 2)`; passive included even
      when not asked for).
    - `config`: the run's settings (JSON-ready).
    """

    rows: list
    metrics: dict
    config: dict

    def to_json(self) -> dict:
        """`{"rows": [...], "config": {...}}` with NaN as None (valid JSON)."""
        return {"rows": json_safe(self.rows), "config": self.config}


def _end_stops(vehicle) -> dict | None:
    """The vehicle's end stops for the config record: None, or travel (m), stiffness (N/m)."""
    es = vehicle.end_stop
    if es is None:
        return None
    k = es.stiffness if es.stiffness is not None else 10.0 * vehicle.k_s
    return {"travel_m": float(es.travel), "stiffness_n_per_m": float(k)}


def rut_config(rut: RutSoil, terrains) -> dict:
    """The rut soil's settings for a JSON record (SI units): its soil, k_0 (Pa/m), A_u
    (Pa/m^2), the viscous R (Pa s/m, only where > 0), the largest cell asked for (m) and,
    per `RutTerrain` in `terrains` (one per speed), the speed (m/s), sub-steps per period
    and the cell used (m)."""
    return {"soil": rut.soil.name, "unloading_stiffness_pa_per_m": float(rut.k_0),
            "unloading_slope_pa_per_m2": float(rut.A_u), "cell_size_max_m": rut.cell_size,
            # the default (0, off): absent, as the records made before the option
            **({"soil_damping_pa_s_per_m": float(rut.damping)} if float(rut.damping) > 0
               else {}),
            "grids": [{"speed_m_s": t.speed, "n_sub": t.n_sub, "cell_size_m": t.cell_size,
                       **({"enveloping": True} if t.enveloping else {})}  # the default: absent
                      for t in terrains]}


def stream_source(road, key, i, dt, dtype):
    """The road source of realisation `i` (see `_simulate.run`): samples drawn segment by
    segment from the road stream (never stored), in the run's `dtype`."""
    def next_(stream, length):
        stream, z = road_stream_next(stream, road, length, dt)
        return stream, z.astype(dtype)

    return road_stream(key, i), next_


def _scan_stream(args, idx, n_steps: int, segment: int):
    """Metrics of roads `idx` (uint32 realisation indices): simulate's runner over streams.

    `run_sharded`'s `fn(replicated, block, *static)`: `args` is replicated on every
    device, `idx` sharded; `n_steps` and `segment` static.
    """
    model, road, key, dt = args
    dtype = dt.dtype
    n_delay = model.vehicle.delay_steps  # the half car's front wheel: N_L samples ahead
    n_ahead = lookahead_steps(model)

    def one(i):
        source = stream_source(road, key, i, dt, dtype)
        if n_delay:  # each wheel's start: the profile's samples 0 (rear) and N_L (front)
            _, head = road_stream_next(road_stream(key, i), road, n_delay + 1, dt)
            z_r0 = model.vehicle.road_start(head.astype(dtype))
        else:
            z_r0 = jnp.zeros((), dtype)  # z_r[0] = 0: every stream starts at the mean level
        if n_ahead:  # the stream drawn ahead of the car (preview, the half car's front)
            source = lookahead_source(source, n_steps + n_delay, n_ahead)
        metrics, _ = metrics_of(model, source, n_steps, z_r0, segment=segment)
        return metrics

    return jax.vmap(one)(idx)


_run_stream = eqx.filter_jit(_scan_stream)


def _run_batch(model, road, key, dt, idx, n_steps, segment, mesh) -> dict:
    args = (model, road, key, dt)
    if mesh is None:
        m = _run_stream(args, idx, n_steps, segment)
    else:
        m = run_sharded(_scan_stream, args, idx, mesh, n_steps, segment)
    return m.as_dict()


def _unique(name, values) -> list:
    vals = list(values)
    if not vals:
        raise JaxsusError(f"{name}: need at least one value")
    if len(set(vals)) != len(vals):
        raise JaxsusError(f"{name}: duplicate values in {vals}")
    return vals


def _finite_roads(metrics: dict) -> np.ndarray:
    """Per road: every metric (every corner) finite."""
    return np.all([np.isfinite(np.asarray(v)).reshape(len(v), -1).all(axis=1)
                   for v in metrics.values()], axis=0)


def _row_stats(x: np.ndarray, p: np.ndarray, ok: np.ndarray) -> tuple[float, list, object]:
    x, p = x[ok], p[ok]
    if x.size == 0:
        return float("nan"), [None, None], None
    mean, lo, hi = mean_ci(x)
    ci = [lo, hi] if x.size > 1 else [None, None]
    rel = float(np.mean(x / p)) if np.all(p != 0) else None
    return mean, ci, rel


def montecarlo(classes: Sequence[str], speeds: Sequence[float], terrains: Sequence[str],
               controllers: Sequence[str], *, n_roads: int, duration: float, seed: int,
               dt: float = DEFAULT_DT, vehicle: Vehicle | None = None, vic: VIC | None = None,
               soil: AbstractTerrain | str | None = None, rut: RutSoil | None = None,
               n_sub: int | None = None, enveloping: bool = False,
               actuator: Actuator | None = None, lqr_weights=PAPER_WEIGHTS,
               skyhook_c: float = DEFAULT_C_SKY,
               f_min: float = DEFAULT_F_MIN, gain: str = "iso", contact: str = "exact",
               substeps: int = 1, batch_size: int = DEFAULT_BATCH_SIZE,
               segment: int = DEFAULT_SEGMENT, checkpoint: str | None = None,
               progress: bool = True, devices="auto") -> MonteCarloResult:
    """Every (class, speed, terrain, controller) on the same `n_roads` ISO 8608 realisations.

    **Arguments:**
    - `classes`: ISO 8608 classes (A-H); `speeds`: m/s; `terrains`: any of "rigid", "soft"
      (the memoryless soil) and "rut" (the soil with memory, docs/rut-soil.md);
      `controllers`: names from `jaxsus.CONTROLLERS` (passive is run in any case).
    - `n_roads`, `duration` (s), `seed`: realisation i of every combination is road i of
      `generate_roads(seed, iso_road(class, speed, f_min, gain), n_roads, n_steps, dt)`,
      `n_steps = round(duration / dt)`.
    - `vehicle` (a `Vehicle`, or a `HalfCar`: run at each of `speeds` as
      `dataclasses.replace(vehicle, speed=v)`, its own wheelbase delay; realisation i is
      then road i of `generate_roads(...)` with N_L more samples, the rear wheel on sample
      k and the front on k + N_L), `vic` (the VIC used for "vic"), `soil` (the soft
      terrain: a `Soil` or a built-in name; default the library's), `rut` (the "rut"
      terrain's `RutSoil`; default `RutSoil(soil=soil)`) and `n_sub` (its sub-steps per
      period; default from its cell size): at each speed v the "rut" terrain is
      `RutTerrain(rut, speed=v, dt=dt, n_sub=n_sub, enveloping=enveloping)` (`enveloping`:
      each cell at its own road height, see `RutTerrain`), and its rows also hold the rut
      metrics (`metric_names_for(vehicle, terrain)`), `actuator` (every
      controller's; default ideal), `lqr_weights`, `skyhook_c`, `contact`, `substeps`: as
      in `Model`.
    - `batch_size`: roads per compiled call; `segment`: periods per road segment. Memory
      ~ batch_size x segment; neither changes the results.
    - `checkpoint`: optional `.npz` path, written after every batch; an existing one of
      the same run is resumed (whatever the batch size), another run's is refused.
    - `progress`: a progress bar on stderr.
    - `devices`: as in `simulate`.

    **Returns:** a `MonteCarloResult`. A diverged road keeps its non-finite metrics in
    `metrics`, is left out of its rows, and a `RuntimeWarning` says how many.
    """
    from .vehicles.convoy import refuse_convoy
    refuse_convoy(vehicle, "montecarlo")
    classes = [str(c).upper() for c in _unique("classes", classes)]
    for c in classes:
        if c not in ISO_CLASSES:
            raise JaxsusError(f"road class must be one of A-H, got {c!r}")
    try:
        speeds = [float(v) for v in speeds]
    except (TypeError, ValueError):
        raise JaxsusError(f"speeds must be numbers, got {list(speeds)}") from None
    speeds = _unique("speeds", speeds)
    for v in speeds:
        if not (math.isfinite(v) and v > 0):
            raise JaxsusError(f"speeds must be > 0 m/s, got {v:g}")
    terrains = _unique("terrains", terrains)
    for t in terrains:
        if t not in MC_TERRAINS:
            raise JaxsusError(f"terrain must be one of {list(MC_TERRAINS)}, got {t!r}")
    if (rut is not None or n_sub is not None) and RUT not in terrains:
        raise JaxsusError("rut soil settings given but 'rut' is not among the terrains")
    controllers = _unique("controllers", controllers)
    for c in controllers:
        if c not in CONTROLLERS:
            raise JaxsusError(f"controller must be one of {list(CONTROLLERS)}, got {c!r}")
    if vic is not None and "vic" not in controllers:
        raise JaxsusError("vic parameters given but 'vic' is not among the controllers")
    for name, val in (("n_roads", n_roads), ("batch_size", batch_size), ("segment", segment)):
        if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < 1:
            raise JaxsusError(f"{name} must be an integer >= 1, got {val!r}")
    n_steps = n_steps_for(duration, dt)
    if n_steps < 2:
        raise JaxsusError(f"duration {duration:g} s is under two periods of {dt:g} s")
    if checkpoint is not None and not str(checkpoint).endswith(".npz"):
        raise JaxsusError(f"checkpoint must be a .npz file, got {checkpoint}")

    vehicle = Vehicle() if vehicle is None else vehicle
    half = vehicle.n_corners > 1
    if half and vehicle.dt != float(dt):
        raise JaxsusError(f"the half car's dt ({vehicle.dt:g} s) must equal dt ({dt:g} s)")
    if soil is None or isinstance(soil, str):
        soil = get_soil(DEFAULT_SOIL if soil is None else soil)
    if RUT in terrains:
        rut = RutSoil(soil=soil) if rut is None else rut
        if not isinstance(rut, RutSoil):
            raise JaxsusError(f"rut must be a RutSoil, got {type(rut).__name__}")
    actuator = Actuator() if actuator is None else actuator
    run_ctrls = [REFERENCE] + [c for c in controllers if c != REFERENCE]
    # The half car runs at each speed as its own car (its wheelbase delay N_L = round(L /
    # (v dt)) is static); the quarter car is one model for every speed.
    vehicles = {v: dataclasses.replace(vehicle, speed=v) if half else vehicle for v in speeds}
    # The rut soil's cells are v dt / n_sub long: a terrain per speed.
    grounds = {(terr, v): (Rigid() if terr == "rigid" else soil) if terr != RUT else
               RutTerrain(rut, speed=v, dt=dt, n_sub=n_sub, enveloping=enveloping)
               for terr in terrains for v in speeds}
    models = {}
    for terr in terrains:
        for c in run_ctrls:
            for v in speeds:
                if not half and terr != RUT and v != speeds[0]:
                    models[terr, c, v] = models[terr, c, speeds[0]]
                    continue
                ctrl = make_controller(c, vehicles[v], vic=vic, lqr_weights=lqr_weights,
                                       skyhook_c=skyhook_c, dt=dt)
                models[terr, c, v] = Model(vehicle=vehicles[v], terrain=grounds[terr, v],
                                           controller=ctrl, dt=dt, substeps=substeps,
                                           contact=contact, actuator=actuator)
    # Each terrain's metrics (the rut soil's has more); the per-road arrays hold them all,
    # a terrain's rows only its own.
    terrain_names = {t: metric_names(vehicle.n_corners, t == RUT) for t in terrains}
    names = tuple(k for k in metric_names(vehicle.n_corners, RUT in terrains)
                  if any(k in terrain_names[t] for t in terrains))
    shapes = {k: metric_shape(k, vehicle) for k in names}
    roads = {(c, v): iso_road(c, v, f_min=f_min, gain=gain) for c in classes for v in speeds}

    wide = jnp.result_type(float)
    key = jax.random.PRNGKey(int(seed))
    dt_w = jnp.asarray(dt, wide)
    # Grouped by model, so each model compiles once (class and speed are traced leaves).
    jobs = [(c, v, terr, ctrl) for terr in terrains for ctrl in run_ctrls
            for c in classes for v in speeds]
    n_total = len(jobs) * n_roads
    fp = ""
    if checkpoint:
        h = hashlib.blake2b(digest_size=16)
        for c, v, terr, ctrl in jobs:
            r = roads[c, v]
            spec = np.array([float(r.roughness), float(r.speed), float(r.f_min),
                             float(r.gain == "paper"), *np.asarray(key, np.float64),
                             n_roads, n_steps, float(dt)], np.float64)
            h.update(fingerprint(cast_model(models[terr, ctrl, v], wide), spec).encode())
        fp = h.hexdigest()
    done, out = resume_or_start(checkpoint, fp, n_total, wide, progress, "road runs",
                                names=names, shapes=shapes)

    devs = resolve_devices(devices)
    mesh = road_mesh(devs) if devs is not None and len(devs) > 1 else None
    bs = min(int(batch_size), n_roads)
    cast = {mk: cast_model(m, wide) for mk, m in models.items()}
    bar = Progress(n_total, "montecarlo", "road runs", enabled=progress, rate_scale=n_steps,
                   rate_unit="road-steps", start=done)
    bar.update(done)
    try:
        while done < n_total:
            j, lo = divmod(done, n_roads)
            c, v, terr, ctrl = jobs[j]
            hi = min(lo + bs, n_roads)
            # Same shape every call (one compilation per model): pad with the last index.
            idx = np.minimum(np.arange(lo, lo + bs), hi - 1).astype(np.uint32)
            m = _run_batch(cast[terr, ctrl, v], roads[c, v], key, dt_w, jnp.asarray(idx),
                           n_steps, int(segment), mesh)
            for k in terrain_names[terr]:
                out[k][done:done + hi - lo] = np.asarray(m[k])[:hi - lo]
            done += hi - lo
            if checkpoint:
                save(checkpoint, fp, done, out)
            bar.update(done, note=f"{c} {v:g} m/s {terr} {ctrl}")
    finally:
        bar.close()

    per_road = {}
    for j, job in enumerate(jobs):
        per_road[job] = {k: out[k][j * n_roads:(j + 1) * n_roads].copy()
                         for k in terrain_names[job[2]]}
    rows, n_bad = [], 0
    for c in classes:
        for v in speeds:
            for terr in terrains:
                ref = per_road[c, v, terr, REFERENCE]
                ref_ok = _finite_roads(ref)
                ref_flat = flatten_corners(ref)
                for ctrl in controllers:
                    m = per_road[c, v, terr, ctrl]
                    fin = _finite_roads(m)
                    n_bad += int(np.sum(~fin))
                    ok = fin & ref_ok
                    row = {"class": c, "speed": v, "terrain": terr, "controller": ctrl,
                           "n_roads": int(ok.sum()), "mean": {}, "ci95": {},
                           "relative_to_passive": {}}
                    for k, x in flatten_corners(m).items():  # the corners: NAME_front ...
                        row["mean"][k], row["ci95"][k], row["relative_to_passive"][k] = (
                            _row_stats(x, ref_flat[k], ok))
                    rows.append(row)
    fin = np.concatenate([_finite_roads(per_road[job]) for job in jobs])
    # the model's range: one warning for every road run of every combination together
    warn_if_out_of_range({k: out[k][fin] for k in RANGE_METRICS}, vehicle, what="road run")
    if n_bad:
        warnings.warn(f"{n_bad} road run(s) diverged (non-finite metrics) and are left out of "
                      "their rows. Check dt, gains and ranges.", RuntimeWarning, stacklevel=2)
    config = {"classes": classes, "speeds_m_s": speeds, "terrains": terrains,
              "controllers": list(controllers), "n_roads": int(n_roads),
              "duration_s": float(duration), "n_steps": int(n_steps), "dt_s": float(dt),
              "seed": int(seed), "f_min_hz": float(f_min), "gain": gain,
              "soil": getattr(soil, "name", str(soil)), "contact": contact,
              "substeps": int(substeps), "actuator": actuator.to_dict(),
              "end_stops": _end_stops(vehicle),
              "vehicle": (" | ".join(vehicles[v].describe() for v in speeds) if half
                          else "quarter")}
    if RUT in terrains:  # only then: the other terrains' config is unchanged
        config["rut"] = rut_config(rut, [grounds[RUT, v] for v in speeds])
    return MonteCarloResult(rows=rows, metrics=per_road, config=config)


# The figures' metrics (those the rows have): title, display scale and unit.
MAIN_METRICS = {"rms_acc_cg": ("RMS heave acceleration at the CoM (half car)", 1.0,
                               "m/s$^2$"),
                "rms_acc_pitch": ("RMS pitch acceleration (half car)", 1.0, "rad/s$^2$"),
                "rms_body_acc": ("RMS body acceleration", 1.0, "m/s$^2$"),
                "wk_rms_body_acc": ("Wk-weighted RMS body acc. (ISO 2631)", 1.0, "m/s$^2$"),
                "rms_susp_defl": ("RMS suspension deflection", 1e3, "mm"),
                "rms_tire_defl": ("RMS dynamic tire deflection", 1e3, "mm"),
                "mean_abs_power": ("mean |actuator power|", 1.0, "W")}


# The last row of each figure: where the model stops being trustworthy (docs/model.md
# section 14), as maps over class x speed of the passive car's range fractions.
RANGE_MAP_ROWS = 1
RANGE_MAPS = (("liftoff_fraction", "lift-off (W = 0)"),
              ("end_stop_fraction", "beyond the travel"))


def range_map(result: MonteCarloResult, terrain: str, metric: str, classes=None,
              speeds=None) -> np.ndarray:
    """`(n_classes, n_speeds)`: the passive car's mean `metric` (a range fraction) over its
    finite roads, per class and speed on `terrain` (NaN where none is finite)."""
    classes = result.config["classes"] if classes is None else classes
    speeds = result.config["speeds_m_s"] if speeds is None else speeds
    out = np.full((len(classes), len(speeds)), np.nan)
    for i, c in enumerate(classes):
        for j, v in enumerate(speeds):
            x = np.asarray(result.metrics[c, v, terrain, REFERENCE][metric], np.float64)
            if np.isfinite(x).any():
                out[i, j] = np.nanmean(x)
    return out


def _range_map(fig, axes, result, classes, speeds, terr) -> None:
    """Two panels: lift-off and end-stop fractions of the passive car, class x speed, each
    cell annotated with its percentage."""
    for ax, (k, title) in zip(axes, RANGE_MAPS, strict=True):
        z = range_map(result, terr, k, classes, speeds)
        im = ax.imshow(100 * z, origin="lower", aspect="auto", cmap="Reds", vmin=0, vmax=100)
        for i in range(len(classes)):
            for j in range(len(speeds)):
                if np.isfinite(z[i, j]):
                    ax.text(j, i, f"{100 * z[i, j]:.0f}", ha="center", va="center", fontsize=8,
                            color="white" if z[i, j] > 0.5 else "black")
        ax.set_xticks(np.arange(len(speeds)), [f"{v:g}" for v in speeds])
        ax.set_yticks(np.arange(len(classes)), classes)
        ax.set(xlabel="speed v [m/s]", ylabel="ISO 8608 class",
               title=f"{k}: {title}, % of periods (passive, {terr})")
        fig.colorbar(im, ax=ax, label="%")


def _reference(values, preferred):
    """The preferred value if present, else the middle one: what the other axis is held at."""
    return preferred if preferred in values else values[len(values) // 2]


def plot_montecarlo(result: MonteCarloResult, out_dir: str) -> list[str]:
    """One PNG per terrain: each main metric against class (at the middle speed, log scale)
    and against speed (at the middle class), one line per controller, error bars the 95 %
    interval of the mean. Returns the paths written."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import LogLocator, NullFormatter, ScalarFormatter

    from ._road import DEFAULT_ROAD_CLASS, DEFAULT_SPEED
    from ._plots import CONTROLLER_COLORS as COLORS, CONTROLLER_LABELS as LABELS

    rows = result.rows
    classes = list(dict.fromkeys(r["class"] for r in rows))
    speeds = sorted(dict.fromkeys(r["speed"] for r in rows))
    terrains = list(dict.fromkeys(r["terrain"] for r in rows))
    ctrls = list(dict.fromkeys(r["controller"] for r in rows))
    c_ref, v_ref = _reference(classes, DEFAULT_ROAD_CLASS), _reference(speeds, DEFAULT_SPEED)
    keys = [k for k in MAIN_METRICS if k in rows[0]["mean"]]  # the half car's: its body's
    n_rows = len(keys) + RANGE_MAP_ROWS
    cfg = result.config
    index = {(r["class"], r["speed"], r["terrain"], r["controller"]): r for r in rows}
    paths = []
    for terr in terrains:
        fig = Figure(figsize=(11, 2.6 * n_rows + 0.6), layout="constrained")
        FigureCanvasAgg(fig)
        axes = fig.subplots(n_rows, 2, squeeze=False)
        for i, k in enumerate(keys):
            name, scale, unit = MAIN_METRICS[k]
            for j, (xs, pick, xlabel) in enumerate((
                    (classes, lambda x, c, t=terr: (x, v_ref, t, c),
                     f"ISO 8608 class, G_d(n0) in 1e-6 m$^3$ (at {v_ref:g} m/s)"),
                    (speeds, lambda x, c, t=terr: (c_ref, x, t, c),
                     f"speed v [m/s] (ISO class {c_ref})"))):
                ax = axes[i, j]
                pos = np.arange(len(xs)) if j == 0 else np.asarray(xs, float)
                for c in ctrls:
                    if k.endswith("power") and c == REFERENCE:
                        continue  # the passive car does no work: 0 W everywhere
                    rs = [index[pick(x, c)] for x in xs]
                    y = np.array([r["mean"][k] for r in rs], float) * scale
                    ci = np.array([[np.nan if b is None else b for b in r["ci95"][k]]
                                   for r in rs], float) * scale
                    err = np.abs(np.stack([y - ci[:, 0], ci[:, 1] - y]))
                    ax.errorbar(pos, y, yerr=np.nan_to_num(err), marker="o", ms=4, capsize=3,
                                color=COLORS.get(c), label=LABELS.get(c, c))
                if j == 0:
                    ax.set_xticks(pos, [f"{x} ({ISO_CLASSES[x] * 1e6:g})" for x in classes])
                    # Log scale: G_d x4 per class, so a linear car's RMS is x2 (power x4) per
                    # class, a straight line.
                    ax.set_yscale("log")
                    ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
                    ax.yaxis.set_major_formatter(ScalarFormatter())
                    ax.yaxis.set_minor_formatter(NullFormatter())
                ax.set(xlabel=xlabel, ylabel=f"{k} [{unit}]",
                       title=f"{name} vs {'class' if j == 0 else 'speed'} ({terr})")
                ax.grid(True, alpha=0.3)
                ax.legend(fontsize=8)
        _range_map(fig, axes[-1], result, classes, speeds, terr)
        soil = f", soil {cfg['soil']}" if terr == "soft" else ""
        if terr == RUT:
            r = cfg["rut"]
            soil = (f", soil {r['soil']} with memory (k_0 {r['unloading_stiffness_pa_per_m']:g} "
                    f"Pa/m, A_u {r['unloading_slope_pa_per_m2']:g} Pa/m$^2$)")
        fig.suptitle(f"jaxsus montecarlo: {terr} ground{soil}, mean and 95 % interval over "
                     f"{cfg['n_roads']} roads x {cfg['duration_s']:g} s (seed {cfg['seed']})")
        path = ensure_parent(os.path.join(out_dir, f"montecarlo_{terr}.png"))
        fig.savefig(path, dpi=100)
        paths.append(path)
    return paths
