// The ground-truth clearance of one tick (plant_sim/core/monitor.py) in one call from Python.
//
// Bodies: the follower's and the leader's collision shapes (the KR 16-2's convex meshes and
// the camera tool's cylinder, fixed in a joint frame of their arm), the controller's capsules
// (fixed the same way) and the obstacles' convex parts (static: a world pose; moving: a pose
// in their obstacle, whose world pose is a row of World.motion_rows). One call runs the
// forward kinematics of both arms (Pinocchio's forwardKinematics on the Python models,
// passed as `pin.Model.saveToString()`), places every body, and computes the pairs' signed
// distances with coal (coal::ComputeDistance: the distance function matrix that
// pin.computeDistances runs, GJK and, for overlapping shapes, EPA: negative = penetration
// depth).
//
// Two pair sets:
// - the mesh pairs (the ground truth): with per-pair readout every pair gets a number (else
//   only the exact minimum, best first as the capsule pairs below). A conservative broad
//   phase first: each body has a bounding capsule (a segment and a radius that contain it; for a
//   half-space its plane), and the lower bound of a pair is the distance of the two bounds
//   (segment to segment minus both radii; to a plane: the nearer segment end's height minus
//   the radius), never above the exact signed distance (the bounds contain the shapes). A
//   pair whose bound exceeds `exact_below_m` reports that bound, every other pair its exact
//   distance; then the smallest value is made exact (pairs are evaluated in the order of
//   their values until the smallest is an exact one), so the minimum is always exact;
// - the capsule pairs (the controller's view of the world): only their exact minimum, by
//   best-first search (pairs in the order of their lower bounds, until the next bound is
//   not below the best distance found).
//
// Every evaluation starts GJK from the same guess and support hint (a request with a fixed
// cached guess) and runs GJK and EPA to 1e-8, so a check is a function of its inputs up to
// that tolerance: coal's distance functor keeps some solver state from its previous call
// (with coal's default GJK tolerance of 1e-6 the same pair came out ~1 um apart depending
// on which pairs a check had evaluated before). The same sequence of
// checks gives the same numbers bit for bit (`cell simulate` with one or two processes).

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include "lfc/numpy_in.hpp"

#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/serialization.hpp>

#include <coal/collision_data.h>
#include <coal/distance.h>
#include <coal/shape/convex.h>
#include <coal/shape/geometric_shapes.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

namespace py = pybind11;

namespace {

// Geometry kinds (cell.core.coal_geometry's KIND_* numbering, plus the capsule).
constexpr int kHalf = 0, kSphere = 1, kBox = 2, kEllipsoid = 3, kCylinder = 4, kConvex = 5,
              kCapsule = 6;
constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kGjkTolerance = 1e-8, kEpaTolerance = 1e-8;

using Vec3 = coal::Vec3s;
using IntArray = py::array_t<int64_t, py::array::c_style | py::array::forcecast>;
using DoubleArray = py::array_t<double, py::array::c_style | py::array::forcecast>;

using lfc::flat_vector_in;

// Closest distance of segments p0-p1 and q0-q1 (Ericson, Real-Time Collision Detection 5.1.9;
// degenerate segments included).
double segment_distance(const Vec3& p0, const Vec3& p1, const Vec3& q0, const Vec3& q1) {
  const Vec3 d1 = p1 - p0, d2 = q1 - q0, r = p0 - q0;
  const double a = d1.squaredNorm(), e = d2.squaredNorm(), f = d2.dot(r);
  constexpr double eps = 1e-24;
  double s, t;
  if (a <= eps && e <= eps) return r.norm();
  if (a <= eps) {
    s = 0.0;
    t = std::clamp(f / e, 0.0, 1.0);
  } else {
    const double c = d1.dot(r);
    if (e <= eps) {
      t = 0.0;
      s = std::clamp(-c / a, 0.0, 1.0);
    } else {
      const double b = d1.dot(d2), denom = a * e - b * b;
      s = denom > 0.0 ? std::clamp((b * f - c * e) / denom, 0.0, 1.0) : 0.0;
      t = (b * s + f) / e;
      if (t < 0.0) {
        t = 0.0;
        s = std::clamp(-c / a, 0.0, 1.0);
      } else if (t > 1.0) {
        t = 1.0;
        s = std::clamp((b - c) / a, 0.0, 1.0);
      }
    }
  }
  return (p0 + s * d1 - (q0 + t * d2)).norm();
}

std::shared_ptr<coal::CollisionGeometry> make_geometry(int kind, const double* p,
                                                       const py::object& mesh) {
  std::shared_ptr<coal::CollisionGeometry> g;
  switch (kind) {
    case kHalf:
      g = std::make_shared<coal::Halfspace>(Vec3(0.0, 0.0, 1.0), 0.0);
      break;
    case kSphere:
      g = std::make_shared<coal::Sphere>(p[0]);
      break;
    case kBox:
      g = std::make_shared<coal::Box>(p[0], p[1], p[2]);
      break;
    case kEllipsoid:
      g = std::make_shared<coal::Ellipsoid>(p[0], p[1], p[2]);
      break;
    case kCylinder:
      g = std::make_shared<coal::Cylinder>(p[0], p[1]);
      break;
    case kCapsule:
      g = std::make_shared<coal::Capsule>(p[0], p[1]);
      break;
    case kConvex: {
      auto vt = mesh.cast<py::tuple>();
      auto v = vt[0].cast<DoubleArray>();
      auto t = vt[1].cast<IntArray>();
      if (v.ndim() != 2 || v.shape(1) != 3 || t.ndim() != 2 || t.shape(1) != 3 ||
          v.shape(0) < 4 || t.shape(0) < 4)
        throw std::invalid_argument("a convex body needs vertices (V >= 4, 3) and triangles "
                                    "(T >= 4, 3)");
      auto pts = std::make_shared<std::vector<Vec3>>();
      auto vr = v.unchecked<2>();
      for (py::ssize_t i = 0; i < v.shape(0); ++i) pts->emplace_back(vr(i, 0), vr(i, 1), vr(i, 2));
      auto tris = std::make_shared<std::vector<coal::Triangle>>();
      auto tr = t.unchecked<2>();
      for (py::ssize_t i = 0; i < t.shape(0); ++i) {
        for (int j = 0; j < 3; ++j)
          if (tr(i, j) < 0 || tr(i, j) >= v.shape(0))
            throw std::invalid_argument("a convex body's triangle indexes a missing vertex");
        tris->emplace_back(tr(i, 0), tr(i, 1), tr(i, 2));
      }
      g = std::make_shared<coal::Convex<coal::Triangle>>(
          pts, static_cast<unsigned int>(pts->size()), tris,
          static_cast<unsigned int>(tris->size()));
      break;
    }
    default:
      throw std::invalid_argument("unknown body kind " + std::to_string(kind));
  }
  g->computeLocalAABB();
  return g;
}

coal::Transform3s transform_of(const double* T) {  // a 4x4 row-major pose
  coal::Matrix3s R;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) R(r, c) = T[4 * r + c];
  return coal::Transform3s(R, Vec3(T[3], T[7], T[11]));
}

// One collision body and where it is this tick.
struct Body {
  std::shared_ptr<coal::CollisionGeometry> geometry;
  int arm = -1;    // 0 follower, 1 leader, -1 an obstacle part
  int joint = -1;  // arm: joint of the Pinocchio model; obstacle: its motion row, -1 static
  coal::Transform3s local;  // in the joint frame / in the obstacle frame / in the world
  bool half = false;        // a half-space (the bound is its plane: z = 0 of its frame)
  Vec3 bound_a = Vec3::Zero(), bound_b = Vec3::Zero();  // bounding capsule: segment ...
  double bound_r = 0.0;     // ... (geometry frame) and radius [m]
  coal::Transform3s world;  // pose this tick
  Vec3 wa = Vec3::Zero(), wb = Vec3::Zero();  // bound segment in the world (half-space: a
                                              // point of the plane, its normal)
};

// A pair of bodies and coal's distance functor of their geometry types.
struct Pair {
  int a, b;  // bodies (a: the follower's)
  std::unique_ptr<coal::ComputeDistance> distance;
};

class MeshClearance {
 public:
  MeshClearance(const py::list& arm_models, const py::list& bodies, const IntArray& pairs,
                const IntArray& capsule_pairs, double exact_below_m)
      : exact_below_(exact_below_m) {
    if (std::isnan(exact_below_m))
      throw std::invalid_argument("exact_below_m must be a number, got nan");
    for (const auto& s : arm_models) {
      auto m = std::make_unique<pinocchio::Model>();
      try {
        m->loadFromString(s.cast<std::string>());
      } catch (const std::exception& exc) {
        throw std::invalid_argument(std::string("cannot load an arm's model: ") + exc.what());
      }
      nq_.push_back(m->nq);
      data_.push_back(std::make_unique<pinocchio::Data>(*m));
      models_.push_back(std::move(m));
    }
    if (models_.empty() || models_.size() > 2)
      throw std::invalid_argument("one or two arm models (follower, leader)");
    for (const auto& item : bodies) {
      // (kind, params (4,), mesh or None, arm, joint, local (4, 4), bound a, bound b, radius)
      auto t = item.cast<py::tuple>();
      if (t.size() != 9) throw std::invalid_argument("a body is a tuple of 9 items");
      Body b;
      const int kind = t[0].cast<int>();
      auto par = t[1].cast<DoubleArray>();
      if (par.size() != 4) throw std::invalid_argument("a body's params are 4 numbers");
      b.geometry = make_geometry(kind, par.data(), t[2]);
      b.arm = t[3].cast<int>();
      b.joint = t[4].cast<int>();
      if (b.arm >= static_cast<int>(models_.size()) || b.arm < -1 ||
          (b.arm >= 0 && (b.joint < 0 || b.joint >= models_[b.arm]->njoints)))
        throw std::invalid_argument("a body on a missing arm or joint (arm " +
                                    std::to_string(b.arm) + ", joint " +
                                    std::to_string(b.joint) + ")");
      auto local = t[5].cast<DoubleArray>();
      if (local.size() != 16) throw std::invalid_argument("a body's local pose is 4x4");
      b.local = transform_of(local.data());
      b.world = b.local;
      b.half = kind == kHalf;
      auto ba = t[6].cast<DoubleArray>(), bb = t[7].cast<DoubleArray>();
      if (ba.size() != 3 || bb.size() != 3)
        throw std::invalid_argument("a body's bound segment ends are 3 numbers each");
      b.bound_a = Vec3(ba.data()[0], ba.data()[1], ba.data()[2]);
      b.bound_b = Vec3(bb.data()[0], bb.data()[1], bb.data()[2]);
      b.bound_r = t[8].cast<double>();
      if (!(b.bound_r >= 0.0) && !b.half)
        throw std::invalid_argument("a body's bound radius must be >= 0");
      if (b.arm < 0 && b.joint >= 0) n_rows_ = std::max(n_rows_, b.joint + 1);
      bodies_.push_back(std::move(b));
    }
    for (auto& b : bodies_) place_bound(b);
    pairs_ = make_pairs(pairs, "pairs");
    capsule_pairs_ = make_pairs(capsule_pairs, "capsule_pairs");
    d_.assign(pairs_.size(), kInf);
    exact_.assign(pairs_.size(), 0);
    lb_.assign(capsule_pairs_.size(), kInf);
    mesh_lb_.assign(pairs_.size(), kInf);
    q_.resize(models_.size());
    for (size_t i = 0; i < models_.size(); ++i) q_[i] = Eigen::VectorXd::Zero(models_[i]->nq);
    request_.enable_signed_distance = true;
    request_.gjk_initial_guess = coal::GJKInitialGuess::CachedGuess;
    request_.cached_gjk_guess = Vec3(1.0, 0.0, 0.0);
    request_.cached_support_func_guess = coal::support_func_guess_t::Zero();
    // GJK and EPA to 1e-8 (coal's default GJK tolerance 1e-6 left the same pair ~1 um apart
    // from one check to the next, depending on which pairs the check evaluated before it;
    // 1e-9 made some mesh pairs run into GJK's iteration limit: 90-200 us for one pair)
    request_.gjk_tolerance = kGjkTolerance;
    request_.epa_tolerance = kEpaTolerance;
  }

  int n_pairs() const { return static_cast<int>(pairs_.size()); }
  int n_capsule_pairs() const { return static_cast<int>(capsule_pairs_.size()); }
  int n_bodies() const { return static_cast<int>(bodies_.size()); }
  int motion_rows() const { return n_rows_; }
  int64_t epa_fallbacks() const { return epa_fallbacks_; }
  int64_t directional_depths() const { return directional_depths_; }

  // (min, its pair, capsule min, its capsule pair, per-pair distances or None) at the arms'
  // q and the obstacles' motion rows (World.motion_rows: p (0-2), R row major (3-11), ...).
  py::tuple check(const py::handle& q_follower, const py::handle& q_leader,
                  const py::handle& rows, bool per_pair) {
    py::object keep_f, keep_l;
    const double* qf = flat_vector_in(q_follower, nq_[0], "q_follower", keep_f);
    const double* ql = nullptr;
    if (models_.size() > 1) ql = flat_vector_in(q_leader, nq_[1], "q_leader", keep_l);
    const double* R = nullptr;
    py::ssize_t row_len = 0;
    if (n_rows_ > 0) {
      using api = py::detail::npy_api;
      auto* ap = py::detail::array_proxy(rows.ptr());
      if (!api::get().PyArray_Check_(rows.ptr()) || ap->nd != 2 ||
          ap->dimensions[0] < n_rows_ || ap->dimensions[1] < 12 ||
          py::detail::array_descriptor_proxy(ap->descr)->type_num != api::NPY_DOUBLE_ ||
          !(ap->flags & api::NPY_ARRAY_C_CONTIGUOUS_))
        throw std::invalid_argument("rows must be a C-contiguous float64 array of at least " +
                                    std::to_string(n_rows_) + " motion rows");
      R = reinterpret_cast<const double*>(ap->data);
      row_len = ap->dimensions[1];
    }
    place(qf, ql, R, row_len);
    int i_min = -1, c_min = -1;
    double d_min = kInf, cap_min = kInf;
    const int n = n_pairs();
    if (per_pair) {
      // every mesh pair: the broad phase, then the exact distance below the threshold
      for (int p = 0; p < n; ++p) {
        const double lb = lower_bound(bodies_[pairs_[p].a], bodies_[pairs_[p].b]);
        if (lb > exact_below_) {
          d_[p] = lb;
          exact_[p] = 0;
        } else {
          d_[p] = exact(pairs_[p]);
          exact_[p] = 1;
        }
      }
      while (n > 0) {  // the smallest value, made exact
        i_min = static_cast<int>(std::min_element(d_.begin(), d_.end()) - d_.begin());
        d_min = d_[i_min];
        if (exact_[i_min]) break;
        d_[i_min] = exact(pairs_[i_min]);
        exact_[i_min] = 1;
      }
    } else {
      best_first(pairs_, mesh_lb_, mesh_order_, &d_min, &i_min);
    }
    // capsule pairs (the controller's view): their exact minimum, best first
    best_first(capsule_pairs_, lb_, order_, &cap_min, &c_min);
    py::object dist = py::none();
    if (per_pair) {
      py::array_t<double> out(n);
      std::copy(d_.begin(), d_.end(), out.mutable_data());
      dist = std::move(out);
    }
    return py::make_tuple(d_min, i_min, cap_min, c_min, dist);
  }

  // World nearest points (follower side, other side) of mesh pair p at the last check.
  py::tuple nearest_points(int p) {
    if (p < 0 || p >= n_pairs())
      throw std::out_of_range("pair " + std::to_string(p) + " of " + std::to_string(n_pairs()));
    result_.clear();
    const Pair& pr = pairs_[p];
    (*pr.distance)(bodies_[pr.a].world, bodies_[pr.b].world, request_, result_);
    py::array_t<double> p1(3), p2(3);
    for (int i = 0; i < 3; ++i) {
      p1.mutable_data()[i] = result_.nearest_points[0](i);
      p2.mutable_data()[i] = result_.nearest_points[1](i);
    }
    return py::make_tuple(p1, p2);
  }

  // (n_bodies, 4, 4) world poses of the bodies at the last check (row major).
  py::array_t<double> poses() const {
    py::array_t<double> out({n_bodies(), 4, 4});
    double* o = out.mutable_data();
    for (const Body& b : bodies_) {
      const auto& R = b.world.getRotation();
      const auto& t = b.world.getTranslation();
      for (int r = 0; r < 3; ++r) {
        for (int c = 0; c < 3; ++c) o[4 * r + c] = R(r, c);
        o[4 * r + 3] = t(r);
      }
      o[12] = o[13] = o[14] = 0.0;
      o[15] = 1.0;
      o += 16;
    }
    return out;
  }

  // Lower bounds of the mesh pairs at the last check (the broad phase's numbers).
  py::array_t<double> lower_bounds() const {
    py::array_t<double> out(n_pairs());
    for (int p = 0; p < n_pairs(); ++p)
      out.mutable_data()[p] = lower_bound(bodies_[pairs_[p].a], bodies_[pairs_[p].b]);
    return out;
  }

 private:
  // The exact minimum over `pairs` and its index (-1: no pairs), best first: the pairs in
  // the order of their lower bounds, until the next bound is not below the best distance
  // found (every pair left has a distance >= its bound >= that best one).
  void best_first(const std::vector<Pair>& pairs, std::vector<double>& lb,
                  std::vector<int>& order, double* best, int* index) {
    const int m = static_cast<int>(pairs.size());
    for (int p = 0; p < m; ++p) lb[p] = lower_bound(bodies_[pairs[p].a], bodies_[pairs[p].b]);
    order.resize(m);
    for (int p = 0; p < m; ++p) order[p] = p;
    std::sort(order.begin(), order.end(), [&lb](int x, int y) {
      return lb[x] < lb[y] || (lb[x] == lb[y] && x < y);
    });
    *best = kInf;
    *index = -1;
    for (int p : order) {
      if (*index >= 0 && lb[p] >= *best) break;
      const double d = exact(pairs[p]);
      if (*index < 0 || d < *best) {
        *best = d;
        *index = p;
      }
    }
  }

  std::vector<Pair> make_pairs(const IntArray& a, const char* what) {
    std::vector<Pair> out;
    if (a.size() == 0) return out;
    if (a.ndim() != 2 || a.shape(1) != 2)
      throw std::invalid_argument(std::string(what) + " must be an (n, 2) array of bodies");
    auto r = a.unchecked<2>();
    for (py::ssize_t i = 0; i < a.shape(0); ++i) {
      const int x = static_cast<int>(r(i, 0)), y = static_cast<int>(r(i, 1));
      if (x < 0 || y < 0 || x >= n_bodies() || y >= n_bodies() || x == y)
        throw std::invalid_argument(std::string(what) + ": bad pair (" + std::to_string(x) +
                                    ", " + std::to_string(y) + ")");
      out.push_back(Pair{x, y, std::make_unique<coal::ComputeDistance>(
                                   bodies_[x].geometry.get(), bodies_[y].geometry.get())});
    }
    return out;
  }

  void place(const double* qf, const double* ql, const double* rows, py::ssize_t row_len) {
    const double* qs[2] = {qf, ql};
    for (size_t i = 0; i < models_.size(); ++i) {
      for (int j = 0; j < nq_[i]; ++j) q_[i](j) = qs[i][j];
      pinocchio::forwardKinematics(*models_[i], *data_[i], q_[i]);
    }
    for (Body& b : bodies_) {
      if (b.arm >= 0) {
        const pinocchio::SE3& M = data_[b.arm]->oMi[b.joint];
        b.world = coal::Transform3s(M.rotation(), M.translation()) * b.local;
      } else if (b.joint >= 0) {
        const double* r = rows + b.joint * row_len;
        coal::Matrix3s Rm;
        for (int i = 0; i < 3; ++i)
          for (int j = 0; j < 3; ++j) Rm(i, j) = r[3 + 3 * i + j];
        b.world = coal::Transform3s(Rm, Vec3(r[0], r[1], r[2])) * b.local;
      } else {
        continue;  // static: placed at construction
      }
      place_bound(b);
    }
  }

  static void place_bound(Body& b) {
    if (b.half) {
      b.wa = b.world.getTranslation();
      b.wb = b.world.getRotation().col(2);
    } else {
      b.wa = b.world.transform(b.bound_a);
      b.wb = b.world.transform(b.bound_b);
    }
  }

  // A lower bound of the signed distance of two bodies (their bounds' distance).
  static double lower_bound(const Body& x, const Body& y) {
    if (x.half && y.half) return -kInf;
    if (x.half || y.half) {
      const Body& h = x.half ? x : y;
      const Body& o = x.half ? y : x;
      return std::min(h.wb.dot(o.wa - h.wa), h.wb.dot(o.wb - h.wa)) - o.bound_r;
    }
    return segment_distance(x.wa, x.wb, y.wa, y.wb) - x.bound_r - y.bound_r;
  }

  // The signed distance of a pair. For a deep penetration coal's EPA can fail and return
  // -DBL_MAX ("in collision, depth unknown"); then EPA once more with 8x its iterations and
  // the default GJK guess, and if that fails too the directional depth along the line of the
  // two bounds' centres (`directional_depth`): never -inf.
  double exact(const Pair& p) {
    result_.clear();
    const Body& a = bodies_[p.a];
    const Body& b = bodies_[p.b];
    double d = (*p.distance)(a.world, b.world, request_, result_);
    if (known(d)) return d;
    coal::DistanceRequest retry = request_;
    retry.epa_max_iterations = 8 * request_.epa_max_iterations;
    retry.gjk_initial_guess = coal::GJKInitialGuess::DefaultGuess;
    result_.clear();
    d = (*p.distance)(a.world, b.world, retry, result_);
    ++epa_fallbacks_;
    return known(d) ? d : directional_depth(p);
  }

  static bool known(double d) { return std::isfinite(d) && d > -1e6; }

  // Minus the shortest translation of b along u (a's bound centre to b's; a half-space's
  // normal) that separates the pair: bisection on GJK's sign, which is reliable where the
  // shapes are apart. It is >= the penetration depth (the shortest translation in any
  // direction), so the monitor overstates a collision it cannot size, never understates it.
  double directional_depth(const Pair& p) {
    const Body& a = bodies_[p.a];
    const Body& b = bodies_[p.b];
    const auto centre = [](const Body& x) { return x.half ? x.wa : Vec3(0.5 * (x.wa + x.wb)); };
    // (a half-space's solid is n.x <= 0 of its frame: b moves out of a's along +n; a
    // half-space b moves away from a along -n)
    Vec3 u = a.half ? Vec3(a.wb) : b.half ? Vec3(-b.wb) : Vec3(centre(b) - centre(a));
    const double n = u.norm();
    u = n > 1e-12 ? Vec3(u / n) : Vec3(0.0, 0.0, 1.0);
    // far enough to separate the two bounding capsules along u
    const double reach = (a.half ? 0.0 : (a.wb - a.wa).norm() + 2.0 * a.bound_r) +
                         (b.half ? 0.0 : (b.wb - b.wa).norm() + 2.0 * b.bound_r) + 1e-3;
    coal::DistanceRequest gjk = request_;
    gjk.enable_signed_distance = false;
    const auto apart = [&](double t) {
      coal::Transform3s moved = b.world;
      moved.setTranslation(b.world.getTranslation() + t * u);
      result_.clear();
      const double d = (*p.distance)(a.world, moved, gjk, result_);
      return std::isfinite(d) && d > 0.0;
    };
    double lo = 0.0, hi = reach;
    for (int i = 0; i < 40 && hi - lo > 1e-5; ++i) {
      const double mid = 0.5 * (lo + hi);
      (apart(mid) ? hi : lo) = mid;
    }
    ++directional_depths_;
    return -hi;
  }

  double exact_below_;
  std::vector<std::unique_ptr<pinocchio::Model>> models_;
  std::vector<std::unique_ptr<pinocchio::Data>> data_;
  std::vector<int> nq_;
  std::vector<Eigen::VectorXd> q_;
  std::vector<Body> bodies_;
  std::vector<Pair> pairs_, capsule_pairs_;
  std::vector<double> d_, lb_, mesh_lb_;
  std::vector<char> exact_;
  std::vector<int> order_, mesh_order_;
  int n_rows_ = 0;
  int64_t epa_fallbacks_ = 0, directional_depths_ = 0;  // failed EPA calls, and of those the
                                                       // ones sized along a direction
  coal::DistanceRequest request_;
  coal::DistanceResult result_;
};

}  // namespace

PYBIND11_MODULE(_mesh_clearance, m) {
  m.doc() = "The ground-truth clearance monitor's tick in one call (see monitor.py).";
  m.attr("KIND_HALF") = kHalf;
  m.attr("KIND_SPHERE") = kSphere;
  m.attr("KIND_BOX") = kBox;
  m.attr("KIND_ELLIPSOID") = kEllipsoid;
  m.attr("KIND_CYLINDER") = kCylinder;
  m.attr("KIND_CONVEX") = kConvex;
  m.attr("KIND_CAPSULE") = kCapsule;
  py::class_<MeshClearance>(m, "MeshClearance")
      .def(py::init<const py::list&, const py::list&, const IntArray&, const IntArray&,
                    double>(),
           py::arg("arm_models"), py::arg("bodies"), py::arg("pairs"), py::arg("capsule_pairs"),
           py::arg("exact_below_m"))
      .def_property_readonly("n_pairs", &MeshClearance::n_pairs)
      .def_property_readonly("n_capsule_pairs", &MeshClearance::n_capsule_pairs)
      .def_property_readonly("n_bodies", &MeshClearance::n_bodies)
      .def_property_readonly("epa_fallbacks", &MeshClearance::epa_fallbacks)
      .def_property_readonly("directional_depths", &MeshClearance::directional_depths)
      .def("check", &MeshClearance::check, py::arg("q_follower"), py::arg("q_leader"),
           py::arg("rows"), py::arg("per_pair"))
      .def("nearest_points", &MeshClearance::nearest_points, py::arg("pair"))
      .def("poses", &MeshClearance::poses)
      .def("lower_bounds", &MeshClearance::lower_bounds);
}
