"""The one interval of the mean every report uses: Student-t, without scipy.

scipy is not a runtime dependency, so the t quantile is computed here from the
closed-form CDF of Student's t for an integer number of degrees of freedom
(Abramowitz & Stegun 26.7.3-4), inverted by bisection: exact to rounding for any
level, which the 9-entry table and Cornish-Fisher series it replaces were only at
97.5 % (tests/test_stats.py checks both against scipy.stats.t).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from ._validate import JaxsusError


def _central_t(theta: float, df: int) -> float:
    """P(|T| < sqrt(df) tan(theta)) for Student's t with `df` (integer >= 1) degrees of
    freedom, 0 <= theta < pi/2: a finite series in cos(theta) (A&S 26.7.3, 26.7.4)."""
    s, c2 = math.sin(theta), math.cos(theta) ** 2
    if df % 2 == 0:  # sin(t) [1 + 1/2 cos^2 + 1 3/(2 4) cos^4 + ... up to cos^(df-2)]
        k = np.arange(1, df // 2)
        terms = np.cumprod((2 * k - 1) / (2 * k) * c2)
        return float(s * (1.0 + terms.sum()))
    if df == 1:
        return 2.0 * theta / math.pi
    # odd: 2/pi [t + sin cos (1 + 2/3 cos^2 + 2 4/(3 5) cos^4 + ... up to cos^(df-3))]
    k = np.arange(1, (df - 1) // 2)
    terms = np.cumprod(2 * k / (2 * k + 1) * c2)
    return 2.0 / math.pi * (theta + s * math.sqrt(c2) * (1.0 + terms.sum()))


def t_quantile(p: float, df: int) -> float:
    """The `p` quantile (0 < p < 1) of Student's t with `df` (integer >= 1) degrees of
    freedom, to rounding (bisection on the closed-form CDF)."""
    if isinstance(df, bool) or int(df) != df or df < 1:
        raise JaxsusError(f"degrees of freedom must be an integer >= 1, got {df!r}")
    if not 0.0 < p < 1.0:
        raise JaxsusError(f"quantile level must be in (0, 1), got {p!r}")
    return _t_quantile(float(p), int(df))


# Cached: a report asks for the same (level, roads) once per metric and row; a large df
# costs milliseconds (the series has df / 2 terms).
@functools.lru_cache(maxsize=256)
def _t_quantile(p: float, df: int) -> float:
    if p == 0.5:
        return 0.0
    level = abs(2.0 * p - 1.0)  # the central probability P(|T| < t)
    lo, hi = 0.0, math.pi / 2  # in theta = atan(t / sqrt(df)), where the CDF is a series
    for _ in range(80):  # the interval halves each time: far below one ulp of theta
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        if _central_t(mid, df) < level:
            lo = mid
        else:
            hi = mid
    t = math.sqrt(df) * math.tan(0.5 * (lo + hi))
    return t if p > 0.5 else -t


def t975(df: int) -> float:
    """The 97.5 % quantile of Student's t with `df` degrees of freedom (df >= 1)."""
    return t_quantile(0.975, df)


def mean_ci(x, level: float = 0.95) -> tuple[float, float, float]:
    """`(mean, lo, hi)`: the mean of the samples `x` and its Student-t `level` interval,
    mean -+ t_{(1+level)/2}(n-1) sd / sqrt(n) with sd the sample standard deviation
    (ddof 1). One sample has no interval: lo and hi are NaN; no samples: all NaN."""
    if not 0.0 < level < 1.0:
        raise JaxsusError(f"interval level must be in (0, 1), got {level!r}")
    x = np.asarray(x, np.float64).ravel()
    n = x.size
    if n == 0:
        return math.nan, math.nan, math.nan
    mean = float(np.mean(x))
    if n == 1:
        return mean, math.nan, math.nan
    half = t_quantile(0.5 + 0.5 * level, n - 1) * float(np.std(x, ddof=1)) / math.sqrt(n)
    return mean, mean - half, mean + half
