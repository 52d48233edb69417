"""Scale of `jaxsus montecarlo`: peak memory and throughput, passive on soft soil.

    python benchmarks/montecarlo_scale.py [--n-roads 65536] [--duration 60] [--batch-size N]
        [--segment N] [--target-roads 65536] [--target-duration 60]
        [--small-roads 4096] [--small-duration 10] [--json PATH] [--md PATH]

Runs `jaxsus.montecarlo.montecarlo` (one class, one speed, soft soil, passive), first at
a small size (`--small-roads` x `--small-duration`), then at the full one, and prints: wall
time with and without the first (compiling) batch, road-steps/s, this process's peak RSS
after each (memory must stay flat: roads are drawn segment by segment, never stored), the
time a 65 536 roads x 60 s run would take at the measured rate, and last `jaxsus.simulate`
on one batch of stored roads (`--batch-size` roads x `--small-duration`, the same devices,
metrics and model): Monte Carlo's throughput against simulate's at the same batch.
`--json` / `--md` write the figures (benchmarks/out/montecarlo_scale.{json,md}).
"""

from __future__ import annotations

import argparse
import json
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
    p.add_argument("--small-roads", type=int, default=4096)
    p.add_argument("--small-duration", type=float, default=10.0, help="s")
    p.add_argument("--json", default=None, help="write the figures as JSON here")
    p.add_argument("--md", default=None, help="write the figures as a markdown table here")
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
    # A warm-up of one batch compiles the model; the timed runs then measure throughput.
    t0 = time.perf_counter()
    montecarlo([args.road_class], [args.speed], ["soft"], ["passive"],
               n_roads=min(bs, args.n_roads), **kw)
    t_first = time.perf_counter() - t0
    montecarlo([args.road_class], [args.speed], ["soft"], ["passive"],  # the small run's
               n_roads=min(bs, args.small_roads), **{**kw, "duration": args.small_duration})
    rss_warm = _rss_mib()

    def timed_mc(n_roads, duration):
        t0 = time.perf_counter()
        res = montecarlo([args.road_class], [args.speed], ["soft"], ["passive"],
                         n_roads=n_roads, **{**kw, "duration": duration})
        wall = time.perf_counter() - t0
        n_steps = res.config["n_steps"]
        return res, {"n_roads": n_roads, "duration_s": duration, "n_steps": n_steps,
                     "wall_s": wall, "road_steps_per_s": n_roads * n_steps / wall,
                     "peak_rss_mib_after": _rss_mib()}

    _, small = timed_mc(args.small_roads, args.small_duration)
    res, big = timed_mc(args.n_roads, args.duration)
    rate = big["road_steps_per_s"]
    target = args.target_roads * round(args.target_duration / res.config["dt_s"])
    row = res.rows[0]

    # simulate on one batch of stored roads: the same model (passive, the soft soil), the
    # same devices ("auto") and metrics (all)
    model = jaxsus.Model(terrain=jaxsus.get_soil(res.config["soil"]),
                         controller=jaxsus.Passive(), dt=res.config["dt_s"])
    n_sim = round(args.small_duration / res.config["dt_s"])
    roads = jaxsus.generate_roads(0, jaxsus.iso_road(args.road_class, args.speed), bs, n_sim,
                                  res.config["dt_s"])
    roads = jax.block_until_ready(jaxsus.shard_roads(roads))
    jax.block_until_ready(jaxsus.simulate(model, roads).metrics)  # compile
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(jaxsus.simulate(model, roads).metrics)
        best = min(best, time.perf_counter() - t0)
    # Monte Carlo draws its roads; simulate above did not: generating the same batch of
    # roads, timed alone, is the rest of what Monte Carlo does per road-step
    road = jaxsus.iso_road(args.road_class, args.speed)
    gen_best = float("inf")
    for i in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(jaxsus.generate_roads(1 + i, road, bs, n_sim, res.config["dt_s"]))
        gen_best = min(gen_best, time.perf_counter() - t0)
    sim = {"n_roads": bs, "duration_s": args.small_duration, "n_steps": n_sim, "best_s": best,
           "road_steps_per_s": bs * n_sim / best, "generate_roads_best_s": gen_best}
    ratio = rate / sim["road_steps_per_s"]
    ratio_gen = rate * (best + gen_best) / (bs * n_sim)

    devs = jax.local_devices()
    out = {"device": f"{len(devs)} x {devs[0].platform.upper()} ({devs[0].device_kind})",
           "cpu_count": os.cpu_count(), "soil": res.config["soil"],
           "road": f"ISO {args.road_class} at {args.speed:g} m/s", "dt_s": res.config["dt_s"],
           "batch_size": bs, "segment": seg, "first_batch_s": t_first,
           "peak_rss_mib_after_imports": rss0, "peak_rss_mib_after_warm_up": rss_warm,
           "small": small, "full": big, "simulate_same_batch": sim,
           "montecarlo_over_simulate": ratio,
           "montecarlo_over_simulate_plus_generate_roads": ratio_gen,
           "extrapolated_target_s": target / rate,
           "mean_rms_body_acc": row["mean"]["rms_body_acc"]}
    print(f"device: {out['device']}, {os.cpu_count()} CPU cores visible")
    print(f"run: passive, soft soil ({res.config['soil']}), {out['road']}, batch {bs}, "
          f"segment {seg}, periods of {res.config['dt_s']:g} s")
    print(f"first batch (compile + run): {t_first:.1f} s")
    for name, r in (("small", small), ("full", big)):
        print(f"{name} run, {r['n_roads']} roads x {r['duration_s']:g} s: {r['wall_s']:.1f} s "
              f"wall, {r['road_steps_per_s'] / 1e6:.3f} M road-steps/s, peak RSS after "
              f"{r['peak_rss_mib_after']:.0f} MiB")
    print(f"peak RSS after imports {rss0:.0f} MiB, after warm-up {rss_warm:.0f} MiB")
    print(f"simulate, {bs} stored roads x {args.small_duration:g} s: best {best:.2f} s, "
          f"{sim['road_steps_per_s'] / 1e6:.3f} M road-steps/s; montecarlo / simulate "
          f"{ratio:.2f}")
    print(f"generate_roads, the same batch: best {gen_best:.2f} s; montecarlo / (simulate + "
          f"generate_roads) {ratio_gen:.2f}")
    print(f"mean rms_body_acc {row['mean']['rms_body_acc']:.4f} m/s^2 over "
          f"{row['n_roads']} roads")
    print(f"extrapolated {args.target_roads} roads x {args.target_duration:g} s: "
          f"{target / rate:.0f} s ({target / rate / 3600:.2f} h) at the measured rate")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
    if args.md:
        M = 1e6
        rows = [
            ("Monte Carlo, small", f"{small['n_roads']} x {small['duration_s']:g} s",
             f"{small['wall_s']:.1f}", f"{small['road_steps_per_s'] / M:.2f}",
             f"{small['peak_rss_mib_after']:.0f}"),
            ("Monte Carlo, full", f"{big['n_roads']} x {big['duration_s']:g} s",
             f"{big['wall_s']:.1f}", f"{big['road_steps_per_s'] / M:.2f}",
             f"{big['peak_rss_mib_after']:.0f}"),
            ("simulate, one batch of stored roads", f"{bs} x {args.small_duration:g} s",
             f"{best:.2f} (best of 3)", f"{sim['road_steps_per_s'] / M:.2f}", ""),
            ("generate_roads, the same batch (no simulation)",
             f"{bs} x {args.small_duration:g} s", f"{gen_best:.2f} (best of 3)",
             f"{bs * n_sim / gen_best / M:.2f}", "")]
        lines = [f"Monte Carlo at scale (`python benchmarks/montecarlo_scale.py --json "
                 f"benchmarks/out/montecarlo_scale.json --md benchmarks/out/montecarlo_scale.md`;"
                 f" {out['device']}, passive on {res.config['soil']}, {out['road']}, batch "
                 f"{bs}, segment {seg}, float64)", "",
                 "| run | roads x duration | wall s | M road-steps/s | peak RSS after, MiB |",
                 "|---|---|---|---|---|"]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        lines += ["", f"- Monte Carlo (full) / simulate at the same batch: {ratio:.2f} x "
                  "(target: within 10 %, i.e. >= 0.90 x)",
                  f"- Monte Carlo (full) / (simulate + generate_roads) at the same batch: "
                  f"{ratio_gen:.2f} x (Monte Carlo draws its roads, simulate's were stored)",
                  f"- peak RSS growth from the small run to the full one: "
                  f"{big['peak_rss_mib_after'] - small['peak_rss_mib_after']:.0f} MiB for "
                  f"{big['n_roads'] * big['n_steps'] / (small['n_roads'] * small['n_steps']):.0f}"
                  " x the road-steps (the stored-roads simulate runs after both)"]
        with open(args.md, "w") as fh:
            fh.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
