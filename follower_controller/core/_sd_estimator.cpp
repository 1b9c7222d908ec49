// The thesis distance estimator: steepest descent on the obstacle surface (ch. 4.2-4.4).
//
// One C++ implementation of what follower_controller.core.sd_distance documents (its module
// docstring is the specification): for each (capsule axis segment, convex part) pair a point
// psi in the part's frame descends toward the point of the surface closest to the segment,
// warm-started tick to tick. One call per control tick does the part placements, the broad
// phase, the half-spaces (closed form), the cold starts, the penetration checks, the
// iterations of the discretised steepest descent (4.15), the readout, the min over the
// convex parts of each obstacle, and the obstacle point velocities.
//
// Python (sd_layout.py) describes the parts once per obstacle set with the add_* methods;
// the per-tick arguments are numpy arrays read in place. Same build and same inputs give the
// same bits (no threads, no reductions whose order depends on anything but the inputs).
//
// Output columns (sd_layout.OUT_*): d, p_robot (3), p_obstacle (3), normal (3), velocity (3);
// flags: converged, evaluated, penetrating.

#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "sd_shapes.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>
#include <tuple>
#include <utility>
#include <vector>

namespace py = pybind11;

namespace {

using namespace sd;

// The estimator's constants (sd_distance's docstring).
constexpr double kKappaMaxPerM = 1e4;   // curvature clip of lambda [1/m]
constexpr double kKinkCos = 0.9;        // a normal turned by more than ~25 deg: a kink
constexpr double kWrongSideM = 1e-4;    // F.n below -this: the far-side equilibrium [m]
constexpr double kAccelCos = 0.95;      // successive steps this aligned: over-relax
constexpr double kAccelMax = 64.0;      // largest over-relaxation factor
constexpr double kAccelMinM = 1e-4;     // no over-relaxation of steps below this [m]
constexpr double kTrustMinRatio = 1e-3; // the trust length stays >= this * h2

constexpr int kOutCols = 13;
enum Error { kOk = 0, kErrSegments = 1, kErrRadius = 2, kErrPoses = 3, kErrRho = 4 };
enum RhoMode { kRhoNone = 0, kRhoScalar = 1, kRhoArray = 2 };

// A part's world placement of this tick.
struct Placement {
  Mat3 rot = Mat3::Identity();
  Vec3 pos = Vec3::Zero();
  Vec3 centre = Vec3::Zero();  // bounding-sphere centre, world
};

// The estimator's state of one (segment, part) pair, in the part frame.
struct PairState {
  Vec3 psi = Vec3::Zero();
  Vec3 psi_prev = Vec3::Zero();
  Vec3 n_prev = Vec3::Zero();
  double kappa = 0.0;  // curvature estimate [1/m]
  double trust = 0.0;  // trust length of the tangential step [m]
  Vec3 step_prev = Vec3::Zero();
  double accel = 1.0;  // over-relaxation factor
  double d_prev = kInf;  // last distance to the axis [m]
  bool penetrating = false;
  bool initialised = false;
};

// A pair row's result of this tick (world frame).
struct RowOut {
  double d = 0.0;  // distance to the axis [m]
  Vec3 p_robot = Vec3::Zero(), p_obstacle = Vec3::Zero(), normal = Vec3::Zero();
  bool converged = false, evaluated = false, penetrating = false;
};

// The last evaluated iterate of a descent: Z, n, the surface point (psi minus the Newton
// step), the closest segment point c, and the step lengths of the last iteration.
struct Iterate {
  double z = 0.0;
  Vec3 n = Vec3::Zero(), surface = Vec3::Zero(), c = Vec3::Zero();
  double step_t = 0.0, step_n = 0.0;
};
struct Settings {
  double h1, h2;  // normal, tangential step length per iteration [m]
  double cold_step;
  int cold_iterations, iterations;
  double tolerance, contact;  // [m]
};

class Estimator {
 public:
  Estimator(const Settings& cfg, int n_seg, int n_obs) : cfg_(cfg), n_seg_(n_seg), n_obs_(n_obs) {
    if (n_seg < 0 || n_obs < 0) throw std::invalid_argument("n_seg, n_obs must be >= 0");
  }

  // --- set-up (once per obstacle set) -----------------------------------------------------
  void add_halfspace(int obs, const py::object& local) {
    Part p = base(obs, local, Vec3::Zero(), 0.0);
    p.kind = Kind::kHalfSpace;
    parts_.push_back(std::move(p));
  }

  void add_quadric(int obs, const py::object& local, const Vec3& centre, double radius,
                   const Mat3& weight, const Vec3& coef, const Vec3& bias, const Vec3& size,
                   const Mat3& axis) {
    Part p = base(obs, local, centre, radius);
    p.kind = Kind::kQuadric;
    p.quad = {weight, coef, bias, size, axis, 0};
    p.quad.n_terms = int((coef.array() > 0.0).count());
    parts_.push_back(std::move(p));
  }

  void add_superellipsoid(int obs, const py::object& local, const Vec3& centre, double radius,
                          const Vec3& inv_a, double scale, double p1, double p2,
                          const Vec3& axis) {
    Part p = base(obs, local, centre, radius);
    p.kind = Kind::kSuperellipsoid;
    p.super = {inv_a, scale, p1, p2, axis};
    parts_.push_back(std::move(p));
  }

  // children: (type, pose (4, 4) in the part frame, parameters (up to 5))
  void add_intersection(int obs, const py::object& local, const Vec3& centre, double radius,
                        const std::vector<std::tuple<int, Mat4, std::vector<double>>>& children) {
    if (children.empty()) throw std::invalid_argument("an intersection needs children");
    Part p = base(obs, local, centre, radius);
    p.kind = Kind::kIntersection;
    for (const auto& [type, pose, par] : children) {
      if (type < 0 || type > int(ChildType::kCylinder) || par.size() > 5)
        throw std::invalid_argument("bad intersection child");
      Child c;
      c.type = ChildType(type);
      c.rot = pose.topLeftCorner<3, 3>();
      c.pos = pose.topRightCorner<3, 1>();
      std::copy(par.begin(), par.end(), c.par);
      p.children.push_back(c);
    }
    max_children_ = std::max(max_children_, p.children.size());
    parts_.push_back(std::move(p));
  }

  // Allocate the pair states (rows s * K + k) once every part is added.
  void seal() {
    const std::size_t k = parts_.size();
    state_.assign(std::size_t(n_seg_) * k, PairState{});
    rows_.assign(state_.size(), RowOut{});
    place_.assign(k, Placement{});
    reduced_.assign(std::size_t(n_seg_) * n_obs_, RowOut{});
    scratch_.assign(std::max<std::size_t>(max_children_, 1), ChildValue{});
    simple_ = int(k) == n_obs_;
  }

  // Take the warm starts of `old`'s rows: row i gets old row rows[i] (< 0: none).
  void adopt(const Estimator& old, const std::vector<int64_t>& rows) {
    if (rows.size() != state_.size())
      throw std::invalid_argument("adopt: rows has the wrong size");
    for (std::size_t i = 0; i < rows.size(); ++i) {
      if (rows[i] < 0) continue;
      if (std::size_t(rows[i]) >= old.state_.size())
        throw std::invalid_argument("adopt: row out of range");
      state_[i] = old.state_[std::size_t(rows[i])];
    }
  }

  // --- per tick --------------------------------------------------------------------------
  // Every pair: out (S N, 13), flags (S N, 3) bool. Returns the error code (0: fine; then
  // nothing was changed).
  int update(const py::array& a, const py::array& b, const py::array& r, const py::array& obuf,
             const py::array& rho, int rho_mode, bool use_twist, py::array& out,
             py::array& flags) {
    Inputs in = inputs(a, b, r, obuf, rho, rho_mode);
    double* o = writable<double>(out, std::size_t(n_seg_) * n_obs_, kOutCols, "out");
    bool* f = writable<bool>(flags, std::size_t(n_seg_) * n_obs_, 3, "flags");
    last_error_ = check(in, rho_mode);
    if (last_error_) return last_error_;
    tick(in, rho_mode);
    for (std::size_t p = 0; p < reduced_.size(); ++p) {
      write_row(reduced_[p], in, int(p % std::size_t(std::max(n_obs_, 1))), use_twist,
                o + p * kOutCols);
      f[3 * p] = reduced_[p].converged;
      f[3 * p + 1] = reduced_[p].evaluated;
      f[3 * p + 2] = reduced_[p].penetrating;
    }
    return 0;
  }

  // Only the pairs with d <= rho[obstacle], compacted in pair order into out (P, 13) and
  // index (P, 2) int64 (segment, obstacle); their count in last_count. Returns the smallest
  // distance over all pairs (inf without pairs), NaN on an input error (code in last_error).
  double near(const py::array& a, const py::array& b, const py::array& r, const py::array& obuf,
              const py::array& rho, int rho_mode, bool use_twist, py::array& out,
              py::array& index) {
    Inputs in = inputs(a, b, r, obuf, rho, rho_mode);
    double* o = writable<double>(out, std::size_t(n_seg_) * n_obs_, kOutCols, "out");
    int64_t* idx = writable<int64_t>(index, std::size_t(n_seg_) * n_obs_, 2, "index");
    last_count_ = 0;
    last_error_ = check(in, rho_mode);
    if (last_error_) return std::numeric_limits<double>::quiet_NaN();
    tick(in, rho_mode);
    double min_d = kInf;
    std::size_t n = 0;
    for (std::size_t p = 0; p < reduced_.size(); ++p) {
      const RowOut& row = reduced_[p];
      const int ob = int(p % std::size_t(n_obs_));
      const double d = row.d;
      if (d < min_d) min_d = d;
      if (d <= in.rho[ob]) {
        write_row(row, in, ob, use_twist, o + n * kOutCols);
        idx[2 * n] = int64_t(p / std::size_t(n_obs_));
        idx[2 * n + 1] = ob;
        ++n;
      }
    }
    last_count_ = int(n);
    return min_d;
  }

  int last_error() const { return last_error_; }
  int last_count() const { return last_count_; }
  int last_penetration_checks() const { return n_pen_checks_; }
  int last_cold_starts() const { return n_cold_; }
  int last_restarts() const { return n_restarts_; }
  std::size_t n_parts() const { return parts_.size(); }

  // The warm-start state of a row (for tests and diagnostics): psi, trust, initialised.
  py::tuple row_state(std::size_t row) const {
    if (row >= state_.size()) throw std::out_of_range("row out of range");
    const PairState& s = state_[row];
    return py::make_tuple(s.psi, s.trust, s.initialised, s.penetrating);
  }

 private:
  struct Inputs {
    const double* a;     // (S, 3)
    const double* b;     // (S, 3)
    const double* r;     // (S,)
    const double* obuf;  // poses (N 4x4, row-major), then N linear, N angular velocities
    const double* rho;   // (N,)
  };

  Part base(int obs, const py::object& local, const Vec3& centre, double radius) const {
    if (obs < 0 || obs >= n_obs_) throw std::invalid_argument("part: obstacle index out of range");
    if (!state_.empty()) throw std::logic_error("parts added after seal()");
    Part p;
    p.obs = obs;
    p.centre = centre;
    p.radius = std::isfinite(radius) ? radius : 0.0;
    if (!local.is_none()) {
      p.local = local.cast<Mat4>();
      p.composed = true;
    }
    return p;
  }

  template <typename T>
  static T* writable(py::array& arr, std::size_t n0, std::size_t n1, const char* what) {
    auto* ap = py::detail::array_proxy(arr.ptr());
    auto* d = py::detail::array_descriptor_proxy(ap->descr);
    using api = py::detail::npy_api;
    if (ap->nd != 2 || d->type_num != py::detail::npy_format_descriptor<T>::value ||
        !(ap->flags & api::NPY_ARRAY_C_CONTIGUOUS_) || !(ap->flags & api::NPY_ARRAY_WRITEABLE_) ||
        std::size_t(ap->dimensions[0]) < n0 || std::size_t(ap->dimensions[1]) != n1)
      throw std::invalid_argument(std::string(what) + " must be a writable C-contiguous (" +
                                  std::to_string(n0) + ", " + std::to_string(n1) + ") array");
    return reinterpret_cast<T*>(ap->data);
  }

  static const double* readable(const py::array& arr, std::size_t n, const char* what) {
    auto* ap = py::detail::array_proxy(arr.ptr());
    auto* d = py::detail::array_descriptor_proxy(ap->descr);
    using api = py::detail::npy_api;
    std::size_t size = 1;
    for (int i = 0; i < ap->nd; ++i) size *= std::size_t(ap->dimensions[i]);
    if (d->type_num != api::NPY_DOUBLE_ || !(ap->flags & api::NPY_ARRAY_C_CONTIGUOUS_) ||
        size < n)
      throw std::invalid_argument(std::string(what) + " must be a C-contiguous float64 array of " +
                                  std::to_string(n) + " numbers");
    return reinterpret_cast<const double*>(ap->data);
  }

  Inputs inputs(const py::array& a, const py::array& b, const py::array& r, const py::array& obuf,
                const py::array& rho, int rho_mode) const {
    if (state_.empty() && !parts_.empty()) throw std::logic_error("tick before seal()");
    if (rho_mode < kRhoNone || rho_mode > kRhoArray) throw std::invalid_argument("bad rho_mode");
    const std::size_t s = std::size_t(n_seg_), n = std::size_t(n_obs_);
    return {readable(a, 3 * s, "a"), readable(b, 3 * s, "b"), readable(r, s, "r"),
            readable(obuf, 22 * n, "obuf"), readable(rho, n, "rho")};
  }

  // Error code of the inputs (0: fine), checked before any state changes.
  int check(const Inputs& in, int rho_mode) const {
    for (int i = 0; i < 3 * n_seg_; ++i)
      if (!(std::isfinite(in.a[i]) && std::isfinite(in.b[i]))) return kErrSegments;
    for (int i = 0; i < n_seg_; ++i)
      if (!std::isfinite(in.r[i])) return kErrSegments;
    for (int i = 0; i < n_seg_; ++i)
      if (in.r[i] < 0.0) return kErrRadius;
    for (int i = 0; i < 16 * n_obs_; ++i)
      if (!std::isfinite(in.obuf[i])) return kErrPoses;
    if (rho_mode == kRhoArray)
      for (int i = 0; i < n_obs_; ++i)
        if (std::isnan(in.rho[i])) return kErrRho;
    return kOk;
  }

  void write_row(const RowOut& row, const Inputs& in, int ob, bool use_twist, double* o) const {
    o[0] = row.d;
    for (int j = 0; j < 3; ++j) {
      o[1 + j] = row.p_robot[j];
      o[4 + j] = row.p_obstacle[j];
      o[7 + j] = row.normal[j];
    }
    Vec3 v = Vec3::Zero();
    if (use_twist) {
      // the velocity of the obstacle's material point at p_obstacle: v + w x (p - origin)
      const double* pose = in.obuf + 16 * ob;
      const double* lin = in.obuf + 16 * n_obs_ + 3 * ob;
      const double* ang = in.obuf + 16 * n_obs_ + 3 * (n_obs_ + ob);
      const Vec3 rel = row.p_obstacle - Vec3(pose[3], pose[7], pose[11]);
      v = Vec3(lin[0], lin[1], lin[2]) + Vec3(ang[0], ang[1], ang[2]).cross(rel);
    }
    for (int j = 0; j < 3; ++j) o[10 + j] = v[j];
  }

  // One tick over every row, then the min over the parts of each obstacle (into reduced_).
  void tick(const Inputs& in, int rho_mode) {
    n_pen_checks_ = n_cold_ = n_restarts_ = 0;
    bool broad_phase = rho_mode != kRhoNone;
    if (rho_mode == kRhoArray) {
      broad_phase = false;
      for (int i = 0; i < n_obs_; ++i)
        if (!std::isinf(in.rho[i])) broad_phase = true;
    }
    place_parts(in.obuf);
    const std::size_t n_parts = parts_.size();
    for (int s = 0; s < n_seg_; ++s) {
      const Vec3 a(in.a[3 * s], in.a[3 * s + 1], in.a[3 * s + 2]);
      const Vec3 b(in.b[3 * s], in.b[3 * s + 1], in.b[3 * s + 2]);
      const double rs = in.r[s];
      for (std::size_t k = 0; k < n_parts; ++k) {
        const std::size_t row = std::size_t(s) * n_parts + k;
        const Part& part = parts_[k];
        if (part.kind == Kind::kHalfSpace) {
          rows_[row] = halfspace_row(place_[k], a, b);
          continue;
        }
        if (broad_phase && outside_range(part, place_[k], a, b, rs, in.rho[part.obs], rows_[row]))
          continue;
        rows_[row] = estimate_row(part, state_[row], place_[k], a, b);
      }
    }
    reduce(in.r);
  }

  // World placement of every part: obstacle pose times the part's local pose.
  void place_parts(const double* obuf) {
    for (std::size_t k = 0; k < parts_.size(); ++k) {
      const Part& part = parts_[k];
      using RowMajor4 = Eigen::Matrix<double, 4, 4, Eigen::RowMajor>;
      const Eigen::Map<const RowMajor4> pose(obuf + 16 * part.obs);
      Placement& pl = place_[k];
      if (part.composed) {
        const Mat4 world = pose * part.local;
        pl.rot = world.topLeftCorner<3, 3>();
        pl.pos = world.topRightCorner<3, 1>();
      } else {
        pl.rot = pose.topLeftCorner<3, 3>();
        pl.pos = pose.topRightCorner<3, 1>();
      }
      pl.centre = pl.pos + pl.rot * part.centre;
    }
  }

  // A half-space (n = part z through the part origin), exact: the min of the end points'
  // heights (closed form; both ends alike: their midpoint).
  static RowOut halfspace_row(const Placement& pl, const Vec3& a, const Vec3& b) {
    const Vec3 n = pl.rot.col(2);
    const double za = (a - pl.pos).dot(n), zb = (b - pl.pos).dot(n);
    const double wa = za < zb - 1e-12 ? 1.0 : (zb < za - 1e-12 ? 0.0 : 0.5);
    RowOut out;
    out.p_robot = wa * a + (1.0 - wa) * b;
    out.d = std::min(za, zb);
    out.p_obstacle = out.p_robot - out.d * n;
    out.normal = n;
    out.converged = out.evaluated = true;
    out.penetrating = out.d < 0.0;
    return out;
  }

  // Broad phase: whether the bounding-sphere lower bound of the pair exceeds rho; if it does,
  // that bound is the row's output (witnesses on the bounding sphere).
  static bool outside_range(const Part& part, const Placement& pl, const Vec3& a, const Vec3& b,
                            double rs, double rho, RowOut& out) {
    const Vec3 d = b - a;
    const double l2 = d.squaredNorm();
    const double inv = l2 > 1e-18 ? 1.0 / l2 : 0.0;
    const double t = std::min(std::max((pl.centre - a).dot(d) * inv, 0.0), 1.0);
    const Vec3 nearest = a + t * d;
    const Vec3 f = nearest - pl.centre;
    const double dist = f.norm();
    const double bound = dist - part.radius - rs;
    if (bound <= rho) return false;
    const Vec3 u = dist > 1e-12 ? Vec3(f / dist) : Vec3::UnitZ();
    out.d = bound + rs;
    out.p_robot = nearest;
    out.p_obstacle = nearest - u * out.d;
    out.normal = u;
    out.converged = out.evaluated = out.penetrating = false;
    return true;
  }

  // --- the descent -------------------------------------------------------------------------

  // The step of (4.15): psi <- psi + min(lambda a, h2_trust / |F_t|) F_t - sat_h1(Z / |grad Z|) n
  // with lambda = 1 / max(1 + (F.n) kappa, 1/2) (curvature), a the over-relaxation (doubling
  // while successive steps keep their direction, up to 64) and the trust length halved on a
  // reversal, doubled otherwise, in [1e-3 h2, h2]. Zero for F_t = 0 (4.16).
  static void advance(PairState& st, const Vec3& c, const Forces& fc, double kappa, double h2,
                      Iterate& it) {
    const double ftn = fc.tangent.norm();
    const double fn = (c - st.psi).dot(fc.n);
    const double lambda = 1.0 / std::max(1.0 + fn * std::min(kappa, kKappaMaxPerM), 0.5);
    const double sp = fc.tangent.dot(st.step_prev);
    const double spn = st.step_prev.norm();
    const bool aligned = sp > kAccelCos * ftn * spn && ftn > kAccelMinM;
    st.accel = aligned ? std::min(2.0 * st.accel, kAccelMax) : 1.0;
    const double scale = std::min(lambda * st.accel, st.trust / std::max(ftn, 1e-300));
    st.step_prev = scale * fc.tangent;
    const double trust = sp < 0.0 ? 0.5 * st.trust : 2.0 * st.trust;  // halved on a reversal
    st.trust = std::min(std::max(trust, kTrustMinRatio * h2), h2);
    st.psi += st.step_prev - fc.normal_step;
    it.step_t = scale * ftn;
    it.step_n = fc.normal_step.norm();
  }

  // n_iter iterations of the discretised (4.15) on a quadric part (analytic curvature,
  // exact edges and corners). `fixed`: c is the deepest point q (a penetrating segment).
  static Iterate descend_quadric(const Quadric& qd, PairState& st, const Segment& s, bool fixed,
                                 const Vec3& q, double h1, double h2, int n_iter) {
    const double eps = kTrustMinRatio * h2;
    Iterate it;
    Vec3 prev = st.psi;
    for (int i = 0; i < n_iter; ++i) {
      it.c = fixed ? q : closest_on_segment(s, st.psi);  // (4.12)
      const Forces fc = quadric_forces(qd, st.psi, it.c, h1, eps);
      it.z = fc.z;
      it.n = fc.n;
      it.surface = st.psi - fc.newton;  // first-order surface correction
      prev = st.psi;
      st.kappa = fc.kappa;
      advance(st, it.c, fc, st.kappa, h2, it);
    }
    st.psi_prev = prev;
    st.n_prev = it.n;
    return it;
  }

  // n_iter iterations of (4.15) on a superellipsoid or intersection composite: n = grad Z /
  // |grad Z| (a zero gradient: the direction from the centre, else the shape's axis), the
  // secant curvature (n - n_prev) . dpsi_t / |dpsi_t|^2 in [0, 1e4 1/m], and at a kink (the
  // normal turned by more than ~25 deg) F_t also projected off n_prev.
  Iterate descend_smooth(const Part& part, PairState& st, const Segment& s, bool fixed,
                         const Vec3& q, double h1, double h2, int n_iter) {
    const Vec3 fallback = part.kind == Kind::kSuperellipsoid ? part.super.axis : Vec3::UnitZ();
    Iterate it;
    for (int i = 0; i < n_iter; ++i) {
      it.c = fixed ? q : closest_on_segment(s, st.psi);  // (4.12)
      const Value v = smooth_value(part, st.psi, scratch_);
      double gn = v.grad.norm();
      Vec3 n;
      if (gn < 1e-12) {
        const double pn = st.psi.norm();
        n = pn > 1e-12 ? Vec3(st.psi / pn) : fallback;
        gn = 1e-12;
      } else {
        n = v.grad / gn;
      }
      const Vec3 f = it.c - st.psi;  // (4.13)
      Vec3 t = f - f.dot(n) * n;      // (4.14)
      const double cos_nn = n.dot(st.n_prev);
      const bool kink = cos_nn < kKinkCos;
      if (kink) {  // an edge of a composite: slide along it
        const Vec3 m = st.n_prev - cos_nn * n;
        const double mm = m.squaredNorm();
        if (mm > 1e-12) t -= (t.dot(m) / mm) * m;
      }
      const double zeta = v.z / gn;  // the Newton step onto the surface
      const Vec3 newton = zeta * n;
      const Vec3 normal_step = std::min(std::max(zeta, -h1), h1) * n;  // (4.10-4.11, 4.17)
      Vec3 e = st.psi - st.psi_prev;
      e -= e.dot(n) * n;
      const double l2 = e.squaredNorm();
      if (l2 > 1e-18 && !kink)
        st.kappa = std::min(std::max((n - st.n_prev).dot(e) / l2, 0.0), kKappaMaxPerM);
      it.z = v.z;
      it.n = n;
      it.surface = st.psi - newton;
      st.psi_prev = st.psi;
      st.n_prev = n;
      advance(st, it.c, Forces{v.z, n, t, normal_step, newton, st.kappa}, st.kappa, h2, it);
    }
    return it;
  }

  Iterate descend(const Part& part, PairState& st, const Segment& s, bool fixed, const Vec3& q,
                  double h1, double h2, int n_iter) {
    if (part.kind == Kind::kQuadric)
      return descend_quadric(part.quad, st, s, fixed, q, h1, h2, n_iter);
    return descend_smooth(part, st, s, fixed, q, h1, h2, n_iter);
  }

  // Restart a pair at psi with no history.
  static void restart(PairState& st, const Vec3& psi, const Vec3& n, double trust) {
    st.psi = st.psi_prev = psi;
    st.n_prev = n;
    st.kappa = 0.0;
    st.step_prev.setZero();
    st.accel = 1.0;
    st.trust = trust;
  }

  // Cold start: psi at the part's bounding-sphere point nearest to the segment's closest
  // point to the part centre (or that point, inside the sphere).
  void cold_setup(const Part& part, PairState& st, const Segment& s) const {
    const Vec3 c0 = closest_on_segment(s, part.centre);
    const Vec3 f = c0 - part.centre;
    const double dist0 = f.norm();
    const Vec3 start = dist0 > part.radius ? Vec3(part.centre + f * (part.radius / dist0)) : c0;
    const Vec3 rel = start - part.centre;
    const double rn = rel.norm();
    restart(st, start, rn > 1e-12 ? Vec3(rel / rn) : Vec3::UnitZ(), cfg_.cold_step);
    st.initialised = true;
    st.penetrating = false;
  }

  // One tick of the estimator on a bounded part's pair: cold start (first tick), the
  // penetration check near contact, the iterations, the far-side restart, the readout.
  RowOut estimate_row(const Part& part, PairState& st, const Placement& pl, const Vec3& a_w,
                      const Vec3& b_w) {
    Segment s;
    s.a = pl.rot.transpose() * (a_w - pl.pos);  // the segment in the part frame
    s.d = pl.rot.transpose() * (b_w - pl.pos) - s.a;
    const double l2 = s.d.squaredNorm();
    s.inv_l2 = l2 > 1e-18 ? 1.0 / l2 : 0.0;
    bool cold = !st.initialised;
    if (cold) ++n_cold_;
    bool restarted = false, checked = false, fixed = false;
    Vec3 q = Vec3::Zero();
    Iterate it;
    for (;;) {
      if (cold) {
        cold_setup(part, st, s);
        descend(part, st, s, false, q, cfg_.cold_step, cfg_.cold_step, cfg_.cold_iterations);
        st.d_prev = -kInf;  // the distance is unknown: force the penetration check
        cold = false;
      }
      if (!checked && !restarted) {  // the penetration check of pairs near contact
        checked = true;
        if (st.d_prev <= cfg_.contact || st.penetrating) {
          ++n_pen_checks_;
          double zd;
          std::tie(q, zd) = deepest_point(part, s, scratch_);
          fixed = zd < 0.0;
          st.penetrating = fixed;
          if (fixed && part.kind == Kind::kQuadric) {
            // the nearest face of an interior point, in closed form
            const auto [u, n] = nearest_boundary(part.quad, q);
            restart(st, u, n, cfg_.h2);
          }
        } else {
          st.penetrating = false;
        }
      }
      it = descend(part, st, s, fixed, q, cfg_.h1, cfg_.h2, cfg_.iterations);
      if (restarted || st.penetrating || !((it.c - it.surface).dot(it.n) < -kWrongSideM)) break;
      // the far-side equilibrium (F.n < 0, the thesis' second one): restart now from the
      // segment side
      ++n_restarts_;
      restarted = true;
      fixed = false;
      cold = true;
    }
    // the readout at the last evaluated psi
    const Vec3 v = it.c - it.surface;
    double vn = v.norm();
    Vec3 m = vn > 1e-9 ? Vec3(v / vn) : it.n;
    if (st.penetrating) {  // minus the depth of the deepest axis point
      m = it.n;
      vn = -vn;
    }
    st.d_prev = vn;
    RowOut out;
    out.d = vn;
    out.p_robot = pl.rot * it.c + pl.pos;
    out.p_obstacle = pl.rot * it.surface + pl.pos;
    out.normal = pl.rot * m;
    out.converged = it.step_n < cfg_.tolerance && it.step_t < cfg_.tolerance;
    out.evaluated = true;
    out.penetrating = st.penetrating;
    return out;
  }

  // Rows -> (segment, obstacle) pairs: the part of minimum distance (the first on ties),
  // distances to the capsule surface (d - r).
  void reduce(const double* r) {
    const std::size_t n_parts = parts_.size();
    for (int s = 0; s < n_seg_; ++s) {
      const RowOut* rows = rows_.data() + std::size_t(s) * n_parts;
      RowOut* dst = reduced_.data() + std::size_t(s) * n_obs_;
      if (simple_) {
        for (std::size_t k = 0; k < n_parts; ++k) dst[k] = rows[k];
      } else {
        int best = -1;
        for (std::size_t k = 0; k < n_parts; ++k) {
          const int ob = parts_[k].obs;
          if (best < 0 || parts_[std::size_t(best)].obs != ob) {
            if (best >= 0) dst[parts_[std::size_t(best)].obs] = rows[best];
            best = int(k);
          } else if (rows[k].d < rows[best].d) {
            best = int(k);
          }
        }
        if (best >= 0) dst[parts_[std::size_t(best)].obs] = rows[best];
      }
      for (int o = 0; o < n_obs_; ++o) dst[o].d -= r[s];
    }
  }

  Settings cfg_;
  int n_seg_, n_obs_;
  std::vector<Part> parts_;
  std::size_t max_children_ = 0;
  bool simple_ = false;
  std::vector<PairState> state_;
  std::vector<RowOut> rows_;
  std::vector<RowOut> reduced_;
  std::vector<Placement> place_;
  Scratch scratch_;
  int last_error_ = 0, last_count_ = 0;
  int n_pen_checks_ = 0, n_cold_ = 0, n_restarts_ = 0;
};

}  // namespace

PYBIND11_MODULE(_sd_estimator, m) {
  m.doc() = "The steepest-descent distance estimator (thesis 4.10-4.17; see sd_distance.py).";
  m.attr("KAPPA_MAX_PER_M") = kKappaMaxPerM;
  m.attr("KINK_COS") = kKinkCos;
  m.attr("WRONG_SIDE_M") = kWrongSideM;
  m.attr("ACCEL_COS") = kAccelCos;
  m.attr("ACCEL_MAX") = kAccelMax;
  m.attr("ACCEL_MIN_M") = kAccelMinM;
  m.attr("TRUST_MIN_RATIO") = kTrustMinRatio;
  py::class_<Settings>(m, "Settings")
      .def(py::init([](double h1, double h2, double cold_step, int cold_iterations,
                       int iterations, double tolerance, double contact) {
             const auto positive = [](double x, const char* what) {
               if (!(x > 0.0 && std::isfinite(x)))
                 throw std::invalid_argument(std::string("Settings.") + what +
                                             " must be finite and > 0, got " + std::to_string(x));
             };
             positive(h1, "h1");
             positive(h2, "h2");
             positive(cold_step, "cold_step");
             if (cold_iterations < 1 || iterations < 1)
               throw std::invalid_argument("Settings.cold_iterations and iterations must be >= 1");
             if (!(tolerance >= 0.0) || !(contact >= 0.0))
               throw std::invalid_argument("Settings.tolerance and contact must be >= 0");
             return Settings{h1, h2, cold_step, cold_iterations, iterations, tolerance, contact};
           }),
           py::kw_only(), py::arg("h1"), py::arg("h2"), py::arg("cold_step"),
           py::arg("cold_iterations"), py::arg("iterations"), py::arg("tolerance"),
           py::arg("contact"));
  py::class_<Estimator>(m, "Estimator")
      .def(py::init<const Settings&, int, int>(), py::arg("settings"), py::arg("n_seg"),
           py::arg("n_obs"))
      .def("add_halfspace", &Estimator::add_halfspace, py::arg("obs"), py::arg("local"))
      .def("add_quadric", &Estimator::add_quadric, py::arg("obs"), py::arg("local"),
           py::arg("centre"), py::arg("radius"), py::arg("weight"), py::arg("coef"),
           py::arg("bias"), py::arg("size"), py::arg("axis"))
      .def("add_superellipsoid", &Estimator::add_superellipsoid, py::arg("obs"),
           py::arg("local"), py::arg("centre"), py::arg("radius"), py::arg("inv_a"),
           py::arg("scale"), py::arg("p1"), py::arg("p2"), py::arg("axis"))
      .def("add_intersection", &Estimator::add_intersection, py::arg("obs"), py::arg("local"),
           py::arg("centre"), py::arg("radius"), py::arg("children"))
      .def("seal", &Estimator::seal)
      .def("adopt", &Estimator::adopt, py::arg("old"), py::arg("rows"))
      .def("update", &Estimator::update, py::arg("a"), py::arg("b"), py::arg("r"),
           py::arg("obuf"), py::arg("rho"), py::arg("rho_mode"), py::arg("use_twist"),
           py::arg("out").noconvert(), py::arg("flags").noconvert())
      .def("near", &Estimator::near, py::arg("a"), py::arg("b"), py::arg("r"), py::arg("obuf"),
           py::arg("rho"), py::arg("rho_mode"), py::arg("use_twist"),
           py::arg("out").noconvert(), py::arg("index").noconvert())
      .def("row_state", &Estimator::row_state, py::arg("row"))
      .def_property_readonly("n_parts", &Estimator::n_parts)
      .def_property_readonly("last_error", &Estimator::last_error)
      .def_property_readonly("last_count", &Estimator::last_count)
      .def_property_readonly("last_penetration_checks", &Estimator::last_penetration_checks)
      .def_property_readonly("last_cold_starts", &Estimator::last_cold_starts)
      .def_property_readonly("last_restarts", &Estimator::last_restarts);
}
