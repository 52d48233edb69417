"""Bekker soil identification from plate-sinkage (Bevameter) tests (paper section 2).

Model: sigma = (k_c/b + k_phi) z^n, b the plate radius (m), z the sinkage (m), sigma
the pressure (Pa); n dimensionless, k_c in N/m^(n+1), k_phi in N/m^(n+2).

- `plate_test`: the data (`PlateTest`) and its CSV format.
- `bevameter`: the synthetic Bevameter and its noise model.
- `log_linear`: the paper's WLS and the OLS on the log-linearised law.
- `nonlinear`: NLS, Levenberg-Marquardt on the law itself, over physical soils only.
- `bootstrap`: percentile intervals with resampling within each plate.
- `estimate`: `identify` (one test) and `identify_many` (many, vmapped).
- `result`: `Identification`, what every estimator returns.
- `identifiability`: how plate sizes separate k_c from k_phi.
- `report`: the paper's Table 1 and Fig. 2.

See docs/identification.md.
"""

from .bevameter import (
    DEFAULT_BEVAMETER_NOISE as DEFAULT_BEVAMETER_NOISE,
    DEFAULT_N_POINTS as DEFAULT_N_POINTS,
    DEFAULT_PLATE_RADII as DEFAULT_PLATE_RADII,
    DEFAULT_Z_MAX as DEFAULT_Z_MAX,
    BevameterNoise as BevameterNoise,
    synthetic_plate_test as synthetic_plate_test,
)
from .bootstrap import bootstrap_ci as bootstrap_ci
from .estimate import identify as identify, identify_many as identify_many
from .identifiability import plate_identifiability as plate_identifiability
from .log_linear import fit_ols as fit_ols, fit_wls as fit_wls
from .nonlinear import NLS_STATUSES as NLS_STATUSES, fit_nls as fit_nls
from .plate_test import (
    PLATE_TEST_COLUMNS as PLATE_TEST_COLUMNS,
    PlateTest as PlateTest,
    example_plate_test_path as example_plate_test_path,
    read_plate_test as read_plate_test,
    write_plate_test as write_plate_test,
)
from .report import format_table1 as format_table1, plot_identification as plot_identification
from .result import IDENTIFY_METHODS as IDENTIFY_METHODS, Identification as Identification
