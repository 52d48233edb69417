"""The one Student-t interval of the mean (jaxsus/_stats.py) against scipy, and its users."""

import math

import numpy as np
import pytest
from scipy import stats

from jaxsus import JaxsusError
from jaxsus._stats import mean_ci, t975, t_quantile
from jaxsus.cli.tune import _summary
from jaxsus.paper.report import _mean_ci


@pytest.mark.parametrize("df", [1, 2, 3, 4, 5, 9, 10, 11, 30, 63, 100, 1023, 65535])
def test_t_quantile_is_scipys(df):
    for p in (0.01, 0.025, 0.1, 0.3, 0.6, 0.9, 0.95, 0.975, 0.995, 0.9995):
        assert t_quantile(p, df) == pytest.approx(stats.t.ppf(p, df), rel=1e-9, abs=1e-12)
    assert t_quantile(0.5, df) == 0.0
    assert t975(df) == pytest.approx(stats.t.ppf(0.975, df), rel=1e-9)


def test_t_quantile_refuses_bad_arguments():
    for df in (0, -1, 2.5, True):
        with pytest.raises(JaxsusError, match="degrees of freedom"):
            t_quantile(0.975, df)
    for p in (0.0, 1.0, 1.5, -0.1):
        with pytest.raises(JaxsusError, match="quantile level"):
            t_quantile(p, 3)


@pytest.mark.parametrize("n", [2, 3, 4, 7, 64])
@pytest.mark.parametrize("level", [0.5, 0.9, 0.95, 0.99])
def test_mean_ci_is_scipys_t_interval(n, level):
    x = np.random.default_rng(n).normal(3.0, 2.0, n)
    mean, lo, hi = mean_ci(x, level)
    ref_lo, ref_hi = stats.t.interval(level, n - 1, loc=x.mean(), scale=stats.sem(x))
    assert mean == pytest.approx(x.mean(), rel=1e-15)
    np.testing.assert_allclose([lo, hi], [ref_lo, ref_hi], rtol=1e-10)


def test_mean_ci_default_is_95_percent_and_small_samples():
    x = [1.0, 2.0, 4.0, 8.0]
    assert mean_ci(x) == mean_ci(x, 0.95)
    mean, lo, hi = mean_ci([2.5])
    assert mean == 2.5 and math.isnan(lo) and math.isnan(hi)
    assert all(math.isnan(v) for v in mean_ci([]))
    with pytest.raises(JaxsusError, match="interval level"):
        mean_ci(x, 95)


def test_the_reports_use_the_t_interval():
    """`jaxsus paper` and `jaxsus tune` report the same interval as `jaxsus montecarlo`
    (before, two of them used 1.96 sd / sqrt(n): 38 % narrower for 4 roads)."""
    x = np.array([1.0, 1.5, 0.8, 1.2])
    _, lo, hi = mean_ci(x)
    assert _mean_ci(x) == {"mean": x.mean(), "ci95": [lo, hi]}
    ref = stats.t.interval(0.95, 3, loc=x.mean(), scale=stats.sem(x))
    np.testing.assert_allclose([lo, hi], ref, rtol=1e-10)

    from jaxsus._metrics import METRIC_NAMES

    metrics = {k: 2 * x for k in METRIC_NAMES}
    passive = {k: x for k in METRIC_NAMES}
    s = _summary(metrics, passive)
    np.testing.assert_allclose(s["rms_body_acc"]["ci95"], [2 * lo, 2 * hi], rtol=1e-12)
    np.testing.assert_allclose(s["rms_body_acc"]["relative_ci95"], [2.0, 2.0], rtol=1e-12)
