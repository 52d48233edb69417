"""XLA CPU's cap on queued programs: does a loop of eager two-device reductions hang?

XLA's CPU runtime lets each device queue at most 32 unfinished programs
(`max_inflight_computations_per_device`), and a program over several devices takes a
slot on each before it waits for the previous one to launch. Past the cap the queue can
deadlock: jaxlib 0.10.2 aborts the process after 40 s ("Termination timeout ... all
reduce"), jaxlib 0.6.1 hangs for good. Pure JAX, no jaxsus: each k runs in a fresh
process with `--devices` host devices, arrays sharded over them, and `--rounds` rounds
of k eager `jnp.mean` calls followed by one read of a value.

    python benchmarks/xla_cpu_inflight.py [--ks 30 34] [--rounds 3000] [--timeout 90]

Prints one line per k (finished, aborted or hung) and writes
benchmarks/out/xla_cpu_inflight_jaxlib-VERSION.json. Rerun it on a new jaxlib to see
whether the cap still deadlocks (docs/performance.md, "Sharded runs").
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

# The child: pure JAX, k eager means of sharded arrays per value read.
CHILD = """
import os, sys
os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=" + sys.argv[3]
import jax, jax.numpy as jnp, numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
mesh = Mesh(np.array(jax.devices()), ("r",))
k, rounds = int(sys.argv[1]), int(sys.argv[2])
xs = [jax.device_put(np.arange(2.0 * len(jax.devices())) + i, NamedSharding(mesh, P("r")))
      for i in range(k)]
for _ in range(rounds):
    float([jnp.mean(x) for x in xs][-1])
print(jax.__version__)
"""


def run_one(k: int, rounds: int, devices: int, timeout: float) -> dict:
    t0 = time.perf_counter()
    try:
        r = subprocess.run([sys.executable, "-c", CHILD, str(k), str(rounds), str(devices)],
                           capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"k": k, "outcome": "hung", "seconds": round(time.perf_counter() - t0, 1)}
    secs = round(time.perf_counter() - t0, 1)
    if r.returncode == 0:
        return {"k": k, "outcome": "finished", "seconds": secs, "jax": r.stdout.split()[-1]}
    stuck = "rendezvous" in r.stderr or "Termination timeout" in r.stderr
    return {"k": k, "outcome": "aborted in a rendezvous" if stuck else "failed",
            "seconds": secs, "returncode": r.returncode, "stderr_tail": r.stderr[-400:]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ks", type=int, nargs="+", default=[30, 34],
                   help="programs queued per value read (default: 30 34)")
    p.add_argument("--rounds", type=int, default=3000, help="rounds per k (default 3000)")
    p.add_argument("--devices", type=int, default=2, help="host devices (default 2)")
    p.add_argument("--timeout", type=float, default=90.0,
                   help="seconds before a run counts as hung (default 90)")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "out"))
    a = p.parse_args(argv)
    if min(a.ks) < 1 or a.rounds < 1 or a.devices < 2 or a.timeout <= 0:
        p.error("--ks and --rounds must be >= 1, --devices >= 2, --timeout > 0")
    import jaxlib

    rows = []
    for k in a.ks:
        row = run_one(k, a.rounds, a.devices, a.timeout)
        rows.append(row)
        print(f"k = {k:4d} programs per read, {a.rounds} rounds, {a.devices} devices: "
              f"{row['outcome']} after {row['seconds']} s", flush=True)
    os.makedirs(a.out, exist_ok=True)
    path = os.path.join(a.out, f"xla_cpu_inflight_jaxlib-{jaxlib.__version__}.json")
    with open(path, "w") as fh:
        json.dump({"jaxlib": jaxlib.__version__, "rounds": a.rounds, "devices": a.devices,
                   "timeout_s": a.timeout, "runs": rows}, fh, indent=1)
        fh.write("\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
