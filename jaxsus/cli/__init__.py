"""The `jaxsus` command line: one `main` (shared parsing and error handling in
`_main.py` and `_args.py`), one module per subcommand, each a thin layer over
the library. `main(argv)` is the only entry point (the console script, `python
-m jaxsus` and the tests all call it)."""

from ._main import build_parser as build_parser, main as main
