"""Preview on soft soil, with and without a real actuator: tuned laws against the best LQR.

The preview experiments 3 and 4 of docs/tuning.md. Scenario: `jaxsus tune`'s default
(ISO C, 20 m/s,
sandy loam 15 %, relative objective: RMS body acceleration relative to passive, the
largest peak within the 0.075 m rattle space, RMS tire deflection no worse than passive,
both by the augmented Lagrangian with its 2-standard-error margin); `--actuator` adds
the real actuator (10 Hz bandwidth, 1.5 kN force limit). On the 64 held-out roads x
10 s of seed 0 (the same as `jaxsus tune`'s and experiments/lqr_pareto.py's):

1. the LQR family (a log grid of q2/q1, q3/q1 as in lqr_pareto.py, on this scenario, so
   with the actuator when there is one) and its best member within both constraints:
   the best no-preview LQR;
2. `jaxsus tune` (called in-process, its defaults otherwise) for `--controller preview`
   (the 204-gain linear preview law, 0.2 s), `--controller mlp` (the 1 946-weight policy
   with 0.2 s of preview) and `--controller vic`, the first two started from that best
   LQR (`--init lqr --lq-weights 1 q2/q1 q3/q1`), each with a training time budget
   (`--time-budget`; for the preview law and the MLP `--steps` is set from it so that
   the cosine schedule ends near it; the VIC keeps the default 100 steps: `jaxsus tune`'s
   default run, cut by the budget only if it runs slower than the budget);
3. the held-out report of each run (mean and 95 % CI over roads, each constraint as
   stated, without the training margin), against the target: RMS body acceleration at
   most 30 % of passive (45 % with the actuator) with every constraint held.

    python experiments/preview_soft.py [--actuator] [--budget 240] [--vic-budget 150]
                                       [--n-grid 12] [--n-local 8] [--quick]
                                       [--out experiments/out]

Seeds: tuning seed 0 (training keys and the MLP's initial hidden weights), held-out
seed 0. Writes preview_soft[_actuator].json (the grid, every run's held-out report,
wall times), .md (the table) and .png, and each run's `jaxsus tune` outputs (the tuned
parameter file, history.csv, heldout.json, loss.png) in preview_soft[_actuator]/<law>/.
SI units (m, N, W, s).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, os.path.dirname(__file__))

import jaxsus  # noqa: E402

jaxsus.configure()  # as the CLI: float64, one XLA device per core

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from common import default_model, default_road, relative, with_controller  # noqa: E402

import jaxsus as js  # noqa: E402
from jaxsus._progress import Progress  # noqa: E402
from jaxsus.cli import main as cli  # noqa: E402
from jaxsus.tuning import DEFAULT_RATTLE, heldout_roads  # noqa: E402

BANDWIDTH_HZ, FORCE_LIMIT_N = 10.0, 1500.0
TARGET = {False: 0.30, True: 0.45}  # held-out RMS body acceleration / passive: the targets
HORIZON = 0.2  # s
RATIO_RANGE = (1e-1, 1e7)  # q2/q1, q3/q1 (as lqr_pareto.py)
# One extra design point: lqr_pareto.py's best under the constraints on the road generator
# of an earlier release (today's best, 645 and 2.15e4, lies inside LOCAL's grid below).
ANCHOR = (268.0, 2.15e4)
# A fine local grid around the front's feasible corner (where the coarse grid's best
# feasible designs lie too far apart): q2/q1 x q3/q1, 8 x 8 log points.
LOCAL = ((30.0, 3e3), (5e3, 3e5), 8)
# Training seconds per gradient step on this 2-core machine, shared (experiment 3's runs:
# preview 72 steps in 112 s, MLP about 3.6 s): sets --steps so that the cosine schedule
# ends near the time budget, which stops the run if it is slower.
STEP_S = {"preview": 1.6, "mlp": 3.6}
LAWS = {"preview": "linear preview law (204 gains), tuned",
        "mlp": "MLP policy with preview (1 946 weights), tuned", "vic": "VIC, tuned"}


def lqr_grid(model, held, n_grid: int, n_local: int = LOCAL[2]):
    """Every stabilising LQR of the log grid (and the anchor) on `held`: relative metrics."""
    ratios = np.geomspace(*RATIO_RANGE, n_grid)
    (l2, h2), (l3, h3), _ = LOCAL
    designs = ([(float(a), float(b)) for a in ratios for b in ratios] + [ANCHOR]
               + [(float(a), float(b)) for a in np.geomspace(l2, h2, n_local)
                  for b in np.geomspace(l3, h3, n_local)])
    keep, gains = [], []
    for r2, r3 in designs:
        try:
            gains.append(np.asarray(js.LQR.design(model.vehicle, 1.0, r2, r3).K))
            keep.append((r2, r3))
        except js.JaxsusError:  # no stabilising gain: not in the family
            pass
    passive = js.simulate(with_controller(model, js.Passive()), held).metrics
    sim = jax.jit(jax.vmap(lambda K: js.simulate(with_controller(model, js.LQR(K=K)),
                                                 held).metrics))
    rows, chunk = [], max(1, n_grid)
    bar = Progress(len(gains), "LQR grid", "designs")
    for i in range(0, len(gains), chunk):
        ms = sim(jnp.asarray(np.stack(gains[i:i + chunk])))
        for j in range(len(gains[i:i + chunk])):
            rows.append(relative(jax.tree.map(lambda x, j=j: x[j], ms), passive))
        bar.update(min(i + chunk, len(gains)))
    bar.close()
    for (r2, r3), r in zip(keep, rows):
        r.update({"q2_over_q1": r2, "q3_over_q1": r3})
    feasible = [r for r in rows if r["rel_tire"] <= 1.0 and r["max_peak_m"] <= DEFAULT_RATTLE]
    best = min(feasible, key=lambda r: r["rel_acc"]) if feasible else None
    return rows, best


def tune_one(law: str, args, weights, out_dir: str) -> dict:
    """One `jaxsus tune` run (in-process); its held-out report and wall time."""
    budget = args.vic_budget if law == "vic" else args.budget
    given = getattr(args, f"{law}_steps", None)
    steps = (100 if law == "vic" else given if given  # vic: the default
             else max(2, int(budget / STEP_S[law])))
    argv = ["tune", "--controller", law, "--out", out_dir, "--seed", str(args.seed),
            "--time-budget", f"{budget:g}", "--steps", str(steps), "--heldout-every", "0"]
    if law != "vic":
        argv += ["--init", "lqr", "--lq-weights", "1", f"{weights[0]:g}", f"{weights[1]:g}",
                 "--preview-horizon", f"{args.horizon:g}"]
    if args.actuator:
        argv += ["--actuator-bandwidth", f"{BANDWIDTH_HZ:g}", "--force-limit",
                 f"{FORCE_LIMIT_N:g}"]
    if args.quick:
        argv += ["--n-roads", "2", "--duration", "0.5", "--n-heldout", "2",
                 "--heldout-duration", "0.5", "--no-progress"]
        if law == "mlp":
            argv += ["--mlp-width", "2", "--mlp-depth", "1", "--mlp-decimation", "5"]
    if os.path.exists(out_dir):
        shutil.rmtree(out_dir)
    print("jaxsus " + " ".join(argv), flush=True)
    t = time.perf_counter()
    rc = cli(argv)
    wall = time.perf_counter() - t
    if rc != 0:
        raise SystemExit(f"jaxsus tune --controller {law} failed (exit {rc})")
    ck = os.path.join(out_dir, "checkpoint.npz")
    if os.path.exists(ck):  # the run finished: the tuned file has everything
        os.remove(ck)
    with open(os.path.join(out_dir, "heldout.json")) as fh:
        report = json.load(fh)
    return {"argv": argv, "wall_s": wall, "report": report}


def _summary_row(s: dict) -> dict:
    g = lambda k: s[k]  # noqa: E731
    return {"rel_acc": g("rms_body_acc")["relative_to_passive"],
            "rel_acc_ci95": g("rms_body_acc")["relative_ci95"],
            "rel_tire": g("rms_tire_defl")["relative_to_passive"],
            "rel_tire_ci95": g("rms_tire_defl")["relative_ci95"],
            "rel_defl": g("rms_susp_defl")["relative_to_passive"],
            "power_w": g("mean_abs_power")["mean"], "max_peak_m": s["max_peak_susp_defl_m"],
            "constraints": s.get("constraints", {})}


def _table(res: dict) -> str:
    target = res["target_rel_acc"]
    best = res["lqr_best"]
    lines = ["| controller | RMS body acc / passive [95 % CI] | against target "
             f"{100 * target:.0f} % | RMS tire / passive (bound 100 %) | max peak, mm "
             f"(bound {1e3 * DEFAULT_RATTLE:g}) | RMS defl / passive | power, W | "
             "training wall s (steps) | run wall s |", "|---" * 9 + "|"]

    def line(name, r, train="-", wall="-"):
        ci = r.get("rel_acc_ci95")
        acc = f"{100 * r['rel_acc']:.1f} %" + (
            f" [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]" if ci else "")
        verdict = ("met" if r["rel_acc"] <= target else
                   f"missed by {100 * (r['rel_acc'] - target):.1f} points")
        tire_ok = r["rel_tire"] <= 1.0
        peak_ok = r["max_peak_m"] <= DEFAULT_RATTLE
        tire = (f"{100 * r['rel_tire']:.1f} %: " + (
            f"holds ({100 * (1 - r['rel_tire']):.1f} % spare)" if tire_ok else "VIOLATED"))
        peak = (f"{1e3 * r['max_peak_m']:.1f}: " + (
            f"holds ({100 * (1 - r['max_peak_m'] / DEFAULT_RATTLE):.1f} % spare)"
            if peak_ok else "VIOLATED"))
        lines.append(f"| {name} | {acc} | {verdict} | {tire} | {peak} | "
                     f"{100 * r['rel_defl']:.1f} % | {r['power_w']:.0f} | {train} | {wall} |")

    if best is not None:
        line(f"best no-preview LQR within both constraints (q2/q1 {best['q2_over_q1']:.3g}, "
             f"q3/q1 {best['q3_over_q1']:.3g})", best)
    for law, run in res["runs"].items():
        if law == "preview" and "preview_lqr" in run["controllers"]:
            line("its analytic preview design (rigid model, 0.2 s)",
                 run["controllers"]["preview_lqr"])
        st = run["settings"]
        line(LAWS[law], run["controllers"]["tuned"],
             f"{st['train_wall_s']:.0f} ({st['steps_run']} of {st['steps']})",
             f"{run['wall_s']:.0f}")
    lines.append("")
    lines.append(f"{len(res['lqr_grid'])} stabilising LQR designs "
                 f"({res['n_grid']}^2 log grid of q2/q1, q3/q1 in [{RATIO_RANGE[0]:g}, "
                 f"{RATIO_RANGE[1]:g}] s^-4, plus {ANCHOR[0]:g}, {ANCHOR[1]:g} and a "
                 f"{res.get('n_local', LOCAL[2])}^2 log grid of q2/q1 in "
                 f"[{LOCAL[0][0]:g}, {LOCAL[0][1]:g}], "
                 f"q3/q1 in [{LOCAL[1][0]:g}, {LOCAL[1][1]:g}]), "
                 f"{res['n_feasible']} within both constraints; held-out {res['held_roads']} "
                 f"roads x {res['held_duration_s']:g} s. Whole script: {res['wall_s']:.0f} s.")
    return "\n".join(lines)


def _plot(res: dict, path: str) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 4.8), layout="constrained")
    FigureCanvasAgg(fig)
    a1, a2 = fig.subplots(1, 2)
    plot_pareto(a1, res)
    plot_kernel(a2, res)
    fig.savefig(path, dpi=110)


def plot_pareto(ax, res: dict, legend: bool = True) -> None:
    """The LQR grid (comfort against road holding) with every tuned law marked."""
    g = res["lqr_grid"]
    acc = np.array([r["rel_acc"] for r in g])
    tire = np.array([r["rel_tire"] for r in g])
    ok = np.array([r["rel_tire"] <= 1 and r["max_peak_m"] <= DEFAULT_RATTLE for r in g])
    ax.scatter(acc[~ok], tire[~ok], s=10, marker="x", color="0.6",
               label="LQR, violates a constraint")
    ax.scatter(acc[ok], tire[ok], s=14, color="C0", label="LQR, within both constraints")
    marks = [("best no-preview LQR", res["lqr_best"], "s", "k")]
    run = res["runs"].get("preview")
    if run and "preview_lqr" in run["controllers"]:
        marks.append(("analytic preview (rigid model)", run["controllers"]["preview_lqr"],
                      "v", "C4"))
    for (law, mk, c) in (("vic", "D", "C2"), ("preview", "*", "C3"), ("mlp", "P", "C1")):
        if law in res["runs"]:
            marks.append((LAWS[law], res["runs"][law]["controllers"]["tuned"], mk, c))
    for name, r, mk, c in marks:
        if r is not None:
            ax.scatter(r["rel_acc"], r["rel_tire"], s=150, marker=mk, color=c,
                       edgecolor="k", lw=0.8, zorder=5, label=name)
    ax.axhline(1.0, color="grey", ls="--", lw=1, label="road-holding bound (passive)")
    ax.axvline(res["target_rel_acc"], color="r", ls=":", lw=1,
               label=f"target {100 * res['target_rel_acc']:.0f} % of passive")
    ax.set(xlim=(0, 1.2), ylim=(0.4, 2.5), xlabel="held-out RMS body acceleration / passive [-]",
           ylabel="held-out RMS tire deflection / passive [-]", title=res["title"])
    ax.grid(alpha=0.3)
    if legend:
        ax.legend(fontsize=7, loc="upper right")


def plot_kernel(ax, res: dict) -> None:
    """The tuned linear preview kernel K_j against the analytic one (rigid model)."""
    run = res["runs"].get("preview")
    if not run:
        return
    for name, kp, st in (("analytic, rigid model (preview_lqr)", run["analytic_K_preview"], "k-"),
                         ("tuned (start: 0)", run["tuned_K_preview"], "C3-")):
        j = np.arange(1, len(kp) + 1) * run["dt"]
        ax.plot(j, kp, st, lw=2 if st == "k-" else 1.2, label=name)
    ax.axhline(0, color="grey", lw=0.6)
    ax.set(xlabel="preview time j dt [s]", ylabel="preview gain K_j [N/m]",
           title="preview kernel: tuned against analytic (same weights)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--actuator", action="store_true",
                   help=f"the real actuator ({BANDWIDTH_HZ:g} Hz, {FORCE_LIMIT_N:g} N): "
                   "experiment 4")
    p.add_argument("--budget", type=float, default=240.0,
                   help="training time budget of the preview and MLP runs, s (default 240)")
    p.add_argument("--vic-budget", type=float, default=150.0,
                   help="training time budget of the VIC run, s (default 150)")
    for law in ("preview", "mlp"):
        p.add_argument(f"--{law}-steps", type=int, default=None,
                       help=f"gradient steps of the {law} run (default: the budget over an "
                       f"estimated {STEP_S[law]:g} s per step)")
    p.add_argument("--laws", nargs="+", default=list(LAWS), choices=list(LAWS),
                   help="which controllers to tune (default all)")
    p.add_argument("--horizon", type=float, default=HORIZON, help="preview horizon, s")
    p.add_argument("--n-grid", type=int, default=12, help="LQR grid points per weight ratio")
    p.add_argument("--n-local", type=int, default=LOCAL[2],
                   help="points per ratio of the fine grid near the feasible front (default 8)")
    p.add_argument("--seed", type=int, default=0, help="tuning seed (default 0)")
    p.add_argument("--quick", action="store_true",
                   help="tiny sizes (2 roads x 0.5 s, 2 steps, a 3 x 3 grid): a smoke run")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "out"))
    p.add_argument("--report-only", action="store_true",
                   help="measure nothing: re-render the table and figure from the JSON")
    args = p.parse_args(argv)
    if args.quick:
        args.n_grid, args.n_local, args.budget, args.vic_budget = 3, 2, 5.0, 5.0
        args.horizon = 0.01
    stem = os.path.join(args.out, "preview_soft" + ("_actuator" if args.actuator else "")
                        + ("_quick" if args.quick else ""))
    if args.report_only:
        with open(stem + ".json") as fh:
            res = json.load(fh)
    else:
        res = measure(args, stem)
        with open(stem + ".json", "w") as fh:
            json.dump(res, fh, indent=1, default=lambda o: np.asarray(o).tolist())
    table = _table(res)
    with open(stem + ".md", "w") as fh:
        steps = "".join(f" --{law}-steps {run['settings']['steps']}"
                        for law, run in res["runs"].items() if law != "vic")
        fh.write(f"Generated by `python experiments/preview_soft.py"
                 f"{' --actuator' if args.actuator else ''} --budget {res['budget_s']:g} "
                 f"--vic-budget {res['vic_budget_s']:g}{steps}"
                 f"{' --quick' if args.quick else ''}`; "
                 f"{res['title']}.\n\n" + table + "\n")
    _plot(res, stem + ".png")
    print(table)
    print(f"wrote {stem}.json, .md, .png")
    return 0


def measure(args, stem: str) -> dict:
    t0 = time.perf_counter()
    actuator = (js.Actuator(bandwidth_hz=BANDWIDTH_HZ, force_limit=FORCE_LIMIT_N)
                if args.actuator else None)
    model = default_model(actuator)
    held_shape = (2, 500) if args.quick else (64, js.n_steps_for(10.0, model.dt))
    held = heldout_roads(0, default_road(), *held_shape, model.dt)
    rows, best = lqr_grid(model, held, args.n_grid, args.n_local)
    weights = ((best["q2_over_q1"], best["q3_over_q1"]) if best is not None else ANCHOR)
    print(f"best no-preview LQR within both constraints: q2/q1 {weights[0]:.3g}, "
          f"q3/q1 {weights[1]:.3g}" + ("" if best is None else
                                       f": {100 * best['rel_acc']:.1f} % of passive"),
          flush=True)
    runs = {}
    for law in args.laws:
        r = tune_one(law, args, weights, os.path.join(stem, law))
        rep = r["report"]
        ctrls = rep["scenarios"][0]["controllers"]
        tuned_key = [k for k in ctrls if k.endswith("_tuned")][0]
        entry = {"argv": r["argv"], "wall_s": r["wall_s"], "settings": rep["settings"],
                 "constraints_hold": rep["constraints_hold"],
                 "controllers": {("tuned" if k == tuned_key else k): _summary_row(v)
                                 for k, v in ctrls.items()}}
        if law == "preview":
            with open(os.path.join(stem, law, "preview_tuned.json")) as fh:
                tuned = json.load(fh)
            design = js.preview_lqr(model.vehicle, 1.0, *weights, horizon=args.horizon,
                                    dt=model.dt)
            entry.update(tuned_K=tuned["K"], tuned_K_preview=tuned["K_preview"],
                         analytic_K=design.K.tolist(),
                         analytic_K_preview=design.K_preview.tolist(), dt=model.dt)
        runs[law] = entry
    with contextlib.suppress(OSError):
        os.rmdir(stem)  # only if nothing was written there
    title = ("sandy loam 15 %, ISO C, 20 m/s" + (
        f", actuator {BANDWIDTH_HZ:g} Hz / {FORCE_LIMIT_N / 1e3:g} kN" if args.actuator
        else ", ideal actuator"))
    return {"title": title, "actuator": args.actuator, "target_rel_acc": TARGET[args.actuator],
            "budget_s": args.budget, "vic_budget_s": args.vic_budget, "n_grid": args.n_grid,
            "n_local": args.n_local,
            "held_roads": held_shape[0], "held_duration_s": float(held_shape[1] * model.dt),
            "lqr_grid": rows, "lqr_best": best, "lqr_weights_used": list(weights),
            "n_feasible": sum(r["rel_tire"] <= 1 and r["max_peak_m"] <= DEFAULT_RATTLE
                              for r in rows),
            "runs": runs, "wall_s": time.perf_counter() - t0, "seed": args.seed}


if __name__ == "__main__":
    sys.exit(main())
