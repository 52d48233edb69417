"""`main`: the parser over every subcommand module, and the error handling they share."""

from __future__ import annotations

import os
import sys
import warnings

from .._validate import JaxsusError
from .._version import __version__
from . import (compare, frf, identify, lqr, montecarlo, multipass, paper, road, simulate,
               soil_test, soils, sweep, tune)
from ._args import EXIT_USAGE, Parser

# Order of `jaxsus --help`. A new subcommand is a module with `register(subparsers)`.
SUBCOMMANDS = (simulate, road, lqr, compare, sweep, frf, montecarlo, paper, soils, identify,
               soil_test, multipass, tune)


def build_parser() -> Parser:
    p = Parser(prog="jaxsus", description="Differentiable quarter-car active-suspension "
               "simulation on Bekker soil (SI units throughout).")
    p.add_argument("--version", action="version", version=f"jaxsus {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)
    for module in SUBCOMMANDS:
        module.register(sub)
    return p


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    print(f"jaxsus: warning: {str(message).strip()}", file=sys.stderr, flush=True)


def main(argv=None) -> int:
    """Run `jaxsus ARGV...`; returns the exit code (0 ok, 2 bad input, 130 interrupted)."""
    # The CLI is a program's entry point, so it sets up its own process (a library import
    # changes nothing): float64, and before JAX starts one XLA CPU device per core (a
    # no-op on GPUs, or when XLA_FLAGS already sets a count) and jaxsus's XLA option.
    from .._process import configure

    configure()
    args = build_parser().parse_args(argv)
    with warnings.catch_warnings():
        # Every warning, from building the model to the last batch, as one line on stderr.
        warnings.simplefilter("default")
        warnings.showwarning = _one_line_warning
        try:
            return int(args.func(args) or 0)
        except BrokenPipeError:  # `jaxsus soils | head`: the reader left; not an error
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return 0
        except (JaxsusError, OSError) as e:
            msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            print(f"jaxsus: error: {msg}", file=sys.stderr)
            return EXIT_USAGE
        except KeyboardInterrupt:
            ck = getattr(args, "checkpoint", None)
            saved = bool(ck) and os.path.exists(ck)
            # `jaxsus tune` checkpoints in --out and resumes with --resume (its own hint).
            hint = getattr(args, "resume_hint", "finished batches are in {ck}: rerun the same "
                           "command to resume")
            print("jaxsus: interrupted" + ("; " + hint.format(ck=ck) if saved else ""),
                  file=sys.stderr)
            return 130
