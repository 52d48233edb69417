"""`jaxsus paper`: every figure and table of the reproduction (PNGs, report.md, results.json)."""

from __future__ import annotations

import os

DEFAULT_OUT_DIR = os.path.join("jaxsus_out", "paper")


def run(args) -> int:
    from ..paper.report import FIGURES, check_out_dir, run_paper

    preset = "quick" if args.quick else "full" if args.full else "default"
    check_out_dir(args.out)  # an unwritable folder fails now, not after minutes of work
    res = run_paper(args.out, preset, progress=True)
    for name in (*sorted(FIGURES), "report.md", "results.json"):
        print(f"wrote {os.path.join(args.out, name)}")
    print(f"done in {res['wall_s']['total']:.1f} s ({preset} run)")
    return 0


def register(sub) -> None:
    p = sub.add_parser("paper", help="every figure and table of the paper (Table 1, Figs 2-3, "
                       "7-15, the summary table) with report.md and results.json")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_true",
                   help="small sizes (a smoke test, as in CI; numbers are noisy)")
    g.add_argument("--full", action="store_true",
                   help="large sizes (128 Monte Carlo roads, 11-value sweeps; several times "
                        "the default's time)")
    p.add_argument("--out", default=DEFAULT_OUT_DIR, metavar="DIR",
                   help=f"output folder (default {DEFAULT_OUT_DIR}; created if missing)")
    p.set_defaults(func=run)
