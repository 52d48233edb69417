"""Benchmark of jaxsus against its peers.

    python benchmarks/bench.py [--quick] [--json] [--out DIR] [--devices 1,2]

Measures, in one run and on one machine (every configuration in a fresh
subprocess, so compile times and peak memory are clean and the CPU device
count can be chosen before JAX starts):

  * forward throughput (road-steps/s) of `jaxsus.simulate`, float64 and
    float32, on 1 and 2 devices, beside `peers.numba_batch` (prange over roads,
    all threads and 1 thread) on the very same roads; `peers.numpy_loop` and
    `peers.solve_ivp_road` on one short road (extrapolated);
  * beside them the two strongest peers, interleaved with the same
    jaxsus calls: `peers_soa.soa_batch` (structure-of-arrays numba, blocks of
    roads per prange iteration, fastmath) and `peer_simd.simd_batch` (C with
    OpenMP and `omp simd`, built here with the system compiler; skipped
    without one), both with 2 warm-started Newton steps per contact solve;
  * agreement of the six metrics: jaxsus vs numba, float32 vs float64, the
    strongest peers vs numba, sharded vs unsharded (in one process and across
    processes);
  * first-call compile time (first call minus steady-state call) of the
    forward and of the gradient, and the number of XLA compilations per call
    (a steady-state call that compiles is a recompilation bug);
  * reverse-mode gradient (`jax.value_and_grad` of the mean rms_body_acc
    w.r.t. eight VIC parameters) with and without `remat_segment=K`: time
    against the forward time in the same process, and peak RSS;
  * scaling: throughput against batch size, one line per device count (and
    numba for reference), plotted to `scaling.png`.
  * the tuning step as `jaxsus tune` runs it (`tune_step.py`): the gradient
    step and the forward-only loss at 1-4096 roads x 10 s (16 and 64 x 2 s in quick mode),
    the two-scan and the fused loss alternating, with the fixed cost per period (fit
    time = a + b * roads).

Writes `bench.json` (every number), `bench.txt` (the printed report),
`bench.md` (the same report in Markdown) and `scaling.png` to the output
directory (default `benchmarks/out/`); prints the report to stdout (`--json`:
the JSON instead) and one progress line per measurement to stderr. Nothing is
asserted: the targets (`config.py`) are reported as met or not met (the gradient
target: gradient throughput at least 0.5 x the SoA numba peer's forward throughput in
the same run, so that a faster forward cannot fail it).

On CPU the devices are XLA host devices
(`XLA_FLAGS=--xla_force_host_platform_device_count=n`, set in each child). On
a GPU machine the child uses the first n of `jax.local_devices()` instead.

The parts: `config.py` (sizes, targets), `suite.py` (the sequence of
measurements), `workers.py` (each measurement, in its own process),
`harness.py` (timing, subprocesses, machine facts), `report.py` (summary,
report, plot), `peers.py`, `peers_soa.py`, `peer_simd.py` + `peer_simd.c`
(the implementations jaxsus is measured against).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from harness import HERE, write_json
from report import plot_scaling, render_markdown, render_text, sections, summarize


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small batch, short roads (< 2 min)")
    ap.add_argument("--json", action="store_true", help="print the JSON instead of the table")
    ap.add_argument("--out", default=os.path.join(HERE, "out"), help="output directory")
    ap.add_argument("--devices", default="1,2",
                    help="device counts to measure, comma-separated (default 1,2)")
    ap.add_argument("--from-json", metavar="BENCH_JSON",
                    help="measure nothing: re-render the report from a saved bench.json")
    args = ap.parse_args(argv)
    counts = sorted({int(x) for x in args.devices.split(",") if x.strip()})
    if not counts or counts[0] < 1:
        ap.error("--devices needs positive integers")

    if args.from_json:
        with open(args.from_json) as fh:
            R = json.load(fh)
        counts = sorted(int(n) for n in R["forward"])
        R["summary"] = summarize(R, counts)
        os.makedirs(args.out, exist_ok=True)
        R["plot"] = plot_scaling(R, os.path.join(args.out, "scaling.png"))
    else:
        from suite import run_benchmark  # here: it loads jaxsus and JAX, --from-json needs neither

        R = run_benchmark(args.quick, counts, args.out)
    R["out_files"] = [os.path.join(args.out, f) for f in ("bench.json", "bench.txt", "bench.md")]
    R["out_files"].append(R["plot"])
    write_json(R, args.out)
    secs = sections(R)
    text = render_text(secs)
    with open(os.path.join(args.out, "bench.txt"), "w") as fh:
        fh.write(text + "\n")
    with open(os.path.join(args.out, "bench.md"), "w") as fh:
        fh.write(render_markdown(secs) + "\n")
    print(json.dumps(R, indent=1, default=float) if args.json else text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
