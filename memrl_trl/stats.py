"""Small statistics for reported numbers: means with Student-t 95% confidence intervals."""

from __future__ import annotations

import math
from collections.abc import Sequence

__all__ = ["mean_ci95", "t975"]

# two-sided 95% quantiles t_{0.975, df} of Student's t, df = 1..30
_T975 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
         2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042]


def t975(df: int) -> float:
    """t_{0.975, df}: the table for df ≤ 30, beyond it the Cornish-Fisher expansion around z = 1.95996 (error
    below 1e-3 there)."""
    if df < 1:
        raise ValueError(f"df must be >= 1; got {df}.")
    if df <= len(_T975):
        return _T975[df - 1]
    z = 1.959964
    return z + (z**3 + z) / (4 * df) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * df**2)


def mean_ci95(xs: Sequence[float]) -> tuple[float, float, float]:
    """(mean, low, high): the Student-t 95% interval of the mean of i.i.d. values (a point for one value)."""
    n = len(xs)
    if n == 0:
        raise ValueError("mean_ci95 needs at least one value.")
    m = sum(xs) / n
    if n < 2:
        return m, m, m
    s = math.sqrt(sum((x - m) ** 2 for x in xs) / (n - 1))
    half = t975(n - 1) * s / math.sqrt(n)
    return m, m - half, m + half
