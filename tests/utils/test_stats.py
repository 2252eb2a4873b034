"""Interval estimates: the Wilson score interval of a rate, the normal interval of a mean."""

from __future__ import annotations

import numpy as np
import pytest

from brachx.utils.stats import fmt_count, fmt_rate, mean_ci, wilson


def test_wilson_interval_known_values():
    _, lo, hi = wilson(50, 100)
    assert abs(lo - 0.4038) < 1e-4 and abs(hi - 0.5962) < 1e-4
    _, lo, hi = wilson(100, 100)
    assert abs(lo - 0.9630) < 1e-4 and hi == 1.0
    assert wilson(0, 10)[1] == 0.0


def test_the_interval_holds_the_rate_exactly():
    """At k = 0 or k = n rounding must not leave the rate outside (plots draw p - lo, hi - p)."""
    for n in range(1, 300):
        for k in range(n + 1):
            p, lo, hi = wilson(k, n)
            assert 0.0 <= lo <= p <= hi <= 1.0, (k, n, lo, p, hi)
    assert wilson(10, 10)[2] == 1.0 and wilson(0, 10)[1] == 0.0


def test_no_trials_give_no_rate_and_the_whole_interval():
    p, lo, hi = wilson(0, 0)
    assert np.isnan(p) and (lo, hi) == (0.0, 1.0)


def test_mean_interval_and_formats():
    m, lo, hi = mean_ci(np.array([1.0, 2.0, 3.0, np.nan]))
    assert m == 2.0 and lo < 2.0 < hi
    assert abs((hi - m) - 1.959964 * 1.0 / np.sqrt(3)) < 1e-9
    assert np.isnan(mean_ci(np.array([]))[0])
    assert fmt_rate(wilson(128, 256)).startswith("50.0% [")
    assert fmt_count(1, 2).startswith("1/2 = 50.0% [95% Wilson")


def test_wilson_interval_of_an_evaluation_cell():
    p, lo, hi = wilson(128, 256)
    assert (
        p == 0.5 and lo == pytest.approx(0.439, abs=1e-3) and hi == pytest.approx(0.561, abs=1e-3)
    )
    p, lo, hi = wilson(256, 256)
    assert p == 1.0 and hi == 1.0 and lo == pytest.approx(0.9852, abs=1e-3)
