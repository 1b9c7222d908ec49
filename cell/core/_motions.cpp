// The analytic obstacle motions of cell.core.obstacles, every moving obstacle of a World in
// one call (plant_sim/core/world.py queries them every 1 ms tick).
//
// motion_states(table, t_s) evaluates the motion table of `cell.core.obstacles.motion_row`
// (one row of MOTION_COLS numbers per moving obstacle: column 0 the kind, 1-9 the constant
// rotation R0 = R(rpy_rad), row major, then the kind's parameters) at t_s and returns a fresh
// (m, STATE_COLS) array: per obstacle p (0-2), R (3-11, row major), v, ω, a, α (12-23, world
// frame) and the 4x4 pose (24-39, row major). Each kind is the `state` of its class, in the
// same order of operations:
//
//   Linear      p = p0 + v τ (τ = t, or the triangle wave of period T: out for T/2, back),
//               v = ±v0, a = 0
//   Circular    θ = φ + w t, u = cos θ e1 + sin θ e2, p = c + ρ u, v = ρ w (cos θ e2 −
//               sin θ e1), a = −ρ w² u; co-rotating: R = Rot(n, w t) R0, ω = w n
//   CableSwing  θ = A sin(w t + φ), R = Rot(h, θ) Rot(z, s t) R0, h = d × e_z,
//               p = pivot − L Rot(h, θ) e_z, v = θ' h × r, a = θ'' h × r + θ'² h × (h × r),
//               ω = θ' h + s Rot(h, θ) e_z, α = θ'' h + s θ' h × Rot(h, θ) e_z
//   Falling     p = p0 + v0 τ + g τ²/2, v = v0 + g τ, a = g = (0, 0, −g) (τ = t or t mod T)
//
// with Rot(k, θ) Rodrigues' formula and t mod T Python's (the sign of T). The Python classes
// are the oracle (test/test_world.py, with finite differences of the pose for the twist and
// acceleration). Replaces a numba kernel (same arithmetic: the same numbers); ~1 us for the
// five moving obstacles of bench/bench_plant.py.
//
// noisy_poses(T0, d, sigma_p, sigma_r) is the obstacle camera's noise on those poses
// (plant_sim/core/camera.py): per pose k, p + σ_p n_p and Exp([σ_r n_r]×) R from the frame's
// standard normal draws d[k] = (n_p, n_r). Exp is Rodrigues (the identity for |σ_r n_r| <
// 1e-12); the product Exp R is numpy's 3x3 gemm in OpenBLAS's order (lfc/blas_order.hpp),
// so the poses have the bits of the camera's former numpy code (test/test_camera.py).

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <cmath>
#include <initializer_list>
#include <stdexcept>
#include <string>

#include "lfc/blas_order.hpp"
#include "lfc/rodrigues.hpp"

namespace py = pybind11;

namespace {

// The kinds of column 0 (cell.core.obstacles.MOTION_LINEAR ...), the length of a row of the
// table and of a row of the result.
constexpr double kLinear = 1.0, kCircular = 2.0, kCableSwing = 3.0, kFalling = 4.0;
constexpr py::ssize_t kMotionCols = 28, kStateCols = 40;

// Python's float t % T: the remainder with the sign of T (a zero one too).
double py_mod(double t, double T) {
  double r = std::fmod(t, T);
  if (r != 0.0) {
    if ((T < 0.0) != (r < 0.0)) r += T;
  } else {
    r = std::copysign(0.0, T);
  }
  return r;
}

using lfc::rodrigues;  // Rot(k, θ)

// out[0:9] = a b of row-major 3x3 a, b.
void rot_mul(const double* a, const double* b, double* out) {
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      out[3 * i + j] = a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j];
}

// Linear: start 10-12, velocity 13-15, period 16 (<= 0: none).
void linear(const double* row, double t, double* o) {
  const double period = row[16];
  double tau = t, sign = 1.0;
  if (period > 0.0) {
    tau = py_mod(t, period);
    if (!(tau < 0.5 * period)) {
      tau = period - tau;
      sign = -1.0;
    }
  }
  for (int i = 0; i < 3; ++i) {
    o[i] = row[10 + i] + row[13 + i] * tau;
    o[12 + i] = sign * row[13 + i];
  }
  for (int i = 0; i < 9; ++i) o[3 + i] = row[1 + i];
}

// Circular: centre 10-12, e1 13-15, e2 16-18, normal 19-21, radius 22, rate 23, phase 24,
// co_rotate 25 (> 0: on).
void circular(const double* row, double t, double* o) {
  const double w = row[23], th = row[24] + w * t, c = std::cos(th), s = std::sin(th);
  const double rho = row[22];
  for (int i = 0; i < 3; ++i) {
    const double e1 = row[13 + i], e2 = row[16 + i], u = c * e1 + s * e2;
    o[i] = row[10 + i] + rho * u;
    o[12 + i] = rho * w * (c * e2 - s * e1);
    o[18 + i] = -rho * w * w * u;
  }
  if (row[25] > 0.0) {
    double rot[9];
    rodrigues(row[19], row[20], row[21], w * t, rot);
    rot_mul(rot, row + 1, o + 3);
    for (int i = 0; i < 3; ++i) o[15 + i] = w * row[19 + i];
  } else {
    for (int i = 0; i < 9; ++i) o[3 + i] = row[1 + i];
  }
}

// CableSwing: pivot 10-12, length 13, amplitude 14, omega 15, direction (x, y) 16-17, spin
// rate 18, phase 19.
void cable_swing(const double* row, double t, double* o) {
  const double w = row[15], arg = w * t + row[19], amp = row[14];
  const double th = amp * std::sin(arg), thd = amp * w * std::cos(arg), thdd = -w * w * th;
  const double h0 = row[17], h1 = -row[16], h2 = 0.0;  // h = d × e_z
  double sw[9], spun[9];
  rodrigues(h0, h1, h2, th, sw);
  const double spin = row[18], phi = spin * t, cz = std::cos(phi), sz = std::sin(phi);
  // R_swing Rot(z, phi), then R0
  for (int i = 0; i < 3; ++i) {
    const double a0 = sw[3 * i], a1 = sw[3 * i + 1], a2 = sw[3 * i + 2];
    spun[3 * i] = a0 * cz + a1 * sz + a2 * 0.0;
    spun[3 * i + 1] = a0 * -sz + a1 * cz + a2 * 0.0;
    spun[3 * i + 2] = a0 * 0.0 + a1 * 0.0 + a2 * 1.0;
  }
  rot_mul(spun, row + 1, o + 3);
  const double ax0 = sw[2], ax1 = sw[5], ax2 = sw[8];  // R_swing e_z
  const double L = row[13], r0 = -L * ax0, r1 = -L * ax1, r2 = -L * ax2;
  o[0] = row[10] + r0;
  o[1] = row[11] + r1;
  o[2] = row[12] + r2;
  const double hr0 = h1 * r2 - h2 * r1, hr1 = h2 * r0 - h0 * r2, hr2 = h0 * r1 - h1 * r0;
  const double hhr0 = h1 * hr2 - h2 * hr1, hhr1 = h2 * hr0 - h0 * hr2,
               hhr2 = h0 * hr1 - h1 * hr0;
  const double ha0 = h1 * ax2 - h2 * ax1, ha1 = h2 * ax0 - h0 * ax2, ha2 = h0 * ax1 - h1 * ax0;
  o[12] = thd * hr0;
  o[13] = thd * hr1;
  o[14] = thd * hr2;
  o[15] = thd * h0 + spin * ax0;
  o[16] = thd * h1 + spin * ax1;
  o[17] = thd * h2 + spin * ax2;
  o[18] = thdd * hr0 + thd * thd * hhr0;
  o[19] = thdd * hr1 + thd * thd * hhr1;
  o[20] = thdd * hr2 + thd * thd * hhr2;
  o[21] = thdd * h0 + spin * thd * ha0;
  o[22] = thdd * h1 + spin * thd * ha1;
  o[23] = thdd * h2 + spin * thd * ha2;
}

// Falling: start 10-12, velocity 13-15, gravity 16, period 17 (<= 0: none).
void falling(const double* row, double t, double* o) {
  const double period = row[17];
  const double tau = period <= 0.0 ? t : py_mod(t, period);
  const double g2 = -row[16];
  for (int i = 0; i < 3; ++i) {
    const double g = i == 2 ? g2 : 0.0;
    o[i] = row[10 + i] + row[13 + i] * tau + 0.5 * g * tau * tau;
    o[12 + i] = row[13 + i] + g * tau;
    o[18 + i] = g;
  }
  for (int i = 0; i < 9; ++i) o[3 + i] = row[1 + i];
}

py::array_t<double> motion_states(const py::handle& table_in, double t) {
  using api = py::detail::npy_api;
  const auto& np = api::get();
  auto* ap = np.PyArray_Check_(table_in.ptr()) ? py::detail::array_proxy(table_in.ptr())
                                               : nullptr;
  if (!ap || ap->nd != 2 || ap->dimensions[1] != kMotionCols ||
      py::detail::array_descriptor_proxy(ap->descr)->type_num != api::NPY_DOUBLE_ ||
      !(ap->flags & api::NPY_ARRAY_C_CONTIGUOUS_))
    throw std::invalid_argument("table must be a C-contiguous float64 array of shape (m, " +
                                std::to_string(kMotionCols) + "), got " +
                                py::repr(table_in).cast<std::string>());
  if (!std::isfinite(t))
    throw std::invalid_argument("t_s must be finite, got " +
                                py::repr(py::float_(t)).cast<std::string>());
  const py::ssize_t m = ap->dimensions[0];
  const double* table = reinterpret_cast<const double*>(ap->data);
  py::array_t<double> out({m, kStateCols});
  double* res = out.mutable_data();
  for (py::ssize_t j = 0; j < m; ++j) {
    const double* row = table + j * kMotionCols;
    double* o = res + j * kStateCols;
    for (py::ssize_t k = 0; k < kStateCols; ++k) o[k] = 0.0;
    const double kind = row[0];
    if (kind == kLinear) {
      linear(row, t, o);
    } else if (kind == kCircular) {
      circular(row, t, o);
    } else if (kind == kCableSwing) {
      cable_swing(row, t, o);
    } else if (kind == kFalling) {
      falling(row, t, o);
    } else {
      throw std::invalid_argument("table[" + std::to_string(j) + ", 0] must be a motion kind "
                                  "(1 linear, 2 circular, 3 cable swing, 4 falling), got " +
                                  py::repr(py::float_(kind)).cast<std::string>());
    }
    // the 4x4 pose [R p; 0 0 0 1]
    for (int i = 0; i < 3; ++i) {
      for (int k = 0; k < 3; ++k) o[24 + 4 * i + k] = o[3 + 3 * i + k];
      o[27 + 4 * i] = o[i];
    }
    o[39] = 1.0;
  }
  return out;
}

// The data of a C-contiguous float64 array of shape `shape` (-1: any length; its first
// length into *n0), else ValueError naming it.
const double* array_in(const py::handle& a, std::initializer_list<py::ssize_t> shape,
                       const char* what, py::ssize_t* n0) {
  using api = py::detail::npy_api;
  auto* ap = api::get().PyArray_Check_(a.ptr()) ? py::detail::array_proxy(a.ptr()) : nullptr;
  bool ok = ap && ap->nd == static_cast<int>(shape.size()) &&
            py::detail::array_descriptor_proxy(ap->descr)->type_num == api::NPY_DOUBLE_ &&
            (ap->flags & api::NPY_ARRAY_C_CONTIGUOUS_);
  int k = 0;
  for (py::ssize_t n : shape) {
    if (ok && n >= 0 && ap->dimensions[k] != n) ok = false;
    ++k;
  }
  if (!ok) {
    std::string dims;
    for (py::ssize_t n : shape)
      dims += (dims.empty() ? "" : ", ") + (n < 0 ? std::string("n") : std::to_string(n));
    throw std::invalid_argument(std::string(what) + " must be a C-contiguous float64 array of "
                                "shape (" + dims + "), got " + py::repr(a).cast<std::string>());
  }
  *n0 = ap->dimensions[0];
  return reinterpret_cast<const double*>(ap->data);
}

py::array_t<double> noisy_poses(const py::handle& poses_in, const py::handle& draws_in,
                                double sigma_p, double sigma_r) {
  py::ssize_t n = 0, nd = 0;
  const double* T0 = array_in(poses_in, {-1, 4, 4}, "poses", &n);
  const double* d = array_in(draws_in, {-1, 6}, "draws", &nd);
  if (nd != n)
    throw std::invalid_argument("draws must have one row per pose (" + std::to_string(n) +
                                "), got " + std::to_string(nd));
  py::array_t<double> out({n, py::ssize_t(4), py::ssize_t(4)});
  double* res = out.mutable_data();
  double E[9], R[9], ER[9];
  for (py::ssize_t k = 0; k < n; ++k) {
    const double* T = T0 + 16 * k;
    const double* dk = d + 6 * k;
    double* o = res + 16 * k;
    for (int i = 0; i < 16; ++i) o[i] = T[i];
    for (int i = 0; i < 3; ++i) o[4 * i + 3] = T[4 * i + 3] + dk[i] * sigma_p;
    if (!(sigma_r > 0.0)) continue;
    const double w0 = dk[3] * sigma_r, w1 = dk[4] * sigma_r, w2 = dk[5] * sigma_r;
    const double th = std::sqrt(w0 * w0 + w1 * w1 + w2 * w2);
    if (th < 1e-12) {
      for (int i = 0; i < 9; ++i) E[i] = i % 4 == 0 ? 1.0 : 0.0;
    } else {
      rodrigues(w0 / th, w1 / th, w2 / th, th, E);
    }
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) R[3 * i + j] = T[4 * i + j];
    lfc::gemm3(E, R, ER);
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) o[4 * i + j] = ER[3 * i + j];
  }
  return out;
}

}  // namespace

PYBIND11_MODULE(_motions, m) {
  m.doc() = "The analytic obstacle motions of cell.core.obstacles at one time, every moving "
            "obstacle in one call, and the camera's noise on their poses (see "
            "cell/core/_motions.cpp).";
  m.attr("LINEAR") = kLinear;
  m.attr("CIRCULAR") = kCircular;
  m.attr("CABLE_SWING") = kCableSwing;
  m.attr("FALLING") = kFalling;
  m.attr("MOTION_COLS") = kMotionCols;
  m.attr("STATE_COLS") = kStateCols;
  m.def("motion_states", &motion_states, py::arg("table"), py::arg("t_s"),
        "States of the motions of `table` (rows of cell.core.obstacles.motion_row) at t_s [s]: "
        "a fresh (m, STATE_COLS) array, rows p, R (row major), v, ω, a, α, the 4x4 pose.");
  m.def("noisy_poses", &noisy_poses, py::arg("poses"), py::arg("draws"), py::arg("sigma_p"),
        py::arg("sigma_r"),
        "The camera's noise on the (n, 4, 4) poses from the (n, 6) standard normal draws: a "
        "fresh (n, 4, 4) array, p + σ_p n_p and Exp([σ_r n_r]×) R (see _motions.cpp).");
}
