"""Same-run A/B of the levers on the small-batch tuning step.

    python benchmarks/tune_levers.py [--roads 64] [--duration 10] [--rounds 3]
                                     [--json benchmarks/out/tune_levers.json]

Each lever against the current way, on the same machine in the same run (this machine
is shared: only figures from one run compare), best of `--rounds`:

  * `fused`: passive and the controller in one batch (`optimise.fused_metrics`) against two
    scans: in one process, alternating call by call (`tune_step.py`'s variants);
  * `no_remat`: the gradient storing every period (no remat segments: nothing recomputed)
    against remat segments of 100 periods, two scans and fused: in one process,
    alternating call by call;
  * `xla_fusion`: XLA's CPU multi-output fusion and loop hoisting (fewer kernels per
    period) against XLA's defaults: fresh processes, alternating;
  * `devices`: the batch on 1 XLA CPU device against both cores (2 devices, the sharded
    path `jaxsus tune` takes): fresh processes, alternating;
  * `candidates`: K candidate vectors in one compiled batch (`optimise.batched_terms`,
    forward) against K calls of one: in one process, alternating.

Prints each pair and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, ".."))
XLA_FUSION = ("--xla_backend_extra_options=xla_cpu_use_multi_output_fusion,"
              "xla_cpu_small_while_loop_byte_threshold=100000000000")


def _step_process(roads, duration, repeats, variants="two-scan", devices=None, xla=None):
    """One fresh `tune_step.py` process: its JSON."""
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "r.json")
        env = dict(os.environ)
        if xla:
            env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} {xla}".strip()
        cmd = [sys.executable, os.path.join(HERE, "tune_step.py"), "--sizes", str(roads),
               "--duration", str(duration), "--repeats", str(repeats), "--variants",
               variants, "--json", out]
        if devices is not None:
            cmd += ["--devices", str(devices)]
        subprocess.run(cmd, env=env, check=True, capture_output=True, text=True)
        with open(out) as fh:
            return json.load(fh)


def _pair(name, runs_a, runs_b, label_a, label_b, log):
    """The best of each side over the rounds, both figures and their ratio."""
    out = {}
    for k in ("grad_s", "forward_s"):
        a = min(r[k] for r in runs_a)
        b = min(r[k] for r in runs_b)
        out[k] = {label_a: a, label_b: b, f"{label_b}/{label_a}": b / a,
                  "rounds": {label_a: [r[k] for r in runs_a], label_b: [r[k] for r in runs_b]}}
        log(f"{name} {k[:-2]}: {label_a} {a:.3f} s, {label_b} {b:.3f} s ({b / a:.2f} x)")
    return out


def candidates_ab(roads, duration, K, rounds, log):
    """K candidates in one `batched_terms` call against K calls of one, alternating."""
    import time

    import jax
    import jax.numpy as jnp

    import jaxsus as js
    from jaxsus.tuning import Objective, VICSpace, optimise, train_roads

    model = js.Model(terrain=js.load_soil(js.DEFAULT_SOIL), controller=js.VIC())
    space = VICSpace.for_vic(model.controller, float(model.vehicle.m_s))
    f = optimise.batched_terms(space, Objective(), model)
    n = js.n_steps_for(duration, model.dt)
    rs = (train_roads(0, 0, js.iso_road(js.DEFAULT_ROAD_CLASS, js.DEFAULT_SPEED), roads, n,
                      model.dt),)
    u0 = jnp.asarray(space.from_controller(model.controller))
    U = u0 + 0.1 * jax.random.normal(jax.random.PRNGKey(1), (K, u0.shape[0]), u0.dtype)
    one = lambda: [jax.block_until_ready(f(U[i:i + 1], rs)) for i in range(K)]  # noqa: E731
    batch = lambda: jax.block_until_ready(f(U, rs))  # noqa: E731
    one(), batch()
    best = {"separate": float("inf"), "one_batch": float("inf")}
    for _ in range(rounds):
        for k, fn in (("separate", one), ("one_batch", batch)):
            t = time.perf_counter()
            fn()
            best[k] = min(best[k], time.perf_counter() - t)
    log(f"candidates K={K} x {roads} roads, forward: {K} calls {best['separate']:.3f} s, "
        f"one batch {best['one_batch']:.3f} s ({best['one_batch'] / best['separate']:.2f} x)")
    return {"K": K, **best, "one_batch/separate": best["one_batch"] / best["separate"]}


def main(argv=None):
    """The command line (the module docstring)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--roads", type=int, default=64)
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--repeats", type=int, default=3, help="calls per process (best of)")
    p.add_argument("--candidates", type=int, default=4)
    p.add_argument("--levers", default="fused,no_remat,xla_fusion,devices,candidates")
    p.add_argument("--merge", action="store_true",
                   help="add to the levers already in --json (each lever's figures are from "
                        "one run; the levers need not be)")
    p.add_argument("--json", default=os.path.join(HERE, "out", "tune_levers.json"))
    args = p.parse_args(argv)
    log = lambda m: print(m, flush=True)  # noqa: E731
    levers = args.levers.split(",")
    R = {"roads": args.roads, "duration_s": args.duration, "rounds": args.rounds}
    if args.merge and os.path.exists(args.json):
        with open(args.json) as fh:
            R = {**json.load(fh), **R}
    a = dict(roads=args.roads, duration=args.duration, repeats=args.repeats)
    if "fused" in levers:
        runs = [_step_process(variants="two-scan,fused", **a) for _ in range(args.rounds)]
        pick = lambda v: [{k: r["variants"][v][k][0] for k in ("grad_s", "forward_s")}  # noqa
                          for r in runs]
        R["fused"] = _pair("fused", pick("two-scan"), pick("fused"), "two_scans", "fused",
                           log)
    if "no_remat" in levers:
        runs = [_step_process(variants="two-scan,no-remat,fused-no-remat", **a)
                for _ in range(args.rounds)]
        pick = lambda v: [{k: r["variants"][v][k][0] for k in ("grad_s", "forward_s")}  # noqa
                          for r in runs]
        R["no_remat"] = _pair("no_remat", pick("two-scan"), pick("no-remat"), "remat_100",
                              "no_remat", log)
        R["fused_no_remat"] = _pair("fused_no_remat", pick("two-scan"),
                                    pick("fused-no-remat"), "two_scans_remat_100",
                                    "fused_no_remat", log)
    if "xla_fusion" in levers or "devices" in levers:
        sides = {}
        if "xla_fusion" in levers:
            sides["xla_fusion"] = {"xla": XLA_FUSION}
        if "devices" in levers:
            sides["one_device"] = {"devices": 1}
        base, other = [], {k: [] for k in sides}
        for _ in range(args.rounds):  # alternating fresh processes
            base.append(_step_process(**a)["variants"]["two-scan"])
            for k, kw in sides.items():
                other[k].append(_step_process(**a, **kw)["variants"]["two-scan"])
        flat = lambda rs: [{k: r[k][0] for k in ("grad_s", "forward_s")} for r in rs]  # noqa
        for k in sides:
            R[k] = _pair(k, flat(base), flat(other[k]), "default", k, log)
    if "candidates" in levers:
        import jaxsus

        jaxsus.configure()
        R["candidate_rounds"] = args.rounds
        R["candidates"] = candidates_ab(args.roads, args.duration, args.candidates,
                                        args.rounds, log)
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    with open(args.json, "w") as fh:
        json.dump(R, fh, indent=1)
    with open(os.path.splitext(args.json)[0] + ".md", "w") as fh:
        fh.write(markdown(R) + "\n")


LEVERS = {"fused": "passive and controller in one batch (A) vs two scans (B, the former loss)",
          "no_remat": "no remat, every period stored (A) vs remat segments of 100 (B)",
          "fused_no_remat": "both: one batch, no remat (A, jaxsus tune's now at <= 64 roads x "
                            "10 s) vs two scans with remat (B)",
          "xla_fusion": "XLA multi-output fusion + loop hoisting (A) vs XLA defaults (B)",
          "one_device": "1 XLA CPU device (A) vs both cores, 2 devices (B = jaxsus tune's)"}


def markdown(R):
    """The levers' A/B as a Markdown table (docs/performance.md includes it)."""
    L = [f"Levers on the tuning step, {R['roads']} roads x {R['duration_s']:g} s, each a "
         "same-run A/B, best of its rounds (s; ratio = A / B; `python "
         "benchmarks/tune_levers.py` regenerates it)", "",
         "| lever | rounds | gradient step A | B | A / B | forward A | B | A / B |",
         "|---|---|---|---|---|---|---|---|"]
    for k, name in LEVERS.items():
        if k not in R:
            continue
        # each side stored under its label: the current way first, the lever second
        (b_g, a_g), (b_f, a_f) = [[v for kk, v in R[k][part].items()
                                   if kk != "rounds" and "/" not in kk]
                                  for part in ("grad_s", "forward_s")]
        rounds = len(next(iter(R[k]["grad_s"]["rounds"].values())))
        L.append(f"| {name} | {rounds} | {a_g:.3f} | {b_g:.3f} | {a_g / b_g:.2f} "
                 f"| {a_f:.3f} | {b_f:.3f} | {a_f / b_f:.2f} |")
    if "candidates" in R:
        c = R["candidates"]
        L += ["", f"Several candidates in one compiled batch (forward-only loss, "
              f"`optimise.batched_terms`): {c['K']} candidates x {R['roads']} roads in one call "
              f"{c['one_batch']:.3f} s, as {c['K']} calls {c['separate']:.3f} s "
              f"({c['one_batch/separate']:.2f} x), best of {R.get('candidate_rounds', 3)}."]
    return "\n".join(L)


if __name__ == "__main__":
    main()
