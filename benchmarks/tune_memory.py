"""Peak memory and time of one tuning gradient at 1024 roads x 20 s.

The gradient is exactly `jaxsus tune`'s: the loss of the full VIC vector
relative to passive on soft soil, float64, through `simulate` with remat
segments of `jaxsus.tuning.optimise.REMAT_SEGMENT` periods, sharded over the
CPU cores. Peak memory is the process's maximum resident set size.

    python benchmarks/tune_memory.py [--n-roads 1024] [--duration 20] [--segment N]

Prints one line per figure and writes benchmarks/out/tune_memory.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import jaxsus  # noqa: E402

jaxsus.configure()  # as the CLI: float64, one XLA device per core (before any computation)

import jax  # noqa: E402

import jaxsus as js  # noqa: E402
from jaxsus.tuning import Objective, VICSpace, train_roads  # noqa: E402
from jaxsus.tuning import optimise  # noqa: E402
from harness import maxrss_mb  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--n-roads", type=int, default=1024)
    p.add_argument("--duration", type=float, default=20.0, help="s")
    p.add_argument("--segment", type=int, default=optimise.REMAT_SEGMENT,
                   help="remat segment, periods")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "out"))
    args = p.parse_args(argv)
    optimise.REMAT_SEGMENT = args.segment  # what _loss_fn reads
    model = js.Model(terrain=js.load_soil(js.DEFAULT_SOIL), controller=js.VIC())
    space = VICSpace.for_vic(model.controller, float(model.vehicle.m_s))
    n = js.n_steps_for(args.duration, model.dt)
    road = js.iso_road(js.DEFAULT_ROAD_CLASS, js.DEFAULT_SPEED)
    roads = (train_roads(0, 0, road, args.n_roads, n, model.dt),)
    jax.block_until_ready(roads)
    rss_roads = maxrss_mb()
    loss = optimise._loss_fn(space, Objective(), model)
    grad = jax.jit(jax.value_and_grad(lambda u, r: loss(u, r)[0]))
    u = jax.numpy.asarray(space.from_vic(model.controller))
    t = time.perf_counter()
    value, g = jax.block_until_ready(grad(u, roads))
    first = time.perf_counter() - t
    t = time.perf_counter()
    value, g = jax.block_until_ready(grad(u, roads))
    again = time.perf_counter() - t
    out = {"n_roads": args.n_roads, "duration_s": args.duration, "remat_segment": args.segment,
           "devices": len(jax.devices()), "road_steps": args.n_roads * n,
           "roads_mb": args.n_roads * n * 8 / 2**20, "rss_after_roads_mb": rss_roads,
           "rss_peak_mb": maxrss_mb(), "first_call_s": first, "second_call_s": again,
           "loss": float(value), "grad_finite": bool(jax.numpy.isfinite(g).all())}
    for k, v in out.items():
        print(f"{k}: {v:.1f}" if isinstance(v, float) else f"{k}: {v}")
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "tune_memory.json"), "w") as fh:
        json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
