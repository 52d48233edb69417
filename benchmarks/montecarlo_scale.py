"""Scale of `jaxsus montecarlo`: peak memory and throughput, passive on soft soil.

    python benchmarks/montecarlo_scale.py [--n-roads 65536] [--duration 60] [--batch-size N]
        [--segment N] [--target-roads 65536] [--target-duration 60]

Runs `jaxsus.montecarlo.montecarlo` (one class, one speed, soft soil, passive) and
prints: wall time with and without the first (compiling) batch, road-steps/s, peak
RSS of this process, and the time a 65 536 roads x 60 s run would take at the
measured rate (the rate is per road-step, so the extrapolation is linear in roads x
duration; memory does not grow with either: roads are drawn segment by segment).
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time


def _rss_mib() -> float:
    # ru_maxrss is KiB on Linux: the process's peak resident set so far.
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n-roads", type=int, default=65536)
    p.add_argument("--duration", type=float, default=60.0, help="s")
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--segment", type=int, default=None)
    p.add_argument("--target-roads", type=int, default=65536)
    p.add_argument("--target-duration", type=float, default=60.0, help="s")
    p.add_argument("--road-class", default="C")
    p.add_argument("--speed", type=float, default=20.0)
    args = p.parse_args(argv)

    import jaxsus

    jaxsus.configure()  # as the CLI: float64, one XLA device per core
    import jax

    from jaxsus.montecarlo import DEFAULT_SEGMENT, montecarlo

    bs = args.batch_size or jaxsus.DEFAULT_BATCH_SIZE
    seg = args.segment or DEFAULT_SEGMENT
    kw = dict(duration=args.duration, seed=0, batch_size=bs, segment=seg, progress=False)
    rss0 = _rss_mib()
    # A warm-up of one batch compiles the model; the timed run then measures throughput.
    t0 = time.perf_counter()
    montecarlo([args.road_class], [args.speed], ["soft"], ["passive"],
               n_roads=min(bs, args.n_roads), **kw)
    t_first = time.perf_counter() - t0
    rss_warm = _rss_mib()
    t0 = time.perf_counter()
    res = montecarlo([args.road_class], [args.speed], ["soft"], ["passive"],
                     n_roads=args.n_roads, **kw)
    wall = time.perf_counter() - t0
    n_steps = res.config["n_steps"]
    rate = args.n_roads * n_steps / wall
    target = args.target_roads * round(args.target_duration / res.config["dt_s"])
    row = res.rows[0]
    devs = jax.local_devices()
    print(f"device: {len(devs)} x {devs[0].platform.upper()} ({devs[0].device_kind}), "
          f"{os.cpu_count()} CPU cores visible")
    print(f"run: passive, soft soil ({res.config['soil']}), ISO {args.road_class} at "
          f"{args.speed:g} m/s, {args.n_roads} roads x {args.duration:g} s "
          f"({n_steps} periods of {res.config['dt_s']:g} s), batch {bs}, segment {seg}")
    print(f"first batch (compile + run): {t_first:.1f} s")
    print(f"timed run: {wall:.1f} s wall, {rate / 1e6:.3f} M road-steps/s, "
          f"{args.n_roads / wall:.1f} roads/s")
    print(f"peak RSS: {_rss_mib():.0f} MiB (after imports {rss0:.0f} MiB, after warm-up "
          f"{rss_warm:.0f} MiB)")
    print(f"mean rms_body_acc {row['mean']['rms_body_acc']:.4f} m/s^2 over "
          f"{row['n_roads']} roads")
    print(f"extrapolated {args.target_roads} roads x {args.target_duration:g} s: "
          f"{target / rate:.0f} s ({target / rate / 3600:.2f} h) at the measured rate")
    return 0


if __name__ == "__main__":
    sys.exit(main())
