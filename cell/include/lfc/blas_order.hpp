// numpy's small products as this machine's OpenBLAS sums them, written out: the compiled
// paths (leader_sim/core/_paths.cpp) and the camera noise (cell/core/_motions.cpp) give the
// bits of the numpy code they replaced (their oracles in test/ compare bit for bit where
// test/blas_order.py finds numpy rounding so, within rounding elsewhere).
//
// With OpenBLAS's Haswell kernels (also Zen's) numpy's 3x3 products are fused multiply-adds
// summed from +0:
//   gemm (A.dot(B), A @ B)  C_ij = 0 + fma(a_i2, b_2j, fma(a_i1, b_1j, a_i0 b_0j))
//   gemv (A.dot(x), A @ x, the m = 3 tail of dgemv_t)
//                           y_i  = 0 + fma(a_i2, x_2, fma(a_i0, x_0, a_i1 x_1))
//   ddot (x @ y)            ((0 + x_0 y_0) + x_1 y_1) + x_2 y_2
// A BLAS with other kernels rounds some products differently in the last bit, as numpy
// itself does there. Needs -ffp-contract=off (setup.py): no fma but these explicit ones.
// Matrices are row major, 9 doubles.
#pragma once

#include <cmath>

namespace lfc {

// C = A B of row-major 3x3 A, B (C must not alias A or B).
inline void gemm3(const double* A, const double* B, double* C) {
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      C[3 * i + j] = 0.0 + std::fma(A[3 * i + 2], B[6 + j],
                                    std::fma(A[3 * i + 1], B[3 + j], A[3 * i] * B[j]));
}

// y = A x of a row-major 3x3 A and x = (x0, x1, x2).
inline void gemv3(const double* A, double x0, double x1, double x2, double* y) {
  for (int i = 0; i < 3; ++i)
    y[i] = 0.0 + std::fma(A[3 * i + 2], x2, std::fma(A[3 * i], x0, A[3 * i + 1] * x1));
}

// x @ y of two 3-vectors.
inline double dot3(const double* x, const double* y) {
  return ((0.0 + x[0] * y[0]) + x[1] * y[1]) + x[2] * y[2];
}

}  // namespace lfc
