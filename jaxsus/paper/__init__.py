"""The paper's reproduction, apart from the library: its reported numbers, `jaxsus compare`
(Figs 11-15 for one scenario), `jaxsus paper` (every figure and table) and the figures.
Everything here calls the public simulator; no physics lives here."""

from .compare import (
    comfort_summary as comfort_summary,
    compare_json as compare_json,
    compare_table as compare_table,
    run_compare as run_compare,
)
from .numbers import (
    PAPER_FREQUENCY as PAPER_FREQUENCY,
    PAPER_MEAN_POWER_W as PAPER_MEAN_POWER_W,
    PAPER_PEAK_SUSP_DEFL_BOUND_M as PAPER_PEAK_SUSP_DEFL_BOUND_M,
    PAPER_RELATIVE_TO_PASSIVE as PAPER_RELATIVE_TO_PASSIVE,
)
from .plots import plot_compare as plot_compare
from .report import run_paper as run_paper
