"""The result of a soil identification: `Identification` (estimates, per-plate detail,
solver report, bootstrap intervals) and the estimator names it can carry."""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from .._io import json_safe
from .._soil import Soil
from .._validate import JaxsusError

#: Estimator names accepted by `identify` and `jaxsus identify --method`
#: (the values of `Identification.method`).
IDENTIFY_METHODS = ("wls", "ols", "nls")


@dataclasses.dataclass(frozen=True, eq=False)
class Identification:
    """Identified Bekker parameters (SI units) and how they were obtained.

    **Fields:**
    - `n`: sinkage exponent (dimensionless).
    - `k_c`: cohesive modulus, N/m^(n+1).
    - `k_phi`: frictional modulus, N/m^(n+2).
    - `method`: "wls", "ols" or "nls".
    - `plate_radii`: plate radii b_j, m.
    - `plate_counts`: readings per plate.
    - `plate_n`: per-plate exponents n_j of the log-linear fit (WLS/OLS; None for NLS).
    - `plate_K`: K_j = ln(k_c/b_j + k_phi), re-evaluated with the mean n (WLS/OLS),
      or from the fitted parameters (NLS; NaN where k_c/b_j + k_phi <= 0).
    - `rms_residual`: RMS of measured minus fitted pressure, Pa.
    - `info`: solver details (NLS: `converged`, `status`, `iterations`, `residual`,
      `x0`, `at_bound`; see `fit_nls`).
    - `ci`: bootstrap percentile intervals or None: {"level", "n_boot", "seed",
      "n_failed", "resampling", "n": (lo, hi), "k_c": (lo, hi), "k_phi": (lo, hi)}.
    - `samples`: bootstrap replicates, shape (B, 3) columns n, k_c, k_phi (SI), or None.
    - `source`: the data's source.
    """

    n: float
    k_c: float
    k_phi: float
    method: str
    plate_radii: tuple
    plate_counts: tuple
    plate_n: tuple | None
    plate_K: tuple
    rms_residual: float
    info: dict = dataclasses.field(default_factory=dict)
    ci: dict | None = None
    samples: np.ndarray | None = dataclasses.field(default=None, repr=False)
    source: str = ""

    def pressure(self, sinkage, radius) -> np.ndarray:
        """Fitted pressure (k_c/b + k_phi) z^n, Pa, for sinkage z (m) and plate radius b (m)."""
        z = np.asarray(sinkage, dtype=np.float64)
        return (self.k_c / np.asarray(radius, dtype=np.float64) + self.k_phi) * z ** self.n

    @property
    def physical(self) -> bool:
        """True when the result is a valid `Soil` (0 < n < 3, k_c >= 0, k_phi >= 0)."""
        return bool(0 < self.n < 3 and self.k_c >= 0 and self.k_phi >= 0
                    and (self.k_c > 0 or self.k_phi > 0))

    def soil(self, name: str = "identified") -> Soil:
        """The identified soil as a `jaxsus.Soil` (for the simulator).

        Raises `JaxsusError` when a parameter is out of the Soil's range (a negative
        k_c from noisy data, say): the message says which.
        """
        if not self.physical:
            raise JaxsusError(
                f"identified parameters are not a physical soil: n = {self.n:.4g} (valid (0, 3)), "
                f"k_c = {self.k_c:.4g} N/m^(n+1) (valid [0, inf)), k_phi = {self.k_phi:.4g} "
                "N/m^(n+2) (valid [0, inf)); the data cannot resolve them (see "
                "plate_identifiability: plates closer in size or noisier data amplify the errors)"
            )
        return Soil(n=self.n, k_c=self.k_c, k_phi=self.k_phi, name=name)

    def to_dict(self, name: str = "identified") -> dict:
        """SI-unit dict: top-level n, k_c, k_phi, name (loadable by `jaxsus.load_soil`
        when saved as JSON), plus method, units, plates and, if bootstrapped, ci."""
        d = {
            "name": name,
            "n": float(self.n),
            "k_c": float(self.k_c),
            "k_phi": float(self.k_phi),
            "method": self.method,
            "units": {"n": "1", "k_c": "N/m^(n+1)", "k_phi": "N/m^(n+2)"},
            "source": self.source,
            "rms_residual_pa": float(self.rms_residual),
            "plates": [
                {"radius_m": float(b), "readings": int(c),
                 **({"n": float(nj)} if self.plate_n is not None else {}),
                 "K": float(K)}
                for b, c, nj, K in zip(self.plate_radii, self.plate_counts,
                                       self.plate_n or [None] * len(self.plate_radii),
                                       self.plate_K)
            ],
        }
        if self.info:
            d["solver"] = {k: (v if not isinstance(v, np.generic) else v.item())
                           for k, v in self.info.items()}
        if self.ci is not None:
            d["ci"] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.ci.items()}
        return d

    def to_json(self, name: str = "identified") -> str:
        return json.dumps(json_safe(self.to_dict(name)), indent=2)


def _result(test, method, n, k_c, k_phi, plate_n=None, plate_K=None, info=None):
    """The `Identification` of estimates (n, k_c, k_phi) from `test`: per-plate K_j (from the
    parameters unless the estimator gives its own) and the RMS pressure residual."""
    radii = test.plate_radii
    counts = tuple(int(c) for c in np.bincount(test.plate_index, minlength=len(radii)))
    if plate_K is None:
        with np.errstate(invalid="ignore", divide="ignore"):
            plate_K = tuple(np.log(k_c / radii + k_phi).tolist())
    with np.errstate(all="ignore"):
        fit = (k_c / test.radius + k_phi) * test.sinkage ** n
        rms = float(np.sqrt(np.mean((test.pressure - fit) ** 2)))
    return Identification(n=n, k_c=k_c, k_phi=k_phi, method=method,
                          plate_radii=tuple(radii.tolist()), plate_counts=counts,
                          plate_n=plate_n, plate_K=plate_K, rms_residual=rms,
                          info=info or {}, source=test.source)
