"""Whether numpy's small BLAS products round here as the compiled code's emulations of them.

`cell.core.fast_blas.gemm3` and `gemm3` of cell/include/lfc/blas_order.hpp (3x3 products:
the controller's pose errors, the leader paths, the camera noise) and
`_pin_dynamics.Arm.leader_step`'s `gemv6` (numpy's 6x6 ``J.dot(x)``) sum in the order of the
OpenBLAS kernels measured when they were written. On a CPU where OpenBLAS picks another
kernel the last bits may differ; the tests that assert bitwise equality with numpy fall back
to a tolerance there (`BITWISE`). The checks here are independent of the code under test:
numpy against the documented summation order, written out with `fast_blas.fma`.
"""

from __future__ import annotations

import numba
import numpy as np

from cell.core.fast_blas import fma, gemm3


@numba.njit(cache=True)
def _gemv6(J, x, y):  # pragma: no cover (compiled)
    """J x into y, summed as _pin_dynamics.cpp's gemv6 documents OpenBLAS dgemv_t does."""
    for i in range(6):
        s = (J[i, 0] * x[0] + J[i, 2] * x[2]) + (J[i, 1] * x[1] + J[i, 3] * x[3])
        y[i] = (0.0 + s) + fma(J[i, 4], x[4], J[i, 5] * x[5])


@numba.njit(cache=True)
def _gemm3(A, B, out):  # pragma: no cover (compiled)
    gemm3(A, B, out)


def gemm3_matches(cases: int = 200) -> bool:
    """True if numpy's 3x3 ``A @ B`` rounds as `fast_blas.gemm3` on random cases."""
    rng = np.random.default_rng(0)
    out = np.empty((3, 3))
    for _ in range(cases):
        A, B = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
        _gemm3(A, B, out)
        if out.tobytes() != (A @ B).tobytes():
            return False
    return True


def gemv6_matches(cases: int = 200) -> bool:
    """True if numpy's 6x6 ``J.dot(x)`` rounds as gemv6's documented order on random cases."""
    rng = np.random.default_rng(1)
    y = np.empty(6)
    for _ in range(cases):
        J, x = rng.normal(size=(6, 6)), rng.normal(size=6)
        _gemv6(J, x, y)
        if y.tobytes() != J.dot(x).tobytes():
            return False
    return True


def dot3_matches(cases: int = 2000) -> bool:
    """True if numpy's 3-vector ``x @ y`` sums left to right, ((x0 y0 + x1 y1) + x2 y2).

    That order is what `dot3` of cell/include/lfc/blas_order.hpp writes out; numpy's dot may take
    an FMA (SIMD) kernel that rounds once less on some CPUs.
    """
    rng = np.random.default_rng(0)
    for _ in range(cases):
        x, y = rng.normal(size=3), rng.normal(size=3)
        ref = ((0.0 + x[0] * y[0]) + x[1] * y[1]) + x[2] * y[2]
        if np.float64(ref).tobytes() != np.float64(x @ y).tobytes():
            return False
    return True
