"""Interval estimates of measured rates and means, and how tables print them.

Rates get the 95 % Wilson score interval (right at 0 and 1 successes, unlike the normal
approximation); means get the 95 % normal interval of the sample mean.
"""

from __future__ import annotations

import math

import numpy as np

Z95 = 1.959964  # two-sided 95 % quantile of the standard normal
EMPTY = "- (n=0)"  # how a table prints a rate or mean with no samples


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float, float]:
    """Rate k/n and its Wilson score interval ``(rate, lo, hi)``; 95 % for the default z.

    With no trials the rate is NaN and the interval the whole of [0, 1].  The interval
    always holds the rate (at k = n its upper end is 1 exactly, not 1 - 1e-16).
    """
    if n <= 0:
        return float("nan"), 0.0, 1.0
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return p, min(p, max(0.0, centre - half)), max(p, min(1.0, centre + half))


def mean_ci(x: np.ndarray, z: float = Z95) -> tuple[float, float, float]:
    """Mean of the finite entries of ``x`` and its normal interval (NaN for an empty sample)."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return float("nan"), float("nan"), float("nan")
    m = float(x.mean())
    h = z * float(x.std(ddof=1)) / math.sqrt(x.size) if x.size > 1 else 0.0
    return m, m - h, m + h


def fmt_rate(r: tuple[float, float, float]) -> str:
    """``95.3% [92.0, 97.3]`` for a :func:`wilson` triple; ``- (n=0)`` with no trials."""
    p, lo, hi = r
    if not math.isfinite(p):
        return EMPTY
    return f"{100 * p:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}]"


def fmt_count(k: int, n: int) -> str:
    """``k/n = rate [95% Wilson lo, hi]``."""
    p, lo, hi = wilson(k, n)
    return f"{k}/{n} = {p:.1%} [95% Wilson {lo:.1%}, {hi:.1%}]"


def fmt_mean(r: tuple[float, float, float], digits: int = 2) -> str:
    """``24.3 [23.9, 24.7]`` for a :func:`mean_ci` triple; ``- (n=0)`` for an empty sample
    (a cell with no successful swing has no energy or cycle time to average)."""
    m, lo, hi = r
    if not math.isfinite(m):
        return EMPTY
    return f"{m:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"
