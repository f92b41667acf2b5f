"""How a value and its 95 % interval are written, everywhere occplan writes one.

Two forms: a table cell ``12.34 ± 0.56`` (half the interval's width; the bounds are in the
JSON beside it) and a difference ``+1.23 [+0.10, +2.40]`` (signed, bounds in brackets, bold
in Markdown where the interval excludes 0). A value that is missing or not finite is ``N/A``;
an interval that is missing or not finite is left out.
"""

from __future__ import annotations

import math


def _finite(x: float | None) -> bool:
    return x is not None and math.isfinite(x)


def value_pm(value: float | None, low: float | None, high: float | None, digits: int = 2) -> str:
    """``value ± half-width``; ``value`` alone without a finite interval; ``N/A`` without a value."""
    if value is None or not _finite(value):
        return "N/A"
    if low is None or high is None or not (_finite(low) and _finite(high)):
        return f"{value:.{digits}f}"
    return f"{value:.{digits}f} ± {(high - low) / 2:.{digits}f}"


def excludes_zero(low: float | None, high: float | None) -> bool:
    """Whether a finite interval lies wholly on one side of 0."""
    return low is not None and high is not None and _finite(low) and _finite(high) and (low > 0 or high < 0)


def value_interval(
    value: float | None, low: float | None, high: float | None, digits: int = 2, *, bold: bool = False
) -> str:
    """``+value [+low, +high]`` (signed); with ``bold``, Markdown bold where the interval excludes 0."""
    if value is None or not _finite(value):
        return "N/A"
    text = f"{value:+.{digits}f}"
    if low is not None and high is not None and _finite(low) and _finite(high):
        text += f" [{low:+.{digits}f}, {high:+.{digits}f}]"
    return f"**{text}**" if bold and excludes_zero(low, high) else text
