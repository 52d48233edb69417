"""The tuning step as `jaxsus tune` runs it, at small and large batches.

    python benchmarks/tune_step.py [--sizes 1,16,64,256,1024,4096] [--duration 10]
                                   [--repeats 3] [--variants two-scan,fused] [--json PATH]

Times, in this process and with the CLI's settings (`jaxsus.configure()`: float64, one XLA
CPU device per core, unless `--devices` says otherwise):

  * the gradient step: `jaxsus.tuning.optimise._update` (value and gradient of the default
    loss, the controller run and the passive run on the same roads, then the optax
    update and the multiplier update), exactly the call `tune` makes every step;
  * the forward-only loss: `_loss` jitted, no gradient;

at each batch of `--sizes` roads x `--duration` s. Each variant of the loss
(`--variants`: `two-scan` the controller run and a stop_gradient passive run as two
scans, remat segments of 100 periods, the earlier default; `auto` what `jaxsus tune` runs
now: at most 64 roads x 10 s passive in the controller's batch (`optimise.fused_metrics`) and
no remat; `VARIANTS` lists the others) is timed in the same process,
alternating call by call, best of `--repeats` (a same-run A/B: this machine is shared,
so only figures from the same run compare).

The per-period fixed cost: a least-squares fit time = a + b * roads over the sizes
(a / n_periods is the fixed cost of one period, b the cost of one road), and the time
at 1 road / n_periods. Prints one line per figure, writes JSON (`--json`).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))


# The loss variants: `_loss`'s keywords. "two-scan": the controller run (remat segments of
# 100 periods) and a passive run, the earlier default; "no-remat": the same without remat
# (every period's values stored); "fused": passive in the controller's batch; "auto":
# `_loss`'s defaults, what `jaxsus tune` runs.
VARIANTS = {"two-scan": {"fused": False, "remat": 100},
            "no-remat": {"fused": False, "remat": None},
            "fused": {"fused": True, "remat": 100},
            "fused-no-remat": {"fused": True, "remat": None},
            "auto": {}}


def fit_fixed_cost(sizes, times, n_periods):
    """`{"a_s", "b_s_per_road", "fixed_us_per_period", "one_road_us_per_period"}`: the
    least-squares line time = a + b * roads through `(sizes, times)`, a per period, and
    the time at the smallest size per period (None where that size is not 1)."""
    import numpy as np

    x, y = np.asarray(sizes, float), np.asarray(times, float)
    if len(x) >= 2:
        b, a = np.polyfit(x, y, 1)
    else:
        a, b = float(y[0]), 0.0
    one = [t for s, t in zip(sizes, times) if s == 1]
    return {"a_s": float(a), "b_s_per_road": float(b),
            "fixed_us_per_period": 1e6 * float(a) / n_periods,
            "one_road_us_per_period": 1e6 * one[0] / n_periods if one else None}


def measure(sizes, duration, repeats, variants, seed=0, progress=print):
    """The timings (see the module docstring) as a dict; jaxsus must be configured."""
    import jax
    import jax.numpy as jnp

    import jaxsus as js
    from jaxsus.tuning import CONSTRAINTS, Objective, VICSpace, optimise, train_roads

    model = js.Model(terrain=js.load_soil(js.DEFAULT_SOIL), controller=js.VIC())
    space = VICSpace.for_vic(model.controller, float(model.vehicle.m_s))
    objective = Objective()
    n = js.n_steps_for(duration, model.dt)
    road = js.iso_road(js.DEFAULT_ROAD_CLASS, js.DEFAULT_SPEED)
    u0 = jnp.asarray(space.from_controller(model.controller))
    lr_steps = (jnp.asarray(0.05), jnp.asarray(100.0))
    opt_state0 = optimise._optimiser(*lr_steps).init(u0)
    lam = jnp.zeros(len(CONSTRAINTS), u0.dtype)
    fwd = {v: jax.jit(lambda u, r, kw=VARIANTS[v]: optimise._loss(
        u, r, model, space, objective, lam, **kw)[0]) for v in variants}

    def step(v, roads):
        return optimise._update(u0, opt_state0, lam, roads, *lr_steps, model, space,
                                objective, **VARIANTS[v])

    out = {"n_periods": n, "duration_s": duration, "dt": float(model.dt),
           "devices": len(jax.devices()), "repeats": repeats,
           "default": "auto" if "auto" in variants else None, "sizes": list(sizes),
           "variants": {v: {"grad_s": [], "forward_s": [], "loss": []} for v in variants}}
    for n_roads in sizes:
        roads = (train_roads(seed, 0, road, n_roads, n, model.dt),)
        jax.block_until_ready(roads)
        best = {(v, k): float("inf") for v in variants for k in ("grad", "forward")}
        losses = {}
        for v in variants:  # compile and warm up
            jax.block_until_ready(step(v, roads))
            losses[v] = float(jax.block_until_ready(fwd[v](u0, roads)))
        for _ in range(repeats):
            for v in variants:  # alternating: every variant sees the same machine
                t = time.perf_counter()
                jax.block_until_ready(step(v, roads))
                best[v, "grad"] = min(best[v, "grad"], time.perf_counter() - t)
                t = time.perf_counter()
                jax.block_until_ready(fwd[v](u0, roads))
                best[v, "forward"] = min(best[v, "forward"], time.perf_counter() - t)
        for v in variants:
            r = out["variants"][v]
            r["grad_s"].append(best[v, "grad"])
            r["forward_s"].append(best[v, "forward"])
            r["loss"].append(losses[v])
            progress(f"{v:9s} {n_roads:5d} roads x {duration:g} s: gradient step "
                     f"{best[v, 'grad']:.3f} s ({n_roads * n / best[v, 'grad'] / 1e6:.2f} M "
                     f"road-steps/s), forward {best[v, 'forward']:.3f} s")
    for v in variants:
        r = out["variants"][v]
        r["grad_fit"] = fit_fixed_cost(sizes, r["grad_s"], n)
        r["forward_fit"] = fit_fixed_cost(sizes, r["forward_s"], n)
    return out


def main(argv=None):
    """The command line (the module docstring)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sizes", default="1,16,64,256,1024,4096", help="roads, comma-separated")
    p.add_argument("--duration", type=float, default=10.0, help="s per road")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--variants", default="two-scan,auto",
                   help=f"comma-separated, of {', '.join(VARIANTS)}")
    p.add_argument("--devices", type=int, default=None, help="XLA CPU devices (default all)")
    p.add_argument("--json", default=None, help="write the figures here")
    p.add_argument("--md", default=None,
                   help="also write the report section as Markdown here")
    args = p.parse_args(argv)
    import jaxsus

    jaxsus.configure(host_devices="all" if args.devices is None else args.devices)
    out = measure([int(s) for s in args.sizes.split(",")], args.duration, args.repeats,
                  args.variants.split(","), progress=lambda m: print(m, flush=True))
    for v, r in out["variants"].items():
        for k in ("grad", "forward"):
            f = r[f"{k}_fit"]
            one = f["one_road_us_per_period"]
            print(f"{v} {k}: fixed {f['fixed_us_per_period']:.1f} us/period (fit a + b roads), "
                  f"{1e6 * f['b_s_per_road'] / out['n_periods']:.3f} us/period/road"
                  + (f"; 1 road {one:.1f} us/period" if one is not None else ""))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
    if args.md:
        write_markdown(out, args.md)


def write_markdown(out, path):
    """The tuning-step section of the benchmark report (report.py), as Markdown, at `path`."""
    from report import render_markdown, tune_step_section

    with open(path, "w") as fh:
        fh.write(render_markdown([tune_step_section(out)]) + "\n")


if __name__ == "__main__":
    main()
