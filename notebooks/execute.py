"""Regenerate and execute the notebooks (`make notebooks`, `make notebooks-smoke`).

    python notebooks/execute.py [--smoke] [notebooks/NN_name.py ...]

Each `NN_name.py` (a jupytext `py:percent` source) is read by jupytext and executed by
nbclient in a fresh kernel, working directory `notebooks/` (as Jupyter would). In full
mode the executed notebook, outputs and figures included, is written to `NN_name.ipynb`.
With `--smoke` the notebook runs with `SMOKE_TEST=1` (small sizes) and nothing is
written. Any error in any cell fails the run (exit status 1); a kernel that dies is
started again (three tries in all), and a third death fails the run.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time

import jupytext
import nbclient

HERE = pathlib.Path(__file__).resolve().parent


def sources() -> list[pathlib.Path]:
    """The notebook sources, in order."""
    return sorted(HERE.glob("[0-9][0-9]_*.py"))


def _execute(py: pathlib.Path, timeout: int):
    """The notebook `py` executed in a fresh kernel. A kernel that dies (the process
    aborted, as XLA's CPU runtime did past its cap of queued programs: docs/performance.md,
    "Sharded runs") is started again, up to twice; an error in a cell is not retried."""
    def run():
        nb = jupytext.read(py)
        nbclient.NotebookClient(nb, timeout=timeout, kernel_name="python3",
                                record_timing=False,
                                resources={"metadata": {"path": str(py.parent)}}).execute()
        return nb

    attempts = 3
    for attempt in range(2, attempts + 1):
        try:
            return run()
        except nbclient.exceptions.DeadKernelError as exc:
            print(f"{py.name}: the kernel died ({exc}); running it again in a fresh "
                  f"kernel ({attempt} of {attempts})", file=sys.stderr, flush=True)
    return run()  # the last try: a third death fails the notebook


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("paths", nargs="*", type=pathlib.Path)
    parser.add_argument("--smoke", action="store_true",
                        help="SMOKE_TEST=1 (small sizes), write nothing")
    parser.add_argument("--timeout", type=int, default=600, help="per cell, s")
    args = parser.parse_args(argv)
    os.environ.pop("JAXSUS_SMOKE", None)
    if args.smoke:
        os.environ["SMOKE_TEST"] = "1"
    else:
        os.environ.pop("SMOKE_TEST", None)
    failed = []
    t_all = time.perf_counter()
    for py in args.paths or sources():
        py = py.resolve()
        t0 = time.perf_counter()
        try:
            nb = _execute(py, args.timeout)
        except Exception as exc:  # a cell's error: report it, go on with the others
            failed.append(py.name)
            print(f"{py.name}: FAILED\n{exc}", file=sys.stderr)
            continue
        wrote = ""
        if not args.smoke:
            out = py.with_suffix(".ipynb")
            jupytext.write(nb, out)
            wrote = f", wrote {out.relative_to(HERE.parent)}"
        print(f"{py.name}: ok in {time.perf_counter() - t0:.1f} s"
              f"{' (smoke)' if args.smoke else ''}{wrote}", flush=True)
    print(f"total {time.perf_counter() - t_all:.1f} s")
    if failed:
        print("failed: " + ", ".join(failed), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
