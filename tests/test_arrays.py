"""slam_core.utils: the column-wise reductions equal NumPy's to the bit; serial_blas sets and restores."""

import numpy as np

from slam_core.utils.arrays import bounds, finite_rows, row_max, row_min
from slam_core.utils.threads import serial_blas


def test_reductions_equal_numpys():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(1000, 8))
    a[rng.random(a.shape) < 0.1] = -np.inf
    a[3, 5] = np.nan  # propagates as in np.max / np.min
    for got, want in ((row_max(a), a.max(1)), (row_min(a), a.min(1))):
        np.testing.assert_array_equal(got, want)
        assert got.dtype == want.dtype
    p = rng.normal(size=(500, 3)).astype(np.float32)
    lo, hi = bounds(p)
    assert lo.tobytes() == p.min(0).tobytes() and hi.tobytes() == p.max(0).tobytes()
    p[7, 1], p[9, 2] = np.inf, np.nan
    np.testing.assert_array_equal(finite_rows(p), np.isfinite(p).all(1))
    np.testing.assert_array_equal(row_max(a[:, :1]), a[:, 0])  # one column


def test_serial_blas_limits_numpys_blas_and_restores_it():
    from threadpoolctl import threadpool_info

    blas = lambda: [d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"]  # noqa: E731
    before = blas()
    with serial_blas():
        assert blas() and all(n == 1 for n in blas())
    assert blas() == before
