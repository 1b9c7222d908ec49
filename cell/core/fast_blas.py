"""Arithmetic building blocks shared by the numba kernels (one copy of each formula).

- :func:`rodrigues`: the rotation about a unit axis, as the Python path code computed it
  (the kernels that replaced it give the same bits);
- :func:`fma`: a fused multiply-add (one rounding), ``llvm.fma``: what OpenBLAS's kernels
  compute, so a kernel can repeat a BLAS product bit for bit;
- :func:`gemm3`: ``A.dot(B)`` of 3x3 matrices summed as this machine's OpenBLAS kernel sums
  it (measured bitwise on 100k random cases, zeros and signs of zero included; another
  CPU's OpenBLAS kernel may sum in another order, see test/test_paths.py).
"""

from __future__ import annotations

import math

from cell.core import numba_cache  # noqa: F401 (first: drops stale kernel caches)
from llvmlite import ir
import numba
from numba import types
from numba.extending import intrinsic


@intrinsic
def fma(typingctx, a, b, c):
    """Fused multiply-add a * b + c (one rounding): llvm.fma, as the BLAS kernels compute."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        dbl = ir.DoubleType()
        fn = builder.module.declare_intrinsic('llvm.fma', [dbl],
                                              ir.FunctionType(dbl, [dbl, dbl, dbl]))
        return builder.call(fn, args)

    return sig, codegen


@numba.njit(cache=True, error_model='numpy', nogil=True, inline='always')
def gemm3(A, B, out):  # pragma: no cover (compiled)
    """A.dot(B) of 3x3 A, B into out, as numpy's BLAS call sums it (out must not alias)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = 0.0 + fma(A[i, 2], B[2, j], fma(A[i, 1], B[1, j], A[i, 0] * B[0, j]))


@numba.njit(cache=True, error_model='numpy', nogil=True, inline='always')
def rodrigues(x, y, z, angle):  # pragma: no cover (compiled)
    """Rotation by `angle` about the unit axis (x, y, z): its 9 entries, row major."""
    s = math.sin(angle)
    c = math.cos(angle)
    t = 1.0 - c
    return (c + t * x * x, t * x * y - s * z, t * x * z + s * y,
            t * x * y + s * z, c + t * y * y, t * y * z - s * x,
            t * x * z - s * y, t * y * z + s * x, c + t * z * z)
