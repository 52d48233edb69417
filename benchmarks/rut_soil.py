"""Forward cost of the rut soil against the memoryless model: road-seconds per second.

    python benchmarks/rut_soil.py [--n-roads 8] [--duration 1] [--repeats 3]
        [--road-class C] [--speed 20] [--cell-size 0.005] [--metrics core|all]

Runs `jaxsus.simulate` on the same batch of ISO roads (passive quarter car) with the
memoryless soil (`Model(terrain=soil)`, exact contact, one RK4 step per period) and with
the rut soil (`Model(terrain=RutTerrain(...))`, n_sub sub-steps per period), each once to
compile and then `--repeats` times, and prints the best wall time of each, the simulated
road-seconds per wall second and their ratio (the rut soil's cost per road-second in
units of the memoryless model's). One CPU device (no sharding), float64. The default run
takes well under a minute.
"""

from __future__ import annotations

import argparse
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
    args = p.parse_args(argv)

    import jaxsus

    jaxsus.configure(host_devices=None)  # float64; one device: a per-core cost
    import jax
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
        def run(model=model, metrics=metrics):
            m = jaxsus.simulate(model, roads, metrics=metrics, devices=None, range_warning=False)
            jax.block_until_ready(m.metrics)
        t0 = time.perf_counter()
        run()
        first = time.perf_counter() - t0
        wall = _best(run, args.repeats)
        rates[name] = road_seconds / wall
        print(f"{name:>11}: first call {first:6.2f} s, best of {args.repeats} {wall:8.4f} s, "
              f"{rates[name]:9.1f} road-s/s")
    ratio = rates["memoryless"] / rates["rut soil"]
    print(f"cost per road-second, rut soil / memoryless: {ratio:.1f} x (target <= 10 x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
