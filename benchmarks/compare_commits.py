"""Same-run speed of the library at several git revisions (a refactor's "no slowdown" check).

Each revision is checked out into a temporary worktree; every round runs one fresh process
per revision (the order alternating between rounds, so a slow phase of a shared machine
hits every revision), each timing the forward (Passive and VIC, float64 and float32, the
six core metrics) and a VIC gradient on the same numpy roads (256 x 2 s at 1 ms, soft
soil, one device, the pure-JAX contact), best of 5 calls after compiling.

    python benchmarks/compare_commits.py REV [REV ...] [--rounds 4] [--json out.json]

Prints each figure's range over processes and, against the first revision, the median
of the paired per-round ratios and the ratio of the bests.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

import numpy as np

WORKER = r'''
import json, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import numpy as np
import jaxsus
DT = 1e-3
soil = jaxsus.get_soil("sandy_loam_15")
roads64 = jnp.asarray(np.load(sys.argv[1]))
cases = {}
for ctrl in ("Passive", "VIC"):
    model = jaxsus.Model(terrain=soil, controller=getattr(jaxsus, ctrl)(), dt=DT)
    for dtype in ("float64", "float32"):
        r = jax.block_until_ready(roads64.astype(dtype))
        cases[f"forward {ctrl} {dtype}"] = (lambda m=model, r=r: jaxsus.simulate(
            m, r, metrics=jaxsus.CORE_METRICS, devices=None).metrics)
vic = jaxsus.Model(terrain=soil, controller=jaxsus.VIC(), dt=DT)
@jax.jit
def grad(g):
    def loss(g):
        m = jaxsus.Model(terrain=vic.terrain, controller=jaxsus.VIC(
            C_base=g[0], K_base=g[1], alpha=g[2]), dt=DT)
        return jnp.mean(jaxsus.simulate(m, roads64, metrics=jaxsus.CORE_METRICS,
                                        devices=None, throw=False).metrics.rms_body_acc)
    return jax.grad(loss)(g)
gains = jnp.array([2500.0, 3000.0, 1e5])
cases["gradient VIC float64"] = lambda: grad(gains)
out = {}
for name, f in cases.items():
    jax.block_until_ready(f())
    best = float("inf")
    for _ in range(5):
        t = time.perf_counter()
        jax.block_until_ready(f())
        best = min(best, time.perf_counter() - t)
    out[name] = best
print(json.dumps(out))
'''


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("revs", nargs="+", help="git revisions; the first is the baseline")
    p.add_argument("--rounds", type=int, default=4)
    p.add_argument("--json", help="also write the raw figures here")
    args = p.parse_args(argv)
    root = subprocess.run(["git", "rev-parse", "--show-toplevel"], capture_output=True,
                          text=True, check=True).stdout.strip()
    with tempfile.TemporaryDirectory() as tmp:
        trees = {}
        for rev in args.revs:
            path = os.path.join(tmp, rev.replace("/", "_"))
            subprocess.run(["git", "-C", root, "worktree", "add", "--detach", "-f", path, rev],
                           capture_output=True, check=True)
            trees[rev] = path
        roads = os.path.join(tmp, "roads.npy")
        rng = np.random.default_rng(1)  # independent of jaxsus's road generator
        np.save(roads, np.cumsum(rng.standard_normal((256, 2000)) * 4e-4, axis=1))
        res = {k: [] for k in trees}
        try:
            for r in range(args.rounds):
                for rev in (args.revs if r % 2 == 0 else args.revs[::-1]):
                    env = {**os.environ, "PYTHONPATH": trees[rev], "JAXSUS_NATIVE": "0"}
                    out = subprocess.run([sys.executable, "-c", WORKER, roads], env=env,
                                         capture_output=True, text=True, cwd=tmp)
                    if out.returncode:
                        print(out.stderr[-2000:], file=sys.stderr)
                        return 1
                    res[rev].append(json.loads(out.stdout.strip().splitlines()[-1]))
                    print(f"round {r + 1} {rev} done", file=sys.stderr, flush=True)
        finally:
            for path in trees.values():
                subprocess.run(["git", "-C", root, "worktree", "remove", "--force", path],
                               capture_output=True)
    base = args.revs[0]
    for name in res[base][0]:
        b = [x[name] for x in res[base]]
        line = f"{name:22s} {base} {1e3 * min(b):.0f}-{1e3 * max(b):.0f} ms"
        for rev in args.revs[1:]:
            a = [x[name] for x in res[rev]]
            ratio = sorted(y / x for x, y in zip(b, a))
            line += (f" | {rev} {1e3 * min(a):.0f}-{1e3 * max(a):.0f} ms, paired median "
                     f"{ratio[len(ratio) // 2]:.3f}, best/best {min(a) / min(b):.3f}")
        print(line)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
