"""`jaxsus tune`: tuning any controller on random roads, judged on held-out roads."""

from __future__ import annotations

import csv
import json
import os
import time

import numpy as np

from .._io import ensure_parent
from .._road import DEFAULT_ROAD_CLASS, DEFAULT_SPEED
from .._stats import mean_ci
from ..controllers import PAPER_WEIGHTS, make_controller
from ..controllers.mlp import DEFAULT_DECIMATION, DEFAULT_DEPTH, DEFAULT_FORCE_SCALE, DEFAULT_WIDTH
from ..tuning.loss import CONSTRAINT_METHODS, CONSTRAINTS as CONSTRAINT_NAMES
from ..tuning.loss import DEFAULT_MARGIN_SE, DEFAULT_RATTLE, HALF_CAR_WEIGHTS
from ..controllers import HALF_CAR_ONLY
from ._args import (actuator_from_args, add_actuator_options, add_dt, add_end_stops,
                    add_rut_options, add_soil, add_vehicle, end_stops_dict, flatten_corners,
                    is_half, nonnegative_float, number, positive_float, positive_int,
                    refuse_rut_options, rut_terrain_from_args, vehicle_from_args, vic_params)

DEFAULT_OUT = os.path.join("jaxsus_out", "tune")
METHOD_WORDS = {"lagrangian": "augmented Lagrangian", "penalty": "fixed penalty"}
HELDOUT_DURATION = 10.0  # s
TRAIN_DURATION = HELDOUT_DURATION  # s: peaks trained on shorter roads do not generalise


def _summary(metrics: dict, passive: dict) -> dict:
    """Mean and 95 % (Student-t) confidence interval of the mean over roads, absolute and
    relative (the half car's per-corner metrics as NAME_front and NAME_rear)."""
    out = {}
    peak = float(np.max(metrics["peak_susp_defl"]))
    metrics, passive = flatten_corners(metrics), flatten_corners(passive)
    for k in metrics:
        v = np.asarray(metrics[k], np.float64)
        mean, lo, hi = mean_ci(v)
        out[k] = {"mean": mean, "ci95": [lo, hi]}
        p = np.asarray(passive[k], np.float64)
        if np.all(p > 0):
            mean, lo, hi = mean_ci(v / p)
            out[k]["relative_to_passive"] = mean
            out[k]["relative_ci95"] = [lo, hi]
    out["max_peak_susp_defl_m"] = peak  # over the roads (and the half car's corners)
    return out


def _plot(history, path):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 4.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    steps = [h["step"] for h in history]
    ax.plot(steps, [h["loss"] for h in history], label="loss (with penalties)")
    for k, label in (("rel_rms_acc_cg", "RMS heave acc. at the CoM / passive"),
                     ("rel_rms_acc_pitch", "RMS pitch acc. / passive")):
        if k in history[0]:  # the half car's body terms
            ax.plot(steps, [h[k] for h in history], label=label)
    if "rel_rms_body_acc" in history[0]:  # the relative objective
        ax.plot(steps, [h["rel_rms_body_acc"] for h in history], label="RMS body acc. / passive")
        ax.plot(steps, [h["rel_rms_tire_defl"] for h in history],
                label="RMS tire defl. / passive")
    if any("heldout_loss" in h for h in history):
        held = [h for h in history if "heldout_loss" in h]
        ax.plot([h["step"] for h in held], [h["heldout_loss"] for h in held], "o-",
                label="held-out loss (monitoring only)")
    ax.set(xlabel="step", ylabel="dimensionless (training roads of the step)",
           title="jaxsus tune: training loss and its terms")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.savefig(ensure_parent(path), dpi=110)


def _start(args, vehicle, design_w):
    """The controller tuning starts from, and the analytic preview design (or None)."""
    import jaxsus as js
    from ..controllers.mlp import check_structure
    from ..controllers.preview import horizon_steps

    c = args.controller
    if c in HALF_CAR_ONLY and not is_half(vehicle):
        why = ("it acts on the body's heave and pitch" if c == "modal" else
               "its rear corner previews the road the front wheel has met")
        raise js.JaxsusError(f"--controller {c} needs --vehicle half ({why})")
    if c == "modal":
        if args.init in ("lqr", "preview-lqr"):
            raise js.JaxsusError(f"--init {args.init} applies to --controller preview, linear "
                                 "or mlp; for the modal VIC give a VIC or modal VIC file")
        kw = vic_params(args.init)
        start = kw.get("modal") or js.ModalVIC.from_corner_vic(kw.get("vic"), vehicle)
        if args.vic_reference is not None:
            start = js.ModalVIC.from_dict({m: {**v, "reference": args.vic_reference}
                                           for m, v in start.to_dict().items()})
        return start, None
    if is_half(vehicle) and c not in ("vic", "skyhook"):
        return _start_half(args, vehicle, design_w)
    if c == "vic":
        if args.init in ("lqr", "preview-lqr"):
            raise js.JaxsusError(f"--init {args.init} applies to --controller preview, linear "
                                 "or mlp; for the VIC give a VIC parameter file")
        vic = js.VIC.from_json(args.init) if args.init else js.VIC()
        if args.vic_reference is not None:
            vic = js.VIC.from_dict({**vic.to_dict(), "reference": args.vic_reference})
        return vic, None
    if c == "skyhook":
        if args.init in ("lqr", "preview-lqr"):
            raise js.JaxsusError(f"--init {args.init} applies to --controller preview, linear "
                                 "or mlp; for skyhook give a file {\"c_sky\": N s/m}")
        return (js.Skyhook.from_json(args.init) if args.init else js.Skyhook()), None
    # "linear": the 4 state-feedback gains alone, a preview law with no horizon
    n_ahead = 0 if c == "linear" else horizon_steps(
        args.preview_horizon, args.dt, name="--preview-horizon")
    if c == "mlp":  # the structure first: a bad option fails before any design
        check_structure(args.mlp_width, args.mlp_depth, args.mlp_decimation, n_ahead,
                        prefix="--mlp-")
    design = js.preview_lqr(vehicle, *design_w, horizon=n_ahead * args.dt, dt=args.dt)
    if c == "mlp":
        if args.init not in (None, "lqr", "preview-lqr"):
            start = js.MLP.from_json(args.init)
            if start.preview_steps != n_ahead:
                raise js.JaxsusError(f"--init {args.init} previews {start.preview_steps} "
                                     f"periods; --preview-horizon {args.preview_horizon:g} s "
                                     f"is {n_ahead}")
            return start, design
        force_scale = (args.mlp_force_scale if args.mlp_force_scale is not None else
                       args.force_limit if args.force_limit is not None else
                       DEFAULT_FORCE_SCALE)
        K, Kp = ((design.K, design.K_preview) if args.init == "preview-lqr" else
                 (js.LQR.design(vehicle, *design_w).K, np.zeros(n_ahead)))
        return js.MLP.from_linear(K, Kp, dt=args.dt, decimation=args.mlp_decimation,
                                  width=args.mlp_width, depth=args.mlp_depth,
                                  force_scale=force_scale, seed=args.seed), design
    if args.init in (None, "lqr"):  # the no-preview LQR, every preview gain 0
        start = js.Preview(K=js.LQR.design(vehicle, *design_w).K, K_preview=np.zeros(n_ahead),
                           dt=args.dt)
    elif args.init == "preview-lqr":
        start = design.controller()
    else:
        start = js.Preview.from_json(args.init)
        if start.preview_steps != n_ahead:
            raise js.JaxsusError(f"--init {args.init} has {start.preview_steps} preview "
                                 f"gains; --preview-horizon {args.preview_horizon:g} s is "
                                 f"{n_ahead} periods")
    return start, design


def _start_half(args, hc, design_w):
    """The half car's start and its analytic law (or None): `--controller linear` the
    per-corner LQR's gains (no preview); `preview` per corner, the front's from a sensor of
    --preview-horizon, the rear's over the wheelbase and that horizon; `wheelbase` the same
    without a sensor (the rear previews the road between the axles only); `coupled` the
    coupled law (`half_car_preview_lqr`) with the front sensor of --preview-horizon."""
    import jaxsus as js
    from ..controllers.preview import horizon_steps

    c = args.controller
    if c == "mlp":
        raise js.JaxsusError("--controller mlp does not run on the half car; tune vic, linear, "
                             "preview, wheelbase, coupled or skyhook with --vehicle half")
    n_l, dt = hc.delay_steps, args.dt
    n_f = 0 if c in ("linear", "wheelbase") else horizon_steps(
        args.preview_horizon, dt, name="--preview-horizon")
    if c == "coupled":
        design = js.half_car_preview_lqr(hc, *design_w, front_horizon=n_f * dt).controller()
        if args.init in (None, "lqr"):  # the coupled LQR without preview, road gains as it
            lqr = js.half_car_preview_lqr(hc, *design_w, wheelbase=False).controller()
            Kr = np.zeros((2, n_l + n_f))
            Kr[:, :lqr.preview_steps] = np.asarray(lqr.K_road)
            return js.CoupledPreview(K_state=lqr.K_state, K_road=Kr, dt=dt), design
        if args.init == "preview-lqr":
            return design, design
        start = js.CoupledPreview.from_json(args.init)
        if start.preview_steps != n_l + n_f:
            raise js.JaxsusError(f"--init {args.init} reads {start.preview_steps} road samples; "
                                 f"the wheelbase N_L = {n_l} and --preview-horizon "
                                 f"{args.preview_horizon:g} s need {n_l + n_f}")
        return start, design
    n_rear = 0 if c == "linear" else n_l + n_f
    design = (None if c == "linear" else
              js.wheelbase_preview(hc, *design_w, horizon=n_rear * dt, front_horizon=n_f * dt))
    if args.init in (None, "lqr"):  # the per-corner LQR, every preview gain 0
        start = js.Preview(K=js.LQR.design(hc, *design_w).K, K_preview=np.zeros((n_rear, 2)),
                           dt=dt)
    elif args.init == "preview-lqr":
        if design is None:
            raise js.JaxsusError("--init preview-lqr applies to --controller preview, "
                                 "wheelbase or coupled; linear starts from lqr")
        start = design
    else:
        start = js.Preview.from_json(args.init)
        if start.preview_steps != n_rear or np.ndim(start.K_preview) != 2:
            raise js.JaxsusError(f"--init {args.init} must be a per-corner law (K 4 x 2, "
                                 f"K_preview {n_rear} x 2) for --controller {c}, got "
                                 f"{np.shape(start.K_preview)} preview gains")
    return start, design


def _half_space(args, model):
    """The half car's tuning space: `default_space` (the VIC's corners or --shared-gains),
    a per-corner preview law's with each corner's window (the front's sensor, the rear's
    wheelbase plus sensor)."""
    from ..controllers.preview import horizon_steps
    from ..tuning import PreviewSpace, default_space

    c = args.controller
    if c in ("linear", "preview", "wheelbase"):
        n_l = model.vehicle.delay_steps
        n_f = 0 if c in ("linear", "wheelbase") else horizon_steps(args.preview_horizon, args.dt)
        steps = (0, 0) if c == "linear" else (n_f, n_l + n_f)
        return PreviewSpace.for_preview(model.controller, corner_steps=steps)
    return default_space(model, fixed_impedance=args.fixed_impedance, shared=args.shared_gains)


def _describe_space(args, start, space) -> str:
    c = args.controller
    if c == "modal":
        return ", ".join(space.keys)
    if c == "vic":
        if getattr(space, "corners", 1) == 2:
            return ", ".join(space.keys) + " per corner (front, rear)"
        return ", ".join(space.keys)
    if c == "coupled":
        return (f"the coupled law's 2 x 8 state gains and 2 x {start.preview_steps} road "
                "gains")
    if isinstance(getattr(space, "corner_steps", None), tuple):
        f, r = space.corner_steps
        return (f"K per corner (4 x 2) and {f} front, {r} rear preview samples"
                + (f" ({r - f} of the rear's over the wheelbase)" if r else ""))
    if c == "skyhook":
        return f"c_sky in [{space.lo[0]:g}, {space.hi[0]:g}] N s/m"
    ahead = (f" and {start.preview_steps} preview samples over {start.horizon_s:g} s"
             if start.preview_steps else "")
    if c == "mlp":
        dec = f" (every {start.decimation}th read)" if start.preview_steps else ""
        return (f"{space.size} weights: width {start.width}, depth {start.depth}, "
                f"{start.activation}, on the state{ahead}{dec} and the last a_s, force "
                f"bounded by {start.force_scale:g} N")
    return f"K{ahead}" if start.preview_steps else "the 4 state gains K"


def _constraint_values(summary: dict) -> dict:
    """What `Objective.constraint_report` reads, from one controller's held-out summary (the
    half car's: the worse corner's)."""
    def keys(k):
        return [x for x in (k, f"{k}_front", f"{k}_rear") if x in summary]
    return {"max_peak_susp_defl_m": summary["max_peak_susp_defl_m"],
            "rel_rms_tire_defl": max(summary[k].get("relative_to_passive", float("nan"))
                                     for k in keys("rms_tire_defl")),
            "mean_abs_power_w": max(summary[k]["mean"] for k in keys("mean_abs_power"))}


def run(args) -> int:
    import equinox as eqx

    import jaxsus as js
    from ..tuning import (LQObjective, Objective, cma_es, default_space,
                          heldout_roads, random_search, tune)

    half = args.vehicle != "quarter"
    if half and len(args.speeds) != 1:
        raise js.JaxsusError(f"--vehicle half tunes at one speed (its wheelbase delay N_L = "
                             f"round(L / (v dt)) depends on it): give one --speeds value, got "
                             f"{len(args.speeds)}")
    if not half:
        for flag, v in (("--body-weights", args.body_weights),
                        ("--shared-gains", args.shared_gains or None)):
            if v is not None:
                raise js.JaxsusError(f"{flag} applies to --vehicle half only")
    if half and args.shared_gains and args.controller != "vic":
        raise js.JaxsusError("--shared-gains applies to --controller vic only (the VIC's one "
                             "gain set for both corners)")
    weights = args.weights
    if weights is None:  # the half car's default: its body comfort terms only
        weights = [0.0, 0.0, 0.0, 0.0] if half else [1.0, 0.0, 0.0, 0.0]
    if len(weights) not in (4, 5):
        raise js.JaxsusError(f"--weights takes 4 or 5 numbers (ACC DEFL TIRE POWER [WK]), got "
                             f"{len(weights)}")
    w_acc, w_defl, w_tire, w_power, w_wk = (list(weights) + [0.0])[:5]
    w_cg, w_pitch = ((args.body_weights or [HALF_CAR_WEIGHTS["w_cg"],
                                            HALF_CAR_WEIGHTS["w_pitch"]]) if half
                     else (0.0, 0.0))
    if args.objective == "lq":
        if args.lq_weights is None:
            raise js.JaxsusError("--objective lq needs --lq-weights Q1 Q2 Q3 (s^4/m^2, 1/m^2, "
                                 "1/m^2)")
        objective = LQObjective(*args.lq_weights)
    else:
        objective = Objective(w_acc=w_acc, w_defl=w_defl, w_tire=w_tire, w_power=w_power,
                              w_wk=w_wk, rattle=args.rattle, power_budget=args.power_budget,
                              constraints=args.constraints, margin_se=args.constraint_margin,
                              w_cg=w_cg, w_pitch=w_pitch)
    roads = tuple(js.iso_road(c, v) for c in args.classes for v in args.speeds)
    args.speed = args.speeds[0]  # the half car's (its wheelbase delay)
    vehicle = vehicle_from_args(args)
    refuse_rut_options(args, args.terrain == "rut")
    if args.terrain == "rut":
        if len(args.speeds) != 1:  # the rut grid's cells per period depend on the speed
            raise js.JaxsusError(f"--terrain rut tunes at one speed (its cells, speed dt / "
                                 f"n_sub long, depend on it): give one --speeds value, got "
                                 f"{len(args.speeds)}")
        terrain = rut_terrain_from_args(args, speed=args.speeds[0])
    else:
        terrain = js.Rigid() if args.terrain == "rigid" else js.load_soil(args.soil)
    design_w = tuple(args.lq_weights) if args.lq_weights else PAPER_WEIGHTS
    if args.fixed_impedance and args.controller not in ("vic", "modal"):
        raise js.JaxsusError("--fixed-impedance applies to --controller vic or modal only")
    vic, design = _start(args, vehicle, design_w)
    model = js.Model(vehicle=vehicle, terrain=terrain, controller=vic, dt=args.dt,
                     actuator=actuator_from_args(args))
    space = (_half_space(args, model) if half else
             default_space(model, fixed_impedance=args.fixed_impedance))
    space_keys = _describe_space(args, vic, space)
    n_steps = js.n_steps_for(args.duration, args.dt)
    ck = os.path.join(args.out, "checkpoint.npz")
    if args.method == "gradient":  # what `main` says on Ctrl-C
        args.checkpoint = ck
        args.resume_hint = "finished steps are in {ck}: rerun the command with --resume"
    if args.method != "gradient" and args.resume:
        raise js.JaxsusError(f"--resume continues a gradient run; --method {args.method} "
                             "runs in seconds and is not checkpointed")
    if os.path.exists(ck) and not args.resume:
        raise js.JaxsusError(f"{ck} exists: pass --resume to continue that run, or choose "
                             "another --out")
    scen = ", ".join(f"ISO {c} at {v:g} m/s" for c in args.classes for v in args.speeds)
    n_held = js.n_steps_for(args.heldout_duration, args.dt)
    common = dict(space=space, objective=objective, n_roads=args.n_roads, n_steps=n_steps,
                  seed=args.seed,  # the final report below scores the held-out roads itself
                  heldout=(args.n_heldout, n_held) if args.heldout_every else None,
                  heldout_every=args.heldout_every, progress=not args.no_progress,
                  time_budget=args.time_budget)
    unit = {"gradient": "steps", "cma-es": "generations", "random": "rounds"}[args.method]
    what = {"vic": "VIC", "preview": "preview law", "linear": "linear state feedback",
            "skyhook": "skyhook", "mlp": "MLP policy", "wheelbase": "wheelbase preview law",
            "coupled": "coupled half-car law",
            "modal": "modal VIC (heave and pitch)"}[args.controller]
    if half:
        what = f"half car ({vehicle.describe()}), {what}"
    print(f"jaxsus tune ({args.method}): {what} ("
          f"{'fixed impedance: ' if args.fixed_impedance else ''}{space_keys}), "
          f"{args.objective} objective, on {args.terrain} ground"
          + (f" ({terrain.name})" if args.terrain == "soft" else "")
          + (f" ({terrain.name}: the soil with memory, k_0 {float(terrain.rut.k_0):g} Pa/m, "
             f"A_u {float(terrain.rut.A_u):g} Pa/m^2, {terrain.n_sub} sub-steps, cells "
             f"{terrain.cell_size * 1e3:g} mm{', enveloping' if terrain.enveloping else ''})"
             if args.terrain == "rut" else "")
          + f", {scen}; {args.n_roads} {'fixed' if args.fixed_roads else 'fresh'} roads x "
          f"{args.duration:g} s per {'candidate' if args.method != 'gradient' else 'step'}, "
          f"{args.steps} {unit}" + (f", lr {args.lr:g}" if args.method == "gradient" else
                                     f" of {args.popsize}") + f", seed {args.seed}"
          + ("" if args.objective == "lq" else
             f"; constraints by {METHOD_WORDS[args.constraints]}"
             f" with a margin of {args.constraint_margin:g} standard errors"))
    print(model.actuator.describe())
    t0 = time.perf_counter()
    if args.method == "gradient":
        res = tune(model, roads, steps=args.steps, lr=args.lr, fixed_roads=args.fixed_roads,
                   checkpoint=ck, **common)
    elif args.method == "cma-es":
        res = cma_es(model, roads, generations=args.steps, popsize=args.popsize,
                     fixed_roads=args.fixed_roads, **common)
    else:  # random search: one fixed training set, so that scores compare
        res = random_search(model, roads, evaluations=args.steps * args.popsize,
                            batch=args.popsize, **common)
    train_s = time.perf_counter() - t0

    tuned_name = f"{args.controller}_tuned.json"
    with open(ensure_parent(os.path.join(args.out, tuned_name)), "w") as fh:
        json.dump(res.vic.to_dict(), fh, indent=1)
    with open(os.path.join(args.out, "history.csv"), "w", newline="") as fh:
        names = list(dict.fromkeys(k for row in res.history for k in row))  # held-out: some rows
        w = csv.DictWriter(fh, fieldnames=names, restval="")
        w.writeheader()
        w.writerows(res.history)
    _plot(res.history, os.path.join(args.out, "loss.png"))

    # Held-out roads: keys no training step used (one set per scenario).
    c = args.controller
    if c == "vic":
        controllers = {"passive": make_controller("passive"),
                       "lqr_paper": make_controller("lqr", vehicle),
                       "vic_untuned": vic, "vic_tuned": res.vic}
    elif c == "skyhook":
        controllers = {"passive": make_controller("passive"),
                       "lqr_paper": make_controller("lqr", vehicle),
                       "skyhook_start": vic, "skyhook_tuned": res.vic}
    elif half:
        controllers = {"passive": make_controller("passive"),
                       "lqr": make_controller("lqr", vehicle, lqr_weights=design_w)}
        if design is not None:
            controllers[f"{'coupled' if c == 'coupled' else c}_lq"] = design
        prefix = "preview" if c == "linear" else c
        controllers.update({f"{prefix}_start": vic, f"{prefix}_tuned": res.vic})
    else:
        controllers = {"passive": make_controller("passive"),
                       "lqr": make_controller("lqr", vehicle, lqr_weights=design_w)}
        if design is not None and design.K_preview.size:
            controllers["preview_lqr"] = design.controller()
        prefix = "preview" if c in ("preview", "linear") else c
        controllers.update({f"{prefix}_start": vic, f"{prefix}_tuned": res.vic})
    tuned_key = list(controllers)[-1]
    report = {"settings": {"classes": args.classes, "speeds_m_s": args.speeds,
                           "terrain": args.terrain, "soil": getattr(terrain, "name", "rigid"),
                           "n_roads": args.n_roads, "duration_s": args.duration,
                           "controller": args.controller, "objective": args.objective,
                           "lq_weights": args.lq_weights,
                           "preview_horizon_s": (args.preview_horizon
                                                 if args.controller in ("preview", "mlp")
                                                 else None),
                           "steps_run": len(res.history), "time_budget_s": args.time_budget,
                           "constraints": (None if args.objective == "lq" else
                                           args.constraints),
                           "constraint_margin_se": args.constraint_margin,
                           "multipliers": (None if res.multipliers is None else
                                           dict(zip(CONSTRAINT_NAMES,
                                                    np.asarray(res.multipliers).tolist()))),
                           "method": args.method, "steps": args.steps, "lr": args.lr,
                           "popsize": args.popsize, "seed": args.seed,
                           "train_road_seconds": res.history[-1]["road_s"],
                           "weights": weights, "rattle_m": args.rattle,
                           "vehicle": vehicle.describe() if half else "quarter",
                           "body_weights": [w_cg, w_pitch] if half else None,
                           "shared_gains": bool(args.shared_gains),
                           "power_budget_w": args.power_budget,
                           "fixed_impedance": args.fixed_impedance,
                           "actuator": model.actuator.to_dict(),
                           "end_stops": end_stops_dict(vehicle),
                           "heldout_roads": args.n_heldout,
                           "heldout_duration_s": args.heldout_duration,
                           "train_wall_s": train_s}, "scenarios": []}
    for i, road in enumerate(roads):
        held = heldout_roads(args.seed, road, args.n_heldout, n_held + vehicle.delay_steps,
                             args.dt, scenario=i)  # n_held periods (the half car's front ahead)
        ms = {name: js.simulate(eqx.tree_at(lambda m: m.controller, model, c),
                                held).metrics.as_dict() for name, c in controllers.items()}
        summaries = {name: _summary(m, ms["passive"]) for name, m in ms.items()}
        if args.objective == "lq":
            for name, m in ms.items():
                summaries[name]["lq_cost"] = float(objective(js.Metrics.from_values(
                    {k: np.asarray(m[k]) for k in objective.metric_names()[0]})))
        for sm in summaries.values():  # each constraint as stated (no margin)
            sm["constraints"] = objective.constraint_report(_constraint_values(sm))
        report["scenarios"].append({
            "road_class": args.classes[i // len(args.speeds)],
            "speed_m_s": args.speeds[i % len(args.speeds)], "controllers": summaries,
            "constraints": summaries[tuned_key]["constraints"]})
    report["constraints_hold"] = all(v["holds"] for sc in report["scenarios"]
                                     for v in sc["constraints"].values())
    with open(os.path.join(args.out, "heldout.json"), "w") as fh:
        json.dump(report, fh, indent=1)

    for sc in report["scenarios"]:
        print(f"\nheld-out: {args.n_heldout} roads x {args.heldout_duration:g} s, ISO "
              f"{sc['road_class']} at {sc['speed_m_s']:g} m/s (mean [95 % CI of the mean])")
        if half:
            _print_half(sc)
        else:
            print(f"{'controller':<13}{'RMS acc/passive':>24}{'RMS tire/passive':>24}"
                  f"{'RMS defl/passive':>24}{'power W':>18}{'max peak mm':>13}")
        for name, s in ({} if half else sc["controllers"]).items():
            def cell(k, s=s):
                if "relative_to_passive" not in s[k]:
                    return f"{'-':>24}"
                lo, hi = s[k]["relative_ci95"]
                return (f"{100 * s[k]['relative_to_passive']:>9.1f} % "
                        f"[{100 * lo:.1f}, {100 * hi:.1f}]")
            p = s["mean_abs_power"]
            lq = f"   LQ cost {s['lq_cost']:.4f}" if "lq_cost" in s else ""
            print(f"{name:<13}{cell('rms_body_acc'):>24}{cell('rms_tire_defl'):>24}"
                  f"{cell('rms_susp_defl'):>24}{p['mean']:>10.1f} "
                  f"[{p['ci95'][0]:.0f}, {p['ci95'][1]:.0f}]"
                  f"{1e3 * s['max_peak_susp_defl_m']:>10.1f}{lq}")
        cons = sc["constraints"]
        if not cons:
            print(f"constraints of {tuned_key}: none (the LQ objective)")
        for name, v in cons.items():
            scale, unit_s = (1e3, " mm") if v["unit"] == "m" else (
                (100.0, " %") if v["unit"].endswith("passive") else (1.0, " W"))
            print(f"constraint {name:<13} {tuned_key}: held-out {scale * v['value']:.1f}"
                  f"{unit_s} against {scale * v['bound']:g}{unit_s}: "
                  + (f"holds ({100 * v['margin']:.1f} % of the bound to spare)" if v["holds"]
                     else f"VIOLATED (by {-100 * v['margin']:.1f} % of the bound)"))
    use = {"vic": "--vic-params FILE", "preview": "--preview-params FILE",
           "linear": "--controller preview --preview-params FILE", "mlp": "--mlp-params FILE",
           "wheelbase": "--controller wheelbase --preview-params FILE",
           "coupled": "--controller coupled --preview-params FILE",
           "modal": "--controller modal --vic-params FILE",
           "skyhook": f"--skyhook-c {float(getattr(res.vic, 'c_sky', 0.0)):.6g}"}[c]
    if half:
        use = f"--vehicle {args.vehicle} --speed {args.speed:g} {use}"
    print(f"\ntrained in {train_s:.1f} s ({res.history[-1]['road_s']:,.0f} training "
          f"road-seconds simulated, {len(res.history)} {unit}); wrote {args.out}/{tuned_name} "
          f"(use it with {use}), history.csv, loss.png, heldout.json")
    return 0


def _print_half(sc) -> None:
    """The half car's held-out table: heave and pitch at the centre of mass, each corner's
    tire deflection, power and peak deflection."""
    def cell(s, k):
        if k not in s or "relative_to_passive" not in s[k]:
            return f"{'-':>22}"
        lo, hi = s[k]["relative_ci95"]
        return f"{100 * s[k]['relative_to_passive']:>8.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"

    print(f"{'controller':<17}{'heave acc/passive':>22}{'pitch acc/passive':>22}"
          f"{'tire F/passive':>22}{'tire R/passive':>22}{'power F+R W':>13}{'peak F/R mm':>14}")
    for name, s in sc["controllers"].items():
        p = s["mean_abs_power_front"]["mean"] + s["mean_abs_power_rear"]["mean"]
        print(f"{name:<17}{cell(s, 'rms_acc_cg')}{cell(s, 'rms_acc_pitch')}"
              f"{cell(s, 'rms_tire_defl_front')}{cell(s, 'rms_tire_defl_rear')}{p:>13.1f}"
              f"{1e3 * s['peak_susp_defl_front']['mean']:>7.1f}/"
              f"{1e3 * s['peak_susp_defl_rear']['mean']:.1f}"
              + (f"   LQ cost {s['lq_cost']:.4f}" if "lq_cost" in s else ""))


def register(sub) -> None:
    t = sub.add_parser("tune", help="tune a controller (VIC, preview law, linear feedback, "
                       "skyhook, MLP policy) on random roads; report on held-out roads")
    t.add_argument("--classes", nargs="+", default=[DEFAULT_ROAD_CLASS],
                   help=f"ISO 8608 classes trained jointly (default {DEFAULT_ROAD_CLASS})")
    t.add_argument("--speeds", nargs="+", type=positive_float("--speeds"),
                   default=[DEFAULT_SPEED], help=f"m/s (default {DEFAULT_SPEED:g})")
    t.add_argument("--terrain", default="soft", choices=["rigid", "soft", "rut"],
                   help="rigid, soft (the memoryless soil, default) or rut (the soil with "
                        "memory, docs/rut-soil.md: over 100 x the memoryless step's cost, so "
                        "small batches; one --speeds value)")
    add_soil(t)
    add_rut_options(t)
    add_dt(t)
    add_actuator_options(t)
    add_end_stops(t)
    t.add_argument("--n-roads", type=positive_int("--n-roads"), default=64,
                   help="training roads per step and scenario (default 64)")
    t.add_argument("--duration", type=positive_float("--duration"), default=TRAIN_DURATION,
                   help="training road length, s (default the held-out length, "
                        f"{TRAIN_DURATION:g}: the VIC's stiffness acts on the absolute body "
                        "height, so road drift, and with it the peak deflection, grows with "
                        "road length)")
    t.add_argument("--method", choices=["gradient", "cma-es", "random"], default="gradient",
                   help="gradient (Adam through the simulator, default); cma-es or random "
                        "(derivative-free baselines, forward simulations only)")
    t.add_argument("--steps", type=positive_int("--steps"), default=100,
                   help="optimiser steps; for cma-es generations, for random rounds of "
                        "--popsize candidates (default 100)")
    t.add_argument("--popsize", type=number("--popsize", int, lo=2, strict=False), default=10,
                   help="candidates per cma-es generation / random-search round (default 10)")
    t.add_argument("--lr", type=positive_float("--lr"), default=0.05,
                   help="peak learning rate of Adam on the unconstrained vector (default 0.05)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--rattle", type=positive_float("--rattle"), default=DEFAULT_RATTLE,
                   help=f"rattle space, m: the largest training peak within it (default "
                        f"{DEFAULT_RATTLE:g})")
    t.add_argument("--weights", type=nonnegative_float("--weights"), nargs="+",
                   default=None,
                   metavar="W", help="loss weights ACC DEFL TIRE POWER [WK]: relative RMS "
                   "body acceleration, suspension and tire deflection, power / 100 W, and "
                   "optionally the relative ISO 2631 Wk-weighted RMS acceleration (default "
                   "comfort only: 1 0 0 0; the half car: 0 0 0 0, averaged over its corners, "
                   "with --body-weights)")
    add_vehicle(t, speed=False)
    t.add_argument("--body-weights", type=nonnegative_float("--body-weights"), nargs=2,
                   metavar=("CG", "PITCH"), default=None,
                   help="the half car's loss weights on its relative RMS heave acceleration "
                        "at the centre of mass (rms_acc_cg) and relative RMS pitch "
                        "acceleration (rms_acc_pitch) (default {:g} {:g}; docs/tuning.md)"
                        .format(HALF_CAR_WEIGHTS["w_cg"], HALF_CAR_WEIGHTS["w_pitch"]))
    t.add_argument("--shared-gains", action="store_true",
                   help="the half car's VIC: one gain set for both corners (default: each "
                        "corner its own)")
    t.add_argument("--power-budget", type=positive_float("--power-budget"), default=None,
                   help="mean |power| budget, W (default none)")
    t.add_argument("--fixed-impedance", action="store_true",
                   help="tune only M_base, C_base, K_base with every adaptation gain 0")
    t.add_argument("--fixed-roads", action="store_true",
                   help="one fixed training set instead of fresh roads every step")
    t.add_argument("--vic-reference", choices=["absolute", "tracked"], default=None,
                   help="the VIC's position reference: absolute (the paper's x_e = z_s - "
                        "z_s0) or tracked (z_ref a low pass of the wheel, its corner f_ref "
                        "tuned too); default the --init file's, else absolute")
    t.add_argument("--controller", choices=["vic", "preview", "linear", "skyhook", "mlp",
                                            "wheelbase", "coupled", "modal"],
                   default="vic",
                   help="what to tune: the VIC (default), the linear preview law (its 4 "
                        "state gains and one gain per road sample ahead), linear state "
                        "feedback (the 4 gains u = -K x, started from the LQR; written as a "
                        "preview parameter file with no preview gains), skyhook (c_sky) or "
                        "an MLP policy (every weight; see --mlp-*); with --vehicle half "
                        "each law per corner (not mlp), and the half car's own: wheelbase (the "
                        "rear corner previews the road between the axles, no sensor) and "
                        "coupled (the coupled half-car law, 2 x 8 state and 2 x n road gains) "
                        "and modal (the VIC on the body's heave and pitch: 2 x 8 gains)")
    t.add_argument("--preview-horizon", type=nonnegative_float("--preview-horizon"),
                   default=0.2, metavar="SECONDS",
                   help="preview horizon of --controller preview and mlp, s (a whole number "
                        "of periods; 0: no preview; default 0.2)")
    t.add_argument("--mlp-width", type=positive_int("--mlp-width"), default=DEFAULT_WIDTH,
                   help=f"units per hidden layer of --controller mlp (>= 1, default "
                        f"{DEFAULT_WIDTH})")
    t.add_argument("--mlp-depth", type=positive_int("--mlp-depth"), default=DEFAULT_DEPTH,
                   help=f"hidden layers of --controller mlp (>= 1, default {DEFAULT_DEPTH})")
    t.add_argument("--mlp-decimation", type=positive_int("--mlp-decimation"),
                   default=DEFAULT_DECIMATION,
                   help="the MLP reads every this-many-th previewed road sample (>= 1, "
                        f"dividing the horizon's periods; default {DEFAULT_DECIMATION})")
    t.add_argument("--mlp-force-scale", type=positive_float("--mlp-force-scale"), default=None,
                   metavar="N", help="F_scale of F = F_scale tanh(.), N (default the "
                   f"--force-limit, else {DEFAULT_FORCE_SCALE:g})")
    t.add_argument("--constraints", choices=list(CONSTRAINT_METHODS), default="lagrangian",
                   help="how the constraints enter the relative objective: lagrangian "
                        "(augmented Lagrangian with multiplier updates, default) or penalty "
                        "(the fixed quadratic penalty)")
    t.add_argument("--constraint-margin", type=nonnegative_float("--constraint-margin"),
                   default=DEFAULT_MARGIN_SE, metavar="Z",
                   help="hold the mean constraints (road holding, power) with Z standard "
                        "errors of their mean over the training roads to spare (>= 0, "
                        f"default {DEFAULT_MARGIN_SE:g})")
    t.add_argument("--objective", choices=["relative", "lq"], default="relative",
                   help="relative: --weights on metrics relative to passive, with the "
                        "constraints (default); lq: the LQ cost q1 ms(a_s) + q2 ms(defl) + "
                        "q3 ms(tire) of --lq-weights, no constraints")
    t.add_argument("--lq-weights", type=nonnegative_float("--lq-weights"), nargs=3,
                   metavar=("Q1", "Q2", "Q3"), default=None,
                   help="LQ weights (s^4/m^2, 1/m^2, 1/m^2) of --objective lq; also the "
                        "design weights of --init lqr / preview-lqr (default the paper's)")
    t.add_argument("--init", help="start: a VIC parameter JSON (default the untuned VIC; for "
                   "--controller modal a per-corner VIC's, mapped, or a modal VIC's); for "
                   "--controller preview, linear or mlp: lqr (the no-preview LQR, every preview "
                   "gain 0; default), preview-lqr (the analytic design) or a parameter JSON of "
                   "that controller; for skyhook a JSON {\"c_sky\": N s/m} (default 5000)")
    t.add_argument("--time-budget", type=positive_float("--time-budget"), default=None,
                   metavar="SECONDS", help="stop after the first step / generation / round "
                   "past this training wall time, s, and write every output as if the run had "
                   "ended there (default none)")
    t.add_argument("--n-heldout", type=positive_int("--n-heldout"), default=64,
                   help="held-out roads per scenario (default 64)")
    t.add_argument("--heldout-duration", type=positive_float("--heldout-duration"),
                   default=HELDOUT_DURATION, help=f"s (default {HELDOUT_DURATION:g})")
    t.add_argument("--heldout-every", type=number("--heldout-every", int, lo=0, strict=False),
                   default=10, help="score the current parameters on the held-out roads every "
                   "this many steps, shown on the progress bar and in history.csv (monitoring "
                   "only; 0: never during training; the final report always runs; default 10)")
    t.add_argument("--out", default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    t.add_argument("--resume", action="store_true",
                   help="continue the run whose checkpoint is in --out")
    t.add_argument("--no-progress", action="store_true")
    t.set_defaults(func=run)
