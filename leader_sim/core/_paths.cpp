// The leader's operator paths (leader_sim/core/paths.py) in C++: a path's state at t in one
// call, the twist teleop's integration in one call per state.
//
// A path is a position profile p(τ) and a rotation chain R(τ) with their τ-derivatives, in a
// warped time τ(t) that starts the motion from rest (paths.py module docstring):
//
//   τ(t) = t/2 − T_r/(2π) sin(π t/T_r) for 0 < t < T_r, τ = t − T_r/2 after, 0 before 0
//   v = p' τ',  a = p'' τ'² + p' τ'',  ω = w τ',  α = w' τ'² + w τ''            (path_state)
//
// Profiles (paths.Sinusoids, Segment, Arc):
//   sinusoids  p = c + Σ_j A_j sin(ω_j τ + φ_j)
//   segment    p = p_0 + s(τ) (p_1 − p_0), s the minimum jerk 10x³ − 15x⁴ + 6x⁵ (x = τ/T,
//              held outside [0, 1]) or back and forth (1 − cos(π τ/T))/2, plus an optional
//              sinusoids profile (the corner path's oscillation, thesis 6.10's free axis)
//   arc        p = pivot + Rot(a, φ(τ)) (r_0 + ρ(τ) u_0):
//              p' = φ' a × r + Rot ρ' u_0,
//              p'' = φ'' a × r + φ'² a × (a × r) + 2 φ' a × (Rot ρ' u_0) + Rot ρ'' u_0
// with scalar sines θ(τ) = θ_0 + Σ_j a_j sin(ω_j τ + φ_j) (paths.ScalarSines).
// Rotation chain (paths.RotationChain): R = F_0 Exp(a_1 θ_1) C_1 Exp(a_2 θ_2) ..., per turn
// k with u_k = F_{k−1} a_k its world axis:  w' ← w' + (w × u_k) θ_k' + u_k θ_k'',
// w ← w + u_k θ_k',  F_k = F_{k−1} Exp(a_k θ_k).
// Twist teleop (paths.TwistTeleop), per sub-step dt with the clamped target twist (v_t, w_t):
//   v⁺ = v + clip(v_t − v, a_max dt),  p⁺ = p + (v + v⁺) dt/2 (then the workspace box clamp,
//   the outward velocity zeroed),  w⁺ = w + clip(w_t − w, α_max dt),
//   R⁺ = Exp(w_m dt) R with w_m = (w + w⁺)/2,  a = (v⁺ − v)/dt,  α = (w⁺ − w)/dt.
//
// Python packs each profile and chain once into a flat array (the layouts below, built by
// paths.py); this module reads it into the named structs and evaluates those. The arithmetic
// is that of the numpy/Python code these kernels replaced, operation for operation (the
// oracles: test/paths_reference.py and test/test_paths.py), so a state has the same bits:
// libm's sin, cos, sqrt and pow; the min-jerk (1 − x)² is pow(1 − x, 2.0) as Python's `**`
// computes it (the exponent read from the packed profile, so no compiler turns it into a
// product); numpy's 3x3 products in OpenBLAS's order (lfc/blas_order.hpp).
//
// Packed layouts (float64, 1-D):
//   profile  [kind, ...]: kSines [kind, sinusoids block]; kOnce / kBackAndForth [kind,
//            start (3), end (3), travel_s, 2.0, has extra (0/1), the extra's sinusoids
//            block if any]; kArc [kind, pivot (3), r0 (3), u0 (3), axis (3), angle sines
//            block, radial sines block]. A sinusoids block [centre (3), k, k x (A (3), ω,
//            φ)], a sines block [offset, m, m x (A, ω, φ)].
//   chain    [F_0 (9, row major), n, n factors], each [kTurn, axis (3), sines block] or
//            [kConstant, C (9, row major)].

#include <Eigen/Core>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <cmath>
#include <stdexcept>
#include <string>
#include <utility>
#include <variant>
#include <vector>

#include "lfc/blas_order.hpp"
#include "lfc/numpy_in.hpp"
#include "lfc/rodrigues.hpp"

namespace py = pybind11;

namespace {

using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix<double, 3, 3, Eigen::RowMajor>;

constexpr double kPi = 3.141592653589793;  // Python's math.pi
// the kinds of a packed profile and of a packed chain factor
constexpr double kSines = 0.0, kOnce = 1.0, kBackAndForth = 2.0, kArc = 3.0;
constexpr double kConstant = 0.0, kTurn = 1.0;

// -- numpy's products (lfc/blas_order.hpp) on the named types --------------------------------

Vec3 gemv3(const Mat3& A, const Vec3& x) {
  Vec3 y;
  lfc::gemv3(A.data(), x[0], x[1], x[2], y.data());
  return y;
}

Mat3 gemm3(const Mat3& A, const Mat3& B) {
  Mat3 C;
  lfc::gemm3(A.data(), B.data(), C.data());
  return C;
}

double norm3(const Vec3& x) { return std::sqrt(lfc::dot3(x.data(), x.data())); }

Mat3 exp_so3(const Vec3& unit_axis, double angle) {
  Mat3 R;
  lfc::rodrigues(unit_axis[0], unit_axis[1], unit_axis[2], angle, R.data());
  return R;
}

// a × b (cell.core.transforms.cross3)
Vec3 cross(const Vec3& a, const Vec3& b) {
  return Vec3(a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]);
}

// -- the named types ------------------------------------------------------------------------

// A value and its first two τ-derivatives.
struct Scalar3 {
  double value, d1, d2;
};
struct Vector3 {
  Vec3 value, d1, d2;
};

// One term a sin(ω τ + φ) (a scalar or a 3-vector amplitude).
template <class A>
struct SineTerm {
  A amplitude;
  double omega, phase;
};

// θ(τ) = offset + Σ_j a_j sin(ω_j τ + φ_j) (paths.ScalarSines).
struct ScalarSines {
  double offset = 0.0;
  std::vector<SineTerm<double>> terms;

  Scalar3 at(double tau) const {
    double th = offset, dth = 0.0, ddth = 0.0;
    for (const auto& t : terms) {
      const double A = t.amplitude, w = t.omega, x = w * tau + t.phase;
      const double s = std::sin(x), c = std::cos(x);
      th += A * s;
      dth += A * w * c;
      ddth -= A * w * w * s;
    }
    return {th, dth, ddth};
  }
};

// p(τ) = centre + Σ_j A_j sin(ω_j τ + φ_j), summed over j in order (paths.Sinusoids).
struct Sinusoids {
  Vec3 centre = Vec3::Zero();
  std::vector<SineTerm<Vec3>> terms;

  Vector3 at(double tau) const {
    if (terms.empty()) return {centre, Vec3::Zero(), Vec3::Zero()};  // at rest
    Vec3 p = Vec3::Zero(), dp = Vec3::Zero(), ddp = Vec3::Zero();
    for (const auto& t : terms) {
      const double w = t.omega, x = w * tau + t.phase, s = std::sin(x), c = std::cos(x);
      const double cw = c * w, sww = s * w * w;
      for (int i = 0; i < 3; ++i) {
        p[i] += s * t.amplitude[i];
        dp[i] += cw * t.amplitude[i];
        ddp[i] += sww * t.amplitude[i];
      }
    }
    return {centre + p, dp, -ddp};
  }
};

// start -> end over travel_s: minimum jerk once, or back and forth (paths.Segment).
struct Segment {
  Vec3 start, end;
  double travel_s = 1.0;
  double two = 2.0;  // the exponent of (1 − x)² (module comment)
  bool once = true;
  bool has_extra = false;
  Sinusoids extra;

  Vector3 at(double tau) const {
    const double T = travel_s;
    double s, ds, dds;
    if (once) {  // s(x) = 10x³ − 15x⁴ + 6x⁵
      const double x = tau / T;
      if (x <= 0.0) {
        s = ds = dds = 0.0;
      } else if (x >= 1.0) {
        s = 1.0;
        ds = dds = 0.0;
      } else {
        const double x2 = x * x;
        s = x2 * x * (10.0 - 15.0 * x + 6.0 * x2);
        ds = 30.0 * x2 * std::pow(1.0 - x, two);
        dds = 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x);
      }
      ds = ds / T;
      dds = dds / (T * T);
    } else {  // s = (1 − cos(π τ/T))/2
      const double w = kPi / T;
      s = 0.5 * (1.0 - std::cos(w * tau));
      ds = 0.5 * w * std::sin(w * tau);
      dds = 0.5 * w * w * std::cos(w * tau);
    }
    const Vec3 d = end - start;
    Vector3 out{start + s * d, ds * d, dds * d};
    if (has_extra) {
      const Vector3 e = extra.at(tau);
      out.value += e.value;
      out.d1 += e.d1;
      out.d2 += e.d2;
    }
    return out;
  }
};

// p = pivot + Rot(axis, φ(τ)) (r0 + ρ(τ) u0): a swing about `axis` (paths.Arc).
struct Arc {
  Vec3 pivot, r0, u0, axis;
  ScalarSines angle, radial;

  Vector3 at(double tau) const {
    const Scalar3 phi = angle.at(tau), rho = radial.at(tau);
    const Mat3 R = exp_so3(axis, phi.value);
    const Vec3 r = gemv3(R, r0 + rho.value * u0);  // the tool relative to the pivot
    const Vec3 rq1 = gemv3(R, rho.d1 * u0), rq2 = gemv3(R, rho.d2 * u0);
    const Vec3 axr = cross(axis, r), aaxr = cross(axis, axr), arq1 = cross(axis, rq1);
    const double dd = phi.d1 * phi.d1, td = 2.0 * phi.d1;
    Vector3 out;
    out.value = pivot + r;
    for (int i = 0; i < 3; ++i) {
      out.d1[i] = phi.d1 * axr[i] + rq1[i];
      out.d2[i] = phi.d2 * axr[i] + dd * aaxr[i] + td * arq1[i] + rq2[i];
    }
    return out;
  }
};

using Profile = std::variant<Sinusoids, Segment, Arc>;

Vector3 profile_at(const Profile& profile, double tau) {
  return std::visit([tau](const auto& p) { return p.at(tau); }, profile);
}

// The factor Exp(axis θ(τ)) (a turn) or a constant rotation of a chain.
struct ChainFactor {
  bool turn = false;
  Vec3 axis = Vec3::Zero();  // unit, in the frame built so far
  ScalarSines theta;
  Mat3 constant = Mat3::Identity();
};

// R(τ), its world angular velocity w and w' per unit τ.
struct Rotation3 {
  Mat3 R;
  Vec3 w, dw;
};

// R(τ) = F_0 times the factors, in order (paths.RotationChain).
struct RotationChain {
  Mat3 leading = Mat3::Identity();  // F_0, the product of the leading constant factors
  std::vector<ChainFactor> factors;

  Rotation3 at(double tau) const {
    Mat3 F = leading;
    Vec3 w = Vec3::Zero(), dw = Vec3::Zero();
    for (const auto& f : factors) {
      if (f.turn) {
        const Scalar3 th = f.theta.at(tau);
        const Vec3 u = gemv3(F, f.axis);
        const Vec3 c = cross(w, u);
        for (int i = 0; i < 3; ++i) {
          dw[i] = dw[i] + c[i] * th.d1 + u[i] * th.d2;
          w[i] = w[i] + u[i] * th.d1;
        }
        F = gemm3(F, exp_so3(f.axis, th.value));
      } else {
        F = gemm3(F, f.constant);
      }
    }
    return {F, w, dw};
  }
};

// -- reading the packed layouts -------------------------------------------------------------

// A packed array read front to back; errors name the array and the field.
class Packed {
 public:
  Packed(const py::handle& a, const char* what) : what_(what) {
    auto arr = py::array_t<double, py::array::c_style | py::array::forcecast>::ensure(a);
    if (!arr || arr.ndim() != 1) {
      PyErr_Clear();
      throw std::invalid_argument(what_ + " must be a 1-D array of numbers, got " +
                                  py::repr(a).cast<std::string>());
    }
    keep_ = arr;
    data_ = arr.data();
    size_ = arr.shape(0);
  }

  double next(const char* field) {
    if (pos_ >= size_)
      throw std::invalid_argument(what_ + " ends before its " + field + " (" +
                                  std::to_string(size_) + " numbers)");
    const double x = data_[pos_++];
    if (!std::isfinite(x))
      throw std::invalid_argument(what_ + "[" + std::to_string(pos_ - 1) + "] (" + field +
                                  ") must be finite, got " + std::to_string(x));
    return x;
  }

  Vec3 vec3(const char* field) {
    Vec3 v;
    for (int i = 0; i < 3; ++i) v[i] = next(field);
    return v;
  }

  Mat3 mat3(const char* field) {
    Mat3 m;
    for (int i = 0; i < 9; ++i) m.data()[i] = next(field);
    return m;
  }

  int count(const char* field) {
    const double x = next(field);
    if (!(x >= 0.0 && x == std::floor(x) && x < 1e6))
      throw std::invalid_argument(what_ + "[" + std::to_string(pos_ - 1) + "] (" + field +
                                  ") must be a count, got " + std::to_string(x));
    return static_cast<int>(x);
  }

  [[noreturn]] void bad(const char* field, double x) const {
    throw std::invalid_argument(what_ + "[" + std::to_string(pos_ - 1) + "] (" + field +
                                ") is not a known kind, got " + std::to_string(x));
  }

  void finish() const {
    if (pos_ != size_)
      throw std::invalid_argument(what_ + " has " + std::to_string(size_ - pos_) +
                                  " numbers after its layout's end (" +
                                  std::to_string(size_) + " numbers)");
  }

 private:
  std::string what_;
  py::object keep_;
  const double* data_ = nullptr;
  py::ssize_t size_ = 0, pos_ = 0;
};

ScalarSines read_sines(Packed& in) {
  ScalarSines s;
  s.offset = in.next("sines offset");
  const int m = in.count("sines count");
  for (int j = 0; j < m; ++j) {
    SineTerm<double> t;
    t.amplitude = in.next("sine amplitude");
    t.omega = in.next("sine omega");
    t.phase = in.next("sine phase");
    s.terms.push_back(t);
  }
  return s;
}

Sinusoids read_sinusoids(Packed& in) {
  Sinusoids s;
  s.centre = in.vec3("sinusoids centre");
  const int k = in.count("sinusoids count");
  for (int j = 0; j < k; ++j) {
    SineTerm<Vec3> t;
    t.amplitude = in.vec3("sinusoid amplitude");
    t.omega = in.next("sinusoid omega");
    t.phase = in.next("sinusoid phase");
    s.terms.push_back(t);
  }
  return s;
}

Profile read_profile(const py::handle& a) {
  Packed in(a, "profile");
  const double kind = in.next("kind");
  Profile out;
  if (kind == kSines) {
    out = read_sinusoids(in);
  } else if (kind == kOnce || kind == kBackAndForth) {
    Segment g;
    g.once = kind == kOnce;
    g.start = in.vec3("start");
    g.end = in.vec3("end");
    g.travel_s = in.next("travel_s");
    g.two = in.next("exponent 2.0");
    g.has_extra = in.next("has extra") > 0.0;
    if (g.has_extra) g.extra = read_sinusoids(in);
    out = std::move(g);
  } else if (kind == kArc) {
    Arc c;
    c.pivot = in.vec3("pivot");
    c.r0 = in.vec3("r0");
    c.u0 = in.vec3("u0");
    c.axis = in.vec3("axis");
    c.angle = read_sines(in);
    c.radial = read_sines(in);
    out = std::move(c);
  } else {
    in.bad("kind", kind);
  }
  in.finish();
  return out;
}

RotationChain read_chain(const py::handle& a) {
  Packed in(a, "chain");
  RotationChain c;
  c.leading = in.mat3("F_0");
  const int n = in.count("factor count");
  for (int k = 0; k < n; ++k) {
    ChainFactor f;
    const double kind = in.next("factor kind");
    if (kind == kTurn) {
      f.turn = true;
      f.axis = in.vec3("turn axis");
      f.theta = read_sines(in);
    } else if (kind == kConstant) {
      f.constant = in.mat3("constant rotation");
    } else {
      in.bad("factor kind", kind);
    }
    c.factors.push_back(std::move(f));
  }
  in.finish();
  return c;
}

// -- results as numpy rows ------------------------------------------------------------------

// A ToolState's rows (cell.core.sync_reference): p, R (3 rows), v, ω, a, α.
struct ToolRows {
  Vec3 p = Vec3::Zero();
  Mat3 R = Mat3::Identity();
  Vec3 v = Vec3::Zero(), w = Vec3::Zero(), a = Vec3::Zero(), alpha = Vec3::Zero();
};

void put_row(double* o, const Vec3& x) {
  for (int i = 0; i < 3; ++i) o[i] = x[i];
}

py::array_t<double> rows_array(const ToolRows& s) {
  py::array_t<double> out({8, 3});
  double* o = out.mutable_data();
  put_row(o, s.p);
  for (int i = 0; i < 9; ++i) o[3 + i] = s.R.data()[i];
  put_row(o + 12, s.v);
  put_row(o + 15, s.w);
  put_row(o + 18, s.a);
  put_row(o + 21, s.alpha);
  return out;
}

// -- the path: warp, profile, chain ---------------------------------------------------------

// τ(t), τ'(t), τ''(t) of the start ramp over T [s] (module comment).
Scalar3 warp(double T, double t) {
  if (t <= 0.0) return {0.0, 0.0, 0.0};
  if (T <= 0.0) return {t, 1.0, 0.0};
  if (t >= T) return {t - 0.5 * T, 1.0, 0.0};
  const double x = kPi * t / T;
  return {0.5 * t - T / (2.0 * kPi) * std::sin(x), 0.5 * (1.0 - std::cos(x)),
          0.5 * kPi / T * std::sin(x)};
}

// A ToolPath: profile, chain and ramp, read once.
class Path {
 public:
  Path(const py::handle& profile, const py::handle& chain, double ramp_s)
      : profile_(read_profile(profile)), chain_(read_chain(chain)), ramp_s_(ramp_s) {
    if (!std::isfinite(ramp_s))
      throw std::invalid_argument("ramp_s must be finite, got " + std::to_string(ramp_s));
  }

  // The ToolState at t [s]: v = p' τ', ω = w τ', a = p'' τ'² + p' τ'', α = w' τ'² + w τ''.
  ToolRows state(double t) const {
    const Scalar3 tau = warp(ramp_s_, t);
    const Vector3 p = profile_at(profile_, tau.value);
    const Rotation3 r = chain_.at(tau.value);
    const double d11 = tau.d1 * tau.d1;
    ToolRows s;
    s.p = p.value;
    s.R = r.R;
    for (int i = 0; i < 3; ++i) {
      s.a[i] = p.d2[i] * d11 + p.d1[i] * tau.d2;
      s.v[i] = p.d1[i] * tau.d1;
      s.alpha[i] = r.dw[i] * d11 + r.w[i] * tau.d2;
      s.w[i] = r.w[i] * tau.d1;
    }
    return s;
  }

 private:
  Profile profile_;
  RotationChain chain_;
  double ramp_s_;
};

// -- the twist teleop -----------------------------------------------------------------------

// leader_sim.core.config.TeleopConfig
struct TeleopLimits {
  double timeout_s, max_linear_mps, max_angular_radps, max_linear_accel_mps2,
      max_angular_accel_radps2, substep_s;
  Vec3 workspace_min_m, workspace_max_m;
};

// The twist command in force (none before the first).
struct TwistCommand {
  bool in_force = false;
  double stamp_s = 0.0;
  bool tool_frame = false;
  Vec3 linear = Vec3::Zero(), angular = Vec3::Zero();
};

// Scale x down to norm `limit` if it is longer.
void clip_norm(Vec3& x, double limit) {
  const double n = norm3(x);
  if (n > limit) {
    const double k = limit / n;
    for (int i = 0; i < 3; ++i) x[i] = x[i] * k;
  }
}

class Teleop {
 public:
  Teleop(const py::handle& initial_pose, const TeleopLimits& limits, double t0_s)
      : lim_(limits), t_s_(t0_s) {
    py::object keep;
    const double* T = lfc::converted_data(initial_pose, 4, 4, keep);
    if (!T)
      throw std::invalid_argument("initial_pose must be a 4x4 pose, got " +
                                  py::repr(initial_pose).cast<std::string>());
    for (int i = 0; i < 3; ++i) {
      s_.p[i] = T[4 * i + 3];
      for (int j = 0; j < 3; ++j) s_.R(i, j) = T[4 * i + j];
    }
    if (!(limits.substep_s > 0.0))
      throw std::invalid_argument("substep_s must be > 0, got " +
                                  std::to_string(limits.substep_s));
  }

  void command(double stamp_s, const py::handle& linear, const py::handle& angular,
               bool tool_frame) {
    py::object k1, k2;
    const double* lin = lfc::vector_in(linear, 3, "linear", k1);
    const double* ang = lfc::vector_in(angular, 3, "angular", k2);
    cmd_ = {true, stamp_s, tool_frame, Vec3(lin[0], lin[1], lin[2]),
            Vec3(ang[0], ang[1], ang[2])};
  }

  // Integrate from t_s() up to t_s [s] in sub-steps of at most substep_s (the last shorter).
  const ToolRows& advance(double t_s) {
    const double h = lim_.substep_s;
    while (t_s - t_s_ > 1e-12) {
      const double left = t_s - t_s_, dt = left < h ? left : h;
      step(dt);
      t_s_ += dt;
    }
    return s_;
  }

  double t_s() const { return t_s_; }
  long timeouts() const { return timeouts_; }

 private:
  // One sub-step over [t_s_, t_s_ + dt] (module comment).
  void step(double dt) {
    Vec3 v_t = Vec3::Zero(), w_t = Vec3::Zero();  // the target twist
    if (!cmd_.in_force || t_s_ - cmd_.stamp_s > lim_.timeout_s) {  // none, or timed out
      if (!timed_out_ && cmd_.in_force) ++timeouts_;
      timed_out_ = true;
    } else {
      timed_out_ = false;
      if (cmd_.tool_frame) {
        v_t = gemv3(s_.R, cmd_.linear);
        w_t = gemv3(s_.R, cmd_.angular);
      } else {
        v_t = cmd_.linear;
        w_t = cmd_.angular;
      }
      clip_norm(v_t, lim_.max_linear_mps);
      clip_norm(w_t, lim_.max_angular_radps);
    }
    Vec3 dv = v_t - s_.v, dw = w_t - s_.w;
    clip_norm(dv, lim_.max_linear_accel_mps2 * dt);
    clip_norm(dw, lim_.max_angular_accel_radps2 * dt);
    Vec3 v_new, w_new, p_new, w_mid;
    for (int i = 0; i < 3; ++i) {
      v_new[i] = s_.v[i] + dv[i];
      w_new[i] = s_.w[i] + dw[i];
      p_new[i] = s_.p[i] + 0.5 * (s_.v[i] + v_new[i]) * dt;
      double c = p_new[i];  // the workspace box (np.clip)
      if (c < lim_.workspace_min_m[i]) c = lim_.workspace_min_m[i];
      if (c > lim_.workspace_max_m[i]) c = lim_.workspace_max_m[i];
      if (c != p_new[i]) {  // clamped: the outward velocity zeroed
        v_new[i] = 0.0;
        p_new[i] = c;
      }
      w_mid[i] = 0.5 * (s_.w[i] + w_new[i]);
    }
    const double n = norm3(w_mid);
    if (n > 0.0) {
      const Vec3 axis(w_mid[0] / n, w_mid[1] / n, w_mid[2] / n);
      s_.R = gemm3(exp_so3(axis, n * dt), s_.R);
    }
    for (int i = 0; i < 3; ++i) {
      s_.a[i] = (v_new[i] - s_.v[i]) / dt;
      s_.alpha[i] = (w_new[i] - s_.w[i]) / dt;
    }
    s_.p = p_new;
    s_.v = v_new;
    s_.w = w_new;
  }

  ToolRows s_;
  TeleopLimits lim_;
  TwistCommand cmd_;
  double t_s_;
  bool timed_out_ = true;
  long timeouts_ = 0;
};

Vec3 vec3_in(const py::handle& a, const char* what) {
  py::object keep;
  const double* p = lfc::vector_in(a, 3, what, keep);
  return Vec3(p[0], p[1], p[2]);
}

py::array_t<double> profile_rows(const Vector3& p) {
  py::array_t<double> out({3, 3});
  double* o = out.mutable_data();
  put_row(o, p.value);
  put_row(o + 3, p.d1);
  put_row(o + 6, p.d2);
  return out;
}

py::array_t<double> chain_rows(const Rotation3& r) {
  py::array_t<double> out({5, 3});
  double* o = out.mutable_data();
  for (int i = 0; i < 9; ++i) o[i] = r.R.data()[i];
  put_row(o + 9, r.w);
  put_row(o + 12, r.dw);
  return out;
}

}  // namespace

PYBIND11_MODULE(_paths, m) {
  m.doc() = "The leader's operator paths and twist teleop (see leader_sim/core/_paths.cpp).";
  m.attr("PROFILE_SINES") = kSines;
  m.attr("PROFILE_ONCE") = kOnce;
  m.attr("PROFILE_BACK_AND_FORTH") = kBackAndForth;
  m.attr("PROFILE_ARC") = kArc;
  m.attr("CHAIN_CONSTANT") = kConstant;
  m.attr("CHAIN_TURN") = kTurn;
  m.def(
      "profile",
      [](const py::handle& packed, double tau) {
        return profile_rows(profile_at(read_profile(packed), tau));
      },
      py::arg("packed"), py::arg("tau"),
      "Rows p, p', p'' (a fresh (3, 3) array) of a packed profile at τ.");
  m.def(
      "chain",
      [](const py::handle& packed, double tau) { return chain_rows(read_chain(packed).at(tau)); },
      py::arg("packed"), py::arg("tau"),
      "Rows R (0-2), w, w' (a fresh (5, 3) array) of a packed rotation chain at τ.");
  py::class_<Path>(m, "Path", "A ToolPath's profile, chain and ramp, read once.")
      .def(py::init<const py::handle&, const py::handle&, double>(), py::arg("profile"),
           py::arg("chain"), py::arg("ramp_s"))
      .def(
          "state_rows", [](const Path& p, double t_s) { return rows_array(p.state(t_s)); },
          py::arg("t_s"), "The ToolState rows (a fresh (8, 3) array) at t_s [s].");
  py::class_<Teleop>(m, "Teleop", "The twist teleop's integrator (paths.TwistTeleop).")
      .def(py::init([](const py::handle& pose, double timeout_s, double max_linear_mps,
                       double max_angular_radps, double max_linear_accel_mps2,
                       double max_angular_accel_radps2, double substep_s,
                       const py::handle& lo, const py::handle& hi, double t0_s) {
             return Teleop(pose,
                           {timeout_s, max_linear_mps, max_angular_radps,
                            max_linear_accel_mps2, max_angular_accel_radps2, substep_s,
                            vec3_in(lo, "workspace_min_m"), vec3_in(hi, "workspace_max_m")},
                           t0_s);
           }),
           py::arg("initial_pose"), py::kw_only(), py::arg("timeout_s"),
           py::arg("max_linear_mps"), py::arg("max_angular_radps"),
           py::arg("max_linear_accel_mps2"), py::arg("max_angular_accel_radps2"),
           py::arg("substep_s"), py::arg("workspace_min_m"), py::arg("workspace_max_m"),
           py::arg("t0_s"))
      .def("command", &Teleop::command, py::arg("stamp_s"), py::arg("linear"),
           py::arg("angular"), py::arg("tool_frame"),
           "Put a twist command in force (the latest wins).")
      .def(
          "advance", [](Teleop& tel, double t_s) { return rows_array(tel.advance(t_s)); },
          py::arg("t_s"), "Integrate up to t_s [s]; the ToolState rows (a fresh (8, 3) array).")
      .def_property_readonly("t_s", &Teleop::t_s, "The integrated time [s].")
      .def_property_readonly("timeouts", &Teleop::timeouts,
                             "Times a command in force timed out.");
}
