"""The tuning loop: Adam on the unconstrained VIC vector, fresh roads every step, checkpoints.

A thin layer over `simulate`: each step draws its training roads from keys
derived from the seed and the step number (so a resumed run sees exactly the
roads the uninterrupted one saw), simulates the VIC and the passive car on
them, and takes one optax update of `Objective` through `jax.grad`, then one update
of the constraints' multipliers (the augmented Lagrangian of `loss.py`). Held-out
roads come from a key that training never uses (docs/model.md section 12.2).
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass, field

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from .._checkpoint import write_npz
from .._io import ensure_parent
from .._model import Model
from .._progress import Progress
from .._road import Road, generate_roads
from .._sharding import replicate
from .._simulate import simulate
from .._validate import JaxsusError
from ..controllers import VIC, Passive, Preview
from ..controllers._base import AbstractController
from .loss import CONSTRAINTS, Objective, half_car_objective
from .space import ModalSpace, VICSpace, default_space

TRAIN_TAG, HELDOUT_TAG = 0, 1  # fold_in tags: training and held-out keys never meet
REMAT_SEGMENT = 100  # periods: bounds the gradient's memory on long roads
# A small batch (at most this many road-steps per scenario: 64 roads x 10 s, `jaxsus
# tune`'s default) costs mostly a fixed cost per period, not arithmetic: there the loss
# runs passive in the controller's batch (one scan, `fused_metrics`) and its gradient
# stores every period instead of recomputing remat segments (a third fewer kernels per
# period; memory about 0.7 kB per lane and period in float64 on CPU, two lanes per road).
# Larger batches: two scans, remat segments of `REMAT_SEGMENT` (memory bounded).
# docs/performance.md, "The tuning step".
SMALL_BATCH_ROAD_STEPS = 655_360


def small_batch(roads) -> bool:
    """Is `roads` (n_roads, n_steps) a small batch (`SMALL_BATCH_ROAD_STEPS`)?"""
    return int(np.prod(np.shape(roads))) <= SMALL_BATCH_ROAD_STEPS


def remat_segment_for(roads, segment="auto"):
    """The remat segment of the gradient over `roads` (n_roads, n_steps): `segment` itself
    unless it is "auto", which is None (no remat) for a `small_batch` and `REMAT_SEGMENT`
    above."""
    if segment != "auto":
        return segment
    return None if small_batch(roads) else REMAT_SEGMENT


@dataclass
class TuneResult:
    """What `tune` and the baselines return: the tuned controller (`vic`, also
    `controller`: a `VIC`, `Preview`, `Skyhook` or `MLP`), its vector `u`, the history
    (one dict per step), the final multipliers (`CONSTRAINTS` order), and where held-out
    roads were given, the final controller's held-out terms (`heldout`) and each imposed
    constraint's held-out value against its bound (`constraints`:
    `Objective.constraint_report`)."""

    vic: VIC | Preview
    u: np.ndarray
    history: list = field(default_factory=list)
    multipliers: np.ndarray | None = None
    heldout: dict | None = None
    constraints: dict | None = None

    @property
    def controller(self):
        """The tuned controller."""
        return self.vic


def train_roads(seed: int, step: int, road: Road, n_roads: int, n_steps: int, dt: float,
                scenario: int = 0):
    """The training roads of `step` for scenario `scenario` (fixed per seed, step and
    scenario; `step` 0 for a fixed set)."""
    key = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(seed), TRAIN_TAG), step)
    return generate_roads(jax.random.fold_in(key, scenario), road, n_roads, n_steps, dt)


def heldout_roads(seed: int, road: Road, n_roads: int, n_steps: int, dt: float,
                  scenario: int = 0):
    """Held-out roads of scenario `scenario`: a key no training step uses."""
    key = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(seed), HELDOUT_TAG), scenario)
    return generate_roads(key, road, n_roads, n_steps, dt)


class _LaneSwitch(AbstractController):
    """`inner`'s force where `on` is 1, none (passive) where it is 0: one batch holds the
    controller's lanes and passive's lanes (`fused_metrics`). `on` is a scalar array,
    vmapped over; the memory is `inner`'s in every lane (passive lanes never read it)."""

    inner: AbstractController
    on: jax.Array

    @property
    def preview_steps(self):  # noqa: D401 - the inner controller's
        """`inner`'s preview length."""
        return self.inner.preview_steps

    def force(self, vehicle, x, memory):
        """`inner`'s force in the controller's lanes, exactly 0 in passive's."""
        return jnp.where(self.on > 0, self.inner.force(vehicle, x, memory), 0.0)

    def init_memory(self, dtype):
        """`inner`'s."""
        return self.inner.init_memory(dtype)

    def update_memory(self, memory, body_acc, x, dt):
        """`inner`'s."""
        return self.inner.update_memory(memory, body_acc, x, dt)


def fused_metrics(model: Model, roads, ctrl_names, passive_names, remat_segment=None):
    """`(controller metrics, passive metrics)` of `model` on `roads`, in one compiled batch:
    the controller's lanes and passive's lanes side by side in one scan (a `_LaneSwitch`
    vmapped over on = 1, 0), instead of two scans. Passive's metrics are `stop_gradient`
    (no gradient flows to or through them). Equal to two `simulate` calls to rounding
    (tests/test_tune_step.py)."""
    names = tuple(dict.fromkeys(tuple(ctrl_names) + tuple(passive_names)))

    def lane(on):
        m = eqx.tree_at(lambda m: m.controller, model, _LaneSwitch(model.controller, on))
        return simulate(m, roads, metrics=names, remat_segment=remat_segment,
                        throw=False).metrics

    both = jax.vmap(lane)(jnp.asarray([1.0, 0.0], jnp.asarray(roads).dtype))
    ctrl = jax.tree.map(lambda a: a[0], both.select(ctrl_names))
    passive = jax.lax.stop_gradient(jax.tree.map(lambda a: a[1], both.select(passive_names)))
    return ctrl, passive


def _loss(u, road_sets, model: Model, space: VICSpace, objective: Objective, lam=None,
          fused=None, remat="auto"):
    """`(loss, terms)` of vector `u` on `road_sets` (one batch of roads per scenario), with
    the constraints' multipliers `lam` (default 0). `fused`: passive and the controller in
    one batch (`fused_metrics`) instead of two scans (None: for a `small_batch`). `remat`:
    the controller run's remat segment (`remat_segment_for`; "auto" by the batch's size).
    Scenarios of one shape run as one batch (one scan, not one per scenario), each one's
    terms taken over its own roads; both decisions above are by one scenario's size. All
    forms agree to rounding (tests/test_tune_step.py)."""
    ctrl_names, passive_names = objective.metric_names()  # only what the loss reads

    def run(roads, per_scenario):
        segment = remat_segment_for(per_scenario, remat)
        fuse = small_batch(per_scenario) if fused is None else fused
        vic_model = eqx.tree_at(lambda m: m.controller, model,
                                space.to_controller(u, model.controller))
        if fuse and passive_names:
            return fused_metrics(vic_model, roads, ctrl_names, passive_names, segment)
        passive = None if not passive_names else jax.lax.stop_gradient(simulate(eqx.tree_at(
            lambda m: m.controller, model, Passive()), roads, metrics=passive_names,
            throw=False).metrics)
        metrics = simulate(vic_model, roads, metrics=ctrl_names, remat_segment=segment,
                           throw=False).metrics
        return metrics, passive

    if len(road_sets) > 1 and len({tuple(np.shape(r)) for r in road_sets}) == 1:
        # one batch: a scan compiled and run once, where a loop over the scenarios would
        # put one scan per scenario in the program (its compile time grows with them)
        n = np.shape(road_sets[0])[0]
        both = run(jnp.concatenate(road_sets), road_sets[0])
        parts = [jax.tree.map(lambda a, i=i: a[i * n:(i + 1) * n], both)
                 for i in range(len(road_sets))]
    else:
        parts = [run(r, r) for r in road_sets]
    # Several scenarios train one robust gain set: every term averaged over them.
    terms = [objective.terms(m, p, lam) for m, p in parts]
    terms = {k: sum(t[k] for t in terms) / len(terms) for k in terms[0]}
    return terms["loss"], terms


def _loss_fn(space: VICSpace, objective: Objective, model: Model):
    """`loss(u, road_sets)`: `_loss` with the configuration bound (benchmarks/tune_memory.py)."""
    return lambda u, road_sets: _loss(u, road_sets, model, space, objective)


# Module-level compiled functions: the model, roads, vector and optimiser state are
# arguments (traced), the space and objective static, so a second run of the same
# shapes and configuration reuses the compiled program (tests/test_tuning_compile.py).
@eqx.filter_jit
def _batched_terms(U, road_sets, lam, model, space, objective):
    # two scans: passive, which does not depend on U, then runs once for all candidates
    return jax.vmap(lambda u: _loss(u, road_sets, model, space, objective, lam,
                                    fused=False)[1])(U)


def batched_terms(space: VICSpace, objective: Objective, model: Model):
    """`f(U, road_sets, lam=None)`: every loss term for each row of `U` (candidates x size)
    with multipliers `lam` (default 0), jitted.

    One compiled batch over candidates and roads; passive, which does not depend
    on `U`, is simulated once per call (vmap leaves it unbatched). Compiled once per
    shape and configuration, shared by every `f`."""
    def f(U, road_sets, lam=None):
        lam = jnp.zeros(len(CONSTRAINTS), jnp.asarray(U).dtype) if lam is None else lam
        return _batched_terms(U, road_sets, jnp.asarray(lam, jnp.asarray(U).dtype), model,
                              space, objective)
    return f


def _cosine(lr, steps):
    """`optax.cosine_decay_schedule(lr, steps, alpha=0.1)` with `lr` and `steps` arrays
    (optax's checks `steps` in Python, so a new value there would mean a new program)."""
    alpha = 0.1

    def schedule(count):
        # optax's expression as XLA compiles it with `steps` a constant (the division
        # folded into count * (pi * (1 / steps))): the same learning rates, bit for bit.
        count = jnp.minimum(count, steps)
        cosine_decay = 0.5 * (1 + jnp.cos(count * (jnp.pi * (1 / steps))))
        return lr * ((1 - alpha) * cosine_decay**1.0 + alpha)
    return schedule


def _optimiser(lr, steps):
    """Adam on the `_cosine` schedule after global-norm clipping 1 (the state depends on
    neither argument: `opt.init` is the same for any)."""
    return optax.chain(optax.clip_by_global_norm(1.0), optax.adam(_cosine(lr, steps)))


@eqx.filter_jit
def _update(u, opt_state, lam, roads, lr, steps, model, space, objective, fused=None,
            remat="auto"):
    (_, terms), g = jax.value_and_grad(_loss, has_aux=True)(u, roads, model, space, objective,
                                                            lam, fused, remat)
    upd, opt_state = _optimiser(lr, steps).update(g, opt_state, u)
    return (optax.apply_updates(u, upd), opt_state, objective.update_multipliers(lam, terms),
            terms)


class HeldOut:
    """The loss terms of a vector on the held-out roads of `seed` (keys training never uses).

    `HeldOut(model, scenarios, space, objective, seed, n_roads, n_steps)(u)` returns a dict
    of floats; `.road_seconds` is what one evaluation simulates (not counted in a budget:
    it monitors, it never selects)."""

    def __init__(self, model: Model, scenarios, space: VICSpace, objective: Objective,
                 seed: int, n_roads: int, n_steps: int):
        dt = float(model.dt)
        n_samples = n_steps + model.vehicle.delay_steps  # n_steps periods (the half car too)
        self.roads = tuple(heldout_roads(seed, r, n_roads, n_samples, dt, i)
                           for i, r in enumerate(scenarios))
        self.road_seconds = len(scenarios) * n_roads * n_steps * dt
        self._f = batched_terms(space, objective, model)

    def __call__(self, u) -> dict:
        terms = self._f(jnp.asarray(u)[None], self.roads)
        return {k: float(v[0]) for k, v in terms.items()}


def _scenarios(road, model=None) -> tuple[Road, ...]:
    scenarios = tuple(road) if isinstance(road, (tuple, list)) else (road,)
    if not scenarios or not all(isinstance(r, Road) for r in scenarios):
        raise JaxsusError("road must be a Road or a non-empty tuple of Roads")
    veh = None if model is None else model.vehicle
    if veh is not None and veh.n_corners > 1:
        bad = sorted({float(r.speed) for r in scenarios if float(r.speed) != veh.speed})
        if bad:  # the profile is sampled at dx = v dt and the wheelbase delay is L / (v dt)
            raise JaxsusError(f"the half car runs at {veh.speed:g} m/s (its wheelbase delay "
                              f"N_L = {veh.delay_steps} samples); every road must be at that "
                              f"speed, got {', '.join(f'{v:g}' for v in bad)} m/s (tune one "
                              "HalfCar(speed=...) per speed)")
    return scenarios


def default_objective(model: Model) -> Objective:
    """The default loss for `model`: comfort only, `Objective()` (relative RMS body
    acceleration) for the quarter car; `half_car_objective()` (relative heave at the
    centre of mass plus relative pitch, per-corner constraints) for the half car."""
    return half_car_objective() if model.vehicle.n_corners > 1 else Objective()


def _check_counts(**counts) -> None:
    for name, (v, lo) in counts.items():
        if int(v) != v or v < lo:
            raise JaxsusError(f"{name} must be an integer >= {lo}, got {v!r}")


def check_time_budget(time_budget) -> None:
    if time_budget is not None and not (np.isfinite(time_budget) and time_budget > 0):
        raise JaxsusError(f"time budget must be > 0 s, got {time_budget}")


def _fingerprint(settings: dict) -> str:
    return hashlib.blake2b(json.dumps(settings, sort_keys=True).encode(),
                           digest_size=16).hexdigest()


def _save(path, fp, step, u, opt_state, history, lam):
    leaves = jax.tree.leaves(opt_state)
    write_npz(path, fingerprint=np.asarray(fp), step=np.asarray(step), u=np.asarray(u),
              history=np.asarray(json.dumps(history)), lam=np.asarray(lam),
              **{f"opt_{i}": np.asarray(x) for i, x in enumerate(leaves)})


def _load(path, fp, opt_state):
    try:
        # our own handle: np.load leaks the one it opens when the file is not a zip
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:
            if str(z["fingerprint"]) != fp:
                raise JaxsusError(f"checkpoint {path} belongs to a tuning run with other "
                                  "settings; delete it or choose another --out")
            treedef = jax.tree.structure(opt_state)
            n = treedef.num_leaves
            leaves = [jnp.asarray(z[f"opt_{i}"]) for i in range(n)]
            return (int(z["step"]), np.array(z["u"]), jax.tree.unflatten(treedef, leaves),
                    json.loads(str(z["history"])), np.array(z["lam"]))
    except JaxsusError:
        raise
    except Exception as e:  # noqa: BLE001 - numpy raises many types for a bad file
        raise JaxsusError(f"checkpoint {path} could not be read ({e})") from None


def tune(model: Model, road: Road | tuple[Road, ...], *, space: VICSpace | None = None,
         objective: Objective | None = None, n_roads: int = 64, n_steps: int = 10000,
         steps: int = 100, lr: float = 0.05, seed: int = 0, fixed_roads: bool = False,
         checkpoint: str | None = None, checkpoint_every: int = 10, stop_after: int | None = None,
         heldout: tuple[int, int] | None = None, heldout_every: int = 0,
         progress: bool = True, time_budget: float | None = None) -> TuneResult:
    """Tune `model.controller` (a `VIC`) on roads of `road` by Adam on its unconstrained vector.

    `road` may be a tuple of `Road`s (several classes or speeds): one gain set is trained
    on all of them, the loss averaged over the scenarios (scenarios of one shape run as
    one batch).

    `model.vehicle` may be a `HalfCar`: the controller is then a VIC (each corner its own
    gains, or with `default_space(model, shared=True)` one set for both), a per-corner
    `Preview` law (`wheelbase_preview`; no preview: the per-corner linear feedback), a
    `CoupledPreview` or a `Skyhook`; every road must be at the car's own speed, each
    training road holds `n_steps` + N_L samples (so `n_steps` periods are simulated), and
    the default objective is `half_car_objective()` (heave and pitch, constraints per
    corner).

    **Arguments:** `space` (default `VICSpace.for_vic`), `objective` (default comfort only,
    rattle 0.075 m, road holding); `n_roads` x `n_steps` training roads per step at
    `model.dt`; `steps` updates; `lr` the peak learning rate (Adam with global-norm
    clipping 1 and a cosine decay); `seed`; `fixed_roads` one training set instead of
    fresh roads each step; `checkpoint` an `.npz` written every `checkpoint_every` steps
    and at the end; an existing one (same settings) is resumed, reproducing the
    uninterrupted run; `stop_after` ends after that many steps of this call (to test
    resuming); `heldout` `(n_roads, n_steps)` with `heldout_every` k > 0 evaluates the
    current vector on the held-out roads every k steps and at the end (monitoring only:
    nothing is selected on them), into the history as `heldout_*` and on the progress bar.

    `time_budget` (s of training wall time, > 0): stop cleanly after the first step that
    ends past it (the result and history as if `steps` had been that many; the cosine
    schedule stays the one of `steps`).

    Each history row has `road_s`, the controller road-seconds simulated for training so
    far (the budget unit the baselines are compared in), and `lambda_<constraint>`, the
    multipliers the step used (`Objective`'s augmented Lagrangian; updated after each
    step from that step's constraint values).

    **Returns:** `TuneResult` (the tuned controller, its vector `u`, the per-step history,
    the multipliers; with `heldout`, the final held-out terms and constraint report).
    """
    from ..vehicles.convoy import refuse_convoy
    refuse_convoy(getattr(model, "vehicle", None), "tune")
    scenarios = _scenarios(road, model)
    if space is None:
        space = default_space(model)
    _check_counts(n_roads=(n_roads, 1), n_steps=(n_steps, 2), steps=(steps, 1),
                  checkpoint_every=(checkpoint_every, 1), heldout_every=(heldout_every, 0))
    if not (np.isfinite(lr) and lr > 0):
        raise JaxsusError(f"lr must be > 0, got {lr}")
    check_time_budget(time_budget)
    objective = default_objective(model) if objective is None else objective
    schedule = optax.cosine_decay_schedule(lr, steps, alpha=0.1)  # the history's lr column
    lr_steps = (jnp.asarray(float(lr)), jnp.asarray(float(steps)))  # arrays: no recompile
    u = jnp.asarray(space.from_controller(model.controller))
    opt_state = _optimiser(*lr_steps).init(u)
    lam = jnp.zeros(len(CONSTRAINTS), u.dtype)
    boxed = isinstance(space, (VICSpace, ModalSpace))
    settings = {"space": [space.keys, space.lo, space.hi] if boxed else repr(space),
                "objective": repr(objective),
                "model": repr(jax.tree.map(lambda x: np.asarray(x).tolist(), model)),
                "road": repr(jax.tree.map(lambda x: np.asarray(x).tolist(), scenarios)),
                "n_roads": n_roads, "n_steps": n_steps, "steps": steps, "lr": lr,
                "seed": seed, "fixed_roads": fixed_roads}
    fp = _fingerprint(settings)
    start, history = 0, []
    if checkpoint and os.path.exists(checkpoint):
        start, u_np, opt_state, history, lam_np = _load(checkpoint, fp, opt_state)
        u, lam = jnp.asarray(u_np), jnp.asarray(lam_np)
    elif checkpoint:
        ensure_parent(checkpoint)
    # where the step's outputs will live: the step compiles once, not twice
    u, opt_state, lam = replicate((u, opt_state, lam))
    dt = float(model.dt)
    held = (HeldOut(model, scenarios, space, objective, seed, *heldout)
            if heldout is not None else None)
    per_step = len(scenarios) * n_roads * n_steps * dt  # controller road-seconds
    n_samples = n_steps + model.vehicle.delay_steps  # the half car's front runs N_L ahead
    bar = Progress(steps, "tune", "steps", enabled=progress, start=start, every_s=5.0)
    t0, held_s = time.perf_counter(), 0.0
    last = steps if stop_after is None else min(steps, start + int(stop_after))
    try:
        for k in range(start, last):
            roads = tuple(train_roads(seed, 0 if fixed_roads else k, r, n_roads, n_samples, dt,
                                      i) for i, r in enumerate(scenarios))
            lam_used = np.asarray(lam)
            u, opt_state, lam, terms = _update(u, opt_state, lam, roads, *lr_steps, model, space,
                                               objective)
            row = {"step": k, "lr": float(schedule(k)),
                   "wall_s": time.perf_counter() - t0 - held_s,  # training only
                   "road_s": (k + 1) * per_step,
                   **{name: float(v) for name, v in terms.items()},
                   **{f"lambda_{c}": float(x) for c, x in zip(CONSTRAINTS, lam_used)}}
            if not np.isfinite(row["loss"]):
                raise JaxsusError(f"tuning diverged at step {k} (non-finite loss): lower lr")
            note = f"loss {row['loss']:.4f}"
            if held is not None and heldout_every > 0 and ((k + 1) % heldout_every == 0
                                                            or k + 1 == steps):
                t_held = time.perf_counter()
                h = held(u)
                held_s += time.perf_counter() - t_held
                row.update({f"heldout_{name}": v for name, v in h.items()})
                acc = (f"acc {100 * h['rel_rms_body_acc']:.1f} %, " if "rel_rms_body_acc" in h
                       else "")
                note += (f", held-out loss {h['loss']:.4f} ({acc}"
                         f"peak {1e3 * h['max_peak_susp_defl_m']:.0f} mm)")
            history.append(row)
            if checkpoint and ((k + 1) % checkpoint_every == 0 or k + 1 == last):
                _save(checkpoint, fp, k + 1, u, opt_state, history, lam)
            bar.update(k + 1, note)
            if time_budget is not None and row["wall_s"] >= time_budget:
                if checkpoint and (k + 1) % checkpoint_every and k + 1 != last:
                    _save(checkpoint, fp, k + 1, u, opt_state, history, lam)
                break
    finally:
        bar.close()
    # the tuned law from host values: from `u` itself (replicated on the mesh) its arrays
    # would be keyed apart from a hand-made law's, and every simulation of it would compile
    # a program of its own (the held-out report's, the user's)
    u = np.asarray(u)
    return finish(TuneResult(vic=space.to_controller(jnp.asarray(u), model.controller), u=u,
                             history=history, multipliers=np.asarray(lam)), held, objective)


def finish(result: TuneResult, held: HeldOut | None, objective) -> TuneResult:
    """`result` with the final vector's held-out terms and constraint report (from the
    last history row where it scored them, else by one evaluation) when `held` is set."""
    if held is None:
        return result
    last = result.history[-1] if result.history else {}
    h = ({k[len("heldout_"):]: v for k, v in last.items() if k.startswith("heldout_")}
         if "heldout_loss" in last else held(result.u))
    result.heldout = h
    result.constraints = objective.constraint_report(h)
    return result
