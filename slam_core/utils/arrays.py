"""Reductions across the short axis of tall arrays ([N, 3] points, [N, k] candidates), column by column.

NumPy reduces ``a.min(0)`` of an [N, 3] array, or ``a.max(1)`` of an [N, 8] one, with a loop per row or
a strided inner loop: 1.5-3 ms at N = 77k where a pass per column takes 0.1-0.4. Minima, maxima and
logical ands are exact, so the results are the same bits as NumPy's (NaN propagates as in ``np.max``).
"""

from __future__ import annotations

import numpy as np


def bounds(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-column minimum and maximum of a non-empty [N, D] array: ``(a.min(0), a.max(0))``."""
    lo = np.array([a[:, c].min() for c in range(a.shape[1])], a.dtype)
    hi = np.array([a[:, c].max() for c in range(a.shape[1])], a.dtype)
    return lo, hi


def row_max(a: np.ndarray) -> np.ndarray:
    """``a.max(1)`` of an [N, k] array (k >= 1)."""
    out = a[:, 0].copy()
    for c in range(1, a.shape[1]):
        np.maximum(out, a[:, c], out=out)
    return out


def row_min(a: np.ndarray) -> np.ndarray:
    """``a.min(1)`` of an [N, k] array (k >= 1)."""
    out = a[:, 0].copy()
    for c in range(1, a.shape[1]):
        np.minimum(out, a[:, c], out=out)
    return out


def finite_rows(a: np.ndarray) -> np.ndarray:
    """``np.isfinite(a).all(1)`` of an [N, k] array (k >= 1)."""
    f = np.isfinite(a)
    out = f[:, 0].copy()
    for c in range(1, a.shape[1]):
        out &= f[:, c]
    return out
