"""`jaxsus lqr`: the LQR design on the rigid-road quarter car."""

from __future__ import annotations

import json

import numpy as np

from ..controllers import PAPER_WEIGHTS


def run(args) -> int:
    import jaxsus as js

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
    q = sub.add_parser("lqr", help="LQR gain, Riccati solution and closed-loop eigenvalues")
    q.add_argument("--weights", type=float, nargs=3, default=list(PAPER_WEIGHTS),
                   metavar=("Q1", "Q2", "Q3"),
                   help="q1 (s^4/m^2), q2, q3 (1/m^2); default the paper's "
                        "{:g} {:g} {:g}".format(*PAPER_WEIGHTS))
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=run)
