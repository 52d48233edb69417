"""`jaxsus lqr`: the LQR design on the rigid-road quarter car, and with `--preview` the
LQ-optimal preview law (discrete time, the road ahead)."""

from __future__ import annotations

import json
import sys

import numpy as np

from .._io import ensure_parent
from .._model import DEFAULT_DT
from ..controllers import PAPER_WEIGHTS
from ._args import add_soil, nonnegative_float, positive_float


def _preview(args) -> int:
    import jaxsus as js

    vehicle = js.Vehicle()
    k_t = None
    if args.terrain == "soft":  # the tire in series with the soil, linearised at rest
        soil = js.load_soil(args.soil)
        k_t = float(js.linearise(js.Model(vehicle=vehicle, terrain=soil)).k_eq)
    d = js.preview_lqr(vehicle, *args.weights, horizon=args.preview, dt=args.dt, k_t=k_t)
    out = {**d.to_dict(), "weights": list(args.weights), "terrain": args.terrain}
    if k_t is not None:
        out["k_eq_n_per_m"] = k_t
    if args.out:
        with open(ensure_parent(args.out), "w") as fh:
            json.dump({k: out[k] for k in ("K", "K_preview", "dt", "horizon_s",
                                           "level_gain")}, fh, indent=2)
    if args.json:
        print(json.dumps(out))
        if args.out:
            print(f"wrote {args.out}", file=sys.stderr)
        return 0
    q1, q2, q3 = args.weights
    model = "rigid road" if k_t is None else \
        f"linearised soft soil {args.soil} (k_eq = {k_t / 1e3:.1f} kN/m)"
    print(f"LQ-optimal preview law, {model}, q1={q1:g}, q2={q2:g}, q3={q3:g}, "
          f"horizon {d.horizon_s:g} s = {len(d.K_preview)} periods of dt = {d.dt:g} s")
    print("u = -K x - sum_j K_j (z_r[k+j] - z_r[k]) (N); x as for `jaxsus lqr`")
    units = ["N/m", "N s/m", "N/m", "N s/m"]
    print("K = [" + ", ".join(f"{k:.6g} {u}" for k, u in zip(d.K, units)) + "]")
    if len(d.K_preview):
        Kp = d.K_preview
        print(f"K_j (N/m): first {Kp[0]:.6g}, largest |K_j| {np.abs(Kp).max():.6g} at "
              f"j = {int(np.argmax(np.abs(Kp))) + 1}, last {Kp[-1]:.6g}")
    print(f"level_gain = {d.level_gain:.6g} N/m (the gain on the absolute road level, "
          "dropped)")
    if args.out:
        print(f"wrote {args.out}")
    return 0


def run(args) -> int:
    import jaxsus as js

    if args.preview is not None:
        return _preview(args)
    if args.out:
        from .._validate import JaxsusError

        raise JaxsusError("--out writes a preview parameter file: use it with --preview SECONDS")
    d = js.lqr_design(js.Vehicle(), *args.weights)
    K, S, E = np.asarray(d.K), np.asarray(d.S), d.closed_loop_eigenvalues
    E = E[np.lexsort((E.imag, E.real))]
    if args.json:
        print(json.dumps({"K": K.tolist(), "S": S.tolist(),
                          "E": [[float(e.real), float(e.imag)] for e in E]}))
        return 0
    q1, q2, q3 = args.weights
    print(f"LQR on the rigid-road quarter car (default vehicle), q1={q1:g}, q2={q2:g}, q3={q3:g}")
    print("state x = [z_s - z_u (m), v_s (m/s), (z_u - z_u0) - (z_r - z_r0) (m), v_u (m/s)], "
          "u = F = -K x (N)")
    units = ["N/m", "N s/m", "N/m", "N s/m"]
    print("K = [" + ", ".join(f"{k:.6g} {u}" for k, u in zip(K, units)) + "]")
    print("S (Riccati solution) =")
    for row in S:
        print("  [" + ", ".join(f"{v:14.6g}" for v in row) + "]")
    print("closed-loop eigenvalues (1/s):")
    for e in E:
        f = abs(e) / (2 * np.pi)
        print(f"  {e.real:12.6g} {e.imag:+12.6g}j   (|.|/2pi = {f:.3g} Hz)")
    return 0


def register(sub) -> None:
    q = sub.add_parser("lqr", help="LQR gain, Riccati solution and closed-loop eigenvalues; "
                                   "with --preview the LQ-optimal preview law")
    q.add_argument("--weights", type=float, nargs=3, default=list(PAPER_WEIGHTS),
                   metavar=("Q1", "Q2", "Q3"),
                   help="q1 (s^4/m^2), q2, q3 (1/m^2); default the paper's "
                        "{:g} {:g} {:g}".format(*PAPER_WEIGHTS))
    q.add_argument("--preview", type=nonnegative_float("--preview"), metavar="SECONDS",
                   help="design the discrete-time preview law with this horizon, s (a whole "
                        "number of periods; 0: the discrete-time LQR of the same cost)")
    q.add_argument("--dt", type=positive_float("--dt"), default=DEFAULT_DT,
                   help=f"control period of the preview design, s (default {DEFAULT_DT:g})")
    q.add_argument("--terrain", choices=("rigid", "soft"), default="rigid",
                   help="preview design model: the rigid road (default) or the soft soil "
                        "linearised at rest (the tire in series with the soil)")
    add_soil(q)
    q.add_argument("--out", metavar="FILE", help="write the preview parameter file "
                   "(`jaxsus simulate --controller preview --preview-params FILE` reads it)")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=run)
