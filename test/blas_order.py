"""Whether numpy's small BLAS products round here as the compiled code's emulations of them.

`gemm3` of cell/include/lfc/blas_order.hpp (numpy's 3x3 products: the leader paths, the
camera noise) and `_pin_dynamics.Arm.leader_step`'s `gemv6` (numpy's 6x6 ``J.dot(x)``) sum in
the order of the OpenBLAS kernels measured when they were written. On a CPU where OpenBLAS
picks another kernel the last bits may differ; the tests that assert bitwise equality with
numpy fall back to a tolerance there (`BITWISE`). The checks here are independent of the code
under test: numpy against the documented summation order, written out in Python floats with
an exact fused multiply-add (`fma`: the exact rational a b + c, rounded once).
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np


def fma(a: float, b: float, c: float) -> float:
    """The fused multiply-add a b + c, rounded once, for finite a, b, c (math.fma of 3.13)."""
    return float(Fraction(a) * Fraction(b) + Fraction(c))


def _gemm3(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A B summed as lfc/blas_order.hpp's gemm3 documents OpenBLAS's kernel does."""
    a, b = A.tolist(), B.tolist()
    return np.array([[0.0 + fma(a[i][2], b[2][j], fma(a[i][1], b[1][j], a[i][0] * b[0][j]))
                      for j in range(3)] for i in range(3)])


def _gemv6(J: np.ndarray, x: np.ndarray) -> np.ndarray:
    """J x summed as _pin_dynamics.cpp's gemv6 documents OpenBLAS dgemv_t does."""
    y, v = [], x.tolist()
    for r in J.tolist():
        s = (r[0] * v[0] + r[2] * v[2]) + (r[1] * v[1] + r[3] * v[3])
        y.append((0.0 + s) + fma(r[4], v[4], r[5] * v[5]))
    return np.array(y)


def gemm3_matches(cases: int = 200) -> bool:
    """True if numpy's 3x3 ``A @ B`` rounds as `gemm3`'s documented order on random cases."""
    rng = np.random.default_rng(0)
    for _ in range(cases):
        A, B = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
        if _gemm3(A, B).tobytes() != (A @ B).tobytes():
            return False
    return True


def gemv6_matches(cases: int = 200) -> bool:
    """True if numpy's 6x6 ``J.dot(x)`` rounds as gemv6's documented order on random cases."""
    rng = np.random.default_rng(1)
    for _ in range(cases):
        J, x = rng.normal(size=(6, 6)), rng.normal(size=6)
        if _gemv6(J, x).tobytes() != J.dot(x).tobytes():
            return False
    return True


def dot3_matches(cases: int = 2000) -> bool:
    """True if numpy's 3-vector ``x @ y`` sums left to right, ((x0 y0 + x1 y1) + x2 y2).

    That order is what `dot3` of cell/include/lfc/blas_order.hpp writes out; numpy's dot may
    take an FMA (SIMD) kernel that rounds once less on some CPUs.
    """
    rng = np.random.default_rng(0)
    for _ in range(cases):
        x, y = rng.normal(size=3), rng.normal(size=3)
        ref = ((0.0 + x[0] * y[0]) + x[1] * y[1]) + x[2] * y[2]
        if np.float64(ref).tobytes() != np.float64(x @ y).tobytes():
            return False
    return True
