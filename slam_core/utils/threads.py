"""Thread pools inside the frame loop."""

from __future__ import annotations

from contextlib import contextmanager


@contextmanager
def serial_blas():
    """NumPy's BLAS (OpenBLAS) on one thread while the block runs. Inside a SLAM frame loop NumPy's BLAS calls
    are small (points [N, 3] times a 3 x 3 rotation, 3 x 3 and 6 x 6 solves) and fall between the compiled
    extension's OpenMP loops: OpenBLAS' own pool of threads then spins beside OpenMP's on the same cores
    (on 2 cores the 7-Scenes MonoEM-GS run took 0.120-0.124 s/frame with it, 0.111 without, the same bytes:
    OpenBLAS splits a product by rows and columns, never along the summed axis, so a result does not depend
    on its thread count). Torch's own BLAS (MKL, linked into torch) is not touched."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield
