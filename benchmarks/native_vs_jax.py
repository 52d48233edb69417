"""The native contact kernel against the pure-JAX solver: forward and gradient speed on soft soil.

`jaxsus.simulate` on sandy_loam_15 (default Vehicle; Passive and VIC; 256 roads x 2 s
at dt = 1e-3; float64 and float32; the six core metrics) and one gradient (float64,
VIC, d mean RMS body acceleration / d gains), each timed in its own process with the
kernel (`JAXSUS_NATIVE=1`, its library built) and without it (`JAXSUS_NATIVE=0`), the
paths alternating, `--rounds` times. Each process compiles, then times `--repeats` calls
and keeps its best; the figures are the range of those bests over the rounds.

    python benchmarks/native_vs_jax.py [--rounds 3] [--repeats 5] [--variants baseline]
                                       [--json out.json]

Prints milliseconds per call (min-max over the processes) and each path's time over
the native kernel's. Build the kernel first: `python -m jaxsus.contacts.native build`.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
N_ROADS, DURATION, DT, SOIL = 256, 2.0, 1e-3, "sandy_loam_15"


def _worker(repeats: int) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    import jaxsus
    from jaxsus.contacts import native

    soil = jaxsus.get_soil(SOIL)
    n = int(round(DURATION / DT))
    roads64 = jaxsus.generate_roads(0, jaxsus.iso_road(), N_ROADS, n, DT)
    cases = {}
    for ctrl in ("Passive", "VIC"):
        model = jaxsus.Model(terrain=soil, controller=getattr(jaxsus, ctrl)(), dt=DT)
        for dtype in ("float64", "float32"):
            roads = jax.block_until_ready(roads64.astype(dtype))
            cases[f"forward {ctrl} {dtype}"] = (
                lambda m=model, r=roads: jaxsus.simulate(m, r, metrics=jaxsus.CORE_METRICS,
                                                         devices=None).metrics)
    vic = jaxsus.Model(terrain=soil, controller=jaxsus.VIC(), dt=DT)

    @jax.jit
    def grad(gains):
        def loss(g):
            m = jaxsus.Model(terrain=vic.terrain, controller=jaxsus.VIC(
                C_base=g[0], K_base=g[1], alpha=g[2]), dt=DT)
            return jnp.mean(jaxsus.simulate(m, roads64, metrics=jaxsus.CORE_METRICS,
                                            devices=None, throw=False).metrics.rms_body_acc)
        return jax.grad(loss)(gains)

    gains = jnp.array([2500.0, 3000.0, 1e5])
    cases["gradient VIC float64"] = lambda: grad(gains)
    st = native.status()
    out = {"native": st["available"], "reason": st["reason"], "variant": st["variant"]}
    for name, f in cases.items():
        jax.block_until_ready(f())  # compile
        best = float("inf")
        for _ in range(repeats):
            t = time.perf_counter()
            jax.block_until_ready(f())
            best = min(best, time.perf_counter() - t)
        out[name] = best
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--json", help="also write the raw figures here")
    p.add_argument("--variants", default="",
                   help="also time these kernel variants, comma-separated (e.g. baseline)")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        print(json.dumps(_worker(args.repeats)))
        return 0
    # Mode: the JAXSUS_NATIVE value. "1" the best variant this CPU runs, "0" pure JAX.
    modes = ["1", *[v for v in args.variants.split(",") if v], "0"]
    label = {"1": "native", "0": "pure JAX"}
    runs = {m: [] for m in modes}
    for r in range(args.rounds):
        # Alternate the order so that a slow phase of a shared machine hits every mode.
        for mode in (modes if r % 2 == 0 else modes[::-1]):
            res = subprocess.run([sys.executable, __file__, "--worker", "--repeats",
                                  str(args.repeats)], env={**os.environ, "JAXSUS_NATIVE": mode},
                                 capture_output=True, text=True, check=True)
            got = json.loads(res.stdout.strip().splitlines()[-1])
            if mode != "0" and not got["native"]:
                print(f"the kernel ({mode}) is not available: {got['reason']}", file=sys.stderr)
                return 1
            label.setdefault(mode, f"kernel {mode}")
            label["1"] = f"native ({got['variant']})" if mode == "1" else label["1"]
            runs[mode].append(got)
            print(f"round {r + 1} {label[mode]} done", file=sys.stderr, flush=True)
    steps = N_ROADS * int(round(DURATION / DT))
    print(f"{SOIL}, {N_ROADS} roads x {DURATION:g} s at dt={DT:g} ({steps:,} road-steps per "
          f"call), {args.rounds} processes per path, best of {args.repeats} calls each; "
          f"ms per call (min-max over processes), and each path's time / native's")
    for name in [k for k in runs["1"][0] if k not in ("native", "reason", "variant")]:
        cells = []
        for mode in modes:
            t = [1e3 * x[name] for x in runs[mode]]
            cell = f"{label[mode]} {min(t):.0f}-{max(t):.0f}"
            if mode != "1":
                ratio = [x[name] / y[name] for x, y in zip(runs[mode], runs["1"])]
                cell += f" ({min(ratio):.2f}-{max(ratio):.2f} x)"
            cells.append(cell)
        print(f"{name:<22} " + " | ".join(cells))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({label[m]: v for m, v in runs.items()}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
