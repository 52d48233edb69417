"""Cost of the rut soil against the memoryless model: road-seconds per second, forward
and gradient.

    python benchmarks/rut_soil.py [--n-roads 8] [--duration 1] [--repeats 3]
        [--road-class C] [--speed 20] [--cell-size 0.005] [--metrics core|all]
        [--out benchmarks/out]

Runs `jaxsus.simulate` on the same batch of ISO roads (passive quarter car) with the
memoryless soil (`Model(terrain=soil)`, exact contact, one RK4 step per period) and with
the rut soil (`Model(terrain=RutTerrain(...))`, n_sub sub-steps per period): the forward
run, and the gradient of the batch's mean RMS body acceleration with respect to the
suspension stiffness k_s (reverse mode, through every contact solve). Each is jitted
whole (the programs' cost, not `simulate`'s Python per call) and called once to compile
(that first call's time, compilation included, is printed), then `--repeats` times; it
prints the best wall time of each, the simulated road-seconds per wall second and the
ratios (the rut soil's cost per road-second in units of the memoryless model's). One CPU
device (no sharding), float64. Writes `rut_soil.json` and `rut_soil.md` (the table
docs/rut-soil.md shows) under `--out`. The default run takes about a minute.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time


def _best(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n-roads", type=int, default=8)
    p.add_argument("--duration", type=float, default=1.0, help="s")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--road-class", default="C")
    p.add_argument("--speed", type=float, default=20.0, help="m/s")
    p.add_argument("--cell-size", type=float, default=5e-3, help="m (largest rut cell)")
    p.add_argument("--metrics", choices=("core", "all"), default="core",
                   help="core: the six metrics of the model page (and the rut soil's own, "
                        "which need its sub-steps anyway); all: every metric")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "out"),
                   help="folder for rut_soil.json and rut_soil.md")
    args = p.parse_args(argv)

    import jaxsus

    jaxsus.configure(host_devices=None)  # float64; one device: a per-core cost
    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import numpy as np

    dt = 1e-3
    n_steps = jaxsus.n_steps_for(args.duration, dt)
    roads = np.asarray(jaxsus.generate_roads(0, jaxsus.iso_road(args.road_class, args.speed),
                                             args.n_roads, n_steps, dt, dtype=np.float64))
    terrain = jaxsus.RutTerrain(jaxsus.RutSoil(cell_size=args.cell_size), speed=args.speed,
                                dt=dt)
    cases = {
        "memoryless": (jaxsus.Model(terrain=jaxsus.get_soil(), dt=dt),
                       None if args.metrics == "all" else jaxsus.CORE_METRICS),
        "rut soil": (jaxsus.Model(terrain=terrain, dt=dt),
                     None if args.metrics == "all" else jaxsus.CORE_METRICS + jaxsus.RUT_METRICS),
    }
    road_seconds = args.n_roads * n_steps * dt
    print(f"{args.n_roads} roads x {n_steps * dt:g} s, class {args.road_class}, "
          f"{args.speed:g} m/s, passive quarter car, float64, 1 {jax.devices()[0].platform} "
          f"device; rut soil: {terrain.n_sub} sub-steps of cells {1e3 * terrain.cell_size:g} mm, "
          f"{terrain.rut.n_cells}-cell window")
    rates = {}
    for name, (model, metrics) in cases.items():
        # both jitted whole: the compiled programs' cost, not simulate's per-call Python
        # (milliseconds, as much as the memoryless batch itself takes)
        fwd = jax.jit(lambda r, model=model, metrics=metrics: jaxsus.simulate(
            model, r, metrics=metrics, devices=None, range_warning=False).metrics)

        def forward(fwd=fwd):
            jax.block_until_ready(fwd(roads))

        def loss(k_s, model=model, metrics=metrics):
            m = eqx.tree_at(lambda m: m.vehicle.k_s, model, k_s)
            return jnp.mean(jaxsus.simulate(m, roads, metrics=metrics, devices=None,
                                            range_warning=False).metrics.rms_body_acc)
        grad = jax.jit(jax.grad(loss))
        k_s = jnp.asarray(float(model.vehicle.k_s))

        def gradient(grad=grad, k_s=k_s):
            jax.block_until_ready(grad(k_s))
        for kind, fn in (("forward", forward), ("gradient", gradient)):
            t0 = time.perf_counter()
            fn()
            first = time.perf_counter() - t0
            wall = _best(fn, args.repeats)
            rates[name, kind] = {"first_call_s": first, "best_s": wall,
                                 "road_s_per_s": road_seconds / wall}
            print(f"{name:>11} {kind:>8}: first call {first:6.2f} s, best of {args.repeats} "
                  f"{wall:8.4f} s, {road_seconds / wall:9.1f} road-s/s")
    ratio = {kind: rates["memoryless", kind]["road_s_per_s"] / rates["rut soil", kind][
        "road_s_per_s"] for kind in ("forward", "gradient")}
    for kind, r in ratio.items():
        print(f"cost per road-second, rut soil / memoryless, {kind}: {r:.1f} x (target <= 10 x)")
    settings = {"n_roads": args.n_roads, "duration_s": n_steps * dt, "road_class": args.road_class,
                "speed_m_s": args.speed, "cell_size_m": float(terrain.cell_size),
                "n_sub": terrain.n_sub, "window_cells": terrain.rut.n_cells,
                "metrics": args.metrics, "repeats": args.repeats, "dtype": "float64",
                "device": f"1 {jax.devices()[0].platform} device", "cpus": os.cpu_count(),
                "machine": platform.machine(), "jax": jax.__version__}
    rows = [{"model": name, "kind": kind, **v} for (name, kind), v in rates.items()]
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "rut_soil.json"), "w") as fh:
        json.dump({"settings": settings, "rows": rows, "ratio": ratio}, fh, indent=1)
    lines = [f"Written by `python benchmarks/rut_soil.py` ({args.n_roads} ISO {args.road_class} "
             f"roads x {n_steps * dt:g} s at {args.speed:g} m/s, passive quarter car, float64, "
             f"{settings['device']} of a {os.cpu_count()}-core machine; rut soil: "
             f"{terrain.n_sub} sub-steps of {1e3 * terrain.cell_size:g} mm cells, "
             f"{terrain.rut.n_cells}-cell window; gradient: d mean(rms_body_acc) / d k_s). "
             "Best of "
             f"{args.repeats} calls after the first; the first call includes compilation.", "",
             "| run | memoryless road-s/s | rut soil road-s/s | rut / memoryless cost | "
             "first call, memoryless / rut soil [s] |", "|---|---|---|---|---|"]
    for kind in ("forward", "gradient"):
        a, b = rates["memoryless", kind], rates["rut soil", kind]
        lines.append(f"| {kind} | {a['road_s_per_s']:.0f} | {b['road_s_per_s']:.1f} | "
                     f"{ratio[kind]:.0f} x | {a['first_call_s']:.1f} / {b['first_call_s']:.1f} |")
    with open(os.path.join(args.out, "rut_soil.md"), "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print(f"wrote {os.path.join(args.out, 'rut_soil.json')} and rut_soil.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
