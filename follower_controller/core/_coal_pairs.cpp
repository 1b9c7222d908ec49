// Every (capsule, convex part) pair of a tick through coal, in one call from Python.
//
// The exact backend of follower_controller.core.distance (CoalDistance) crosses into C++
// once per tick: the segments, the packed obstacle poses and twists, and the ranges go in;
// the per-pair clearances, witness points, normals and point velocities come out in numpy
// buffers. Reading coal's results back through its Python bindings one attribute at a time
// cost ~8 us per pair; here the whole tick of 60 pairs costs ~25 us (bench_distance.py).
//
// Conventions (the same as the numpy reference in distance.py, which the tests compare):
// - capsule s: axis a_s -> b_s (coal capsule: local z, centred), radius r_s;
// - part k of obstacle part_obs[k]: world pose = obstacle pose @ local pose;
// - half-spaces (n = part z, through the part origin) in closed form, always evaluated;
// - bounded parts: skipped when the bounding-sphere lower bound exceeds the obstacle's
//   range (then the row reports that bound), else the exact signed distance: in closed
//   form for spheres and for boxes the axis misses, coal's GJK/EPA for the rest;
// - rows (segment-major, s * N + o) are reduced over the parts of each obstacle (min);
// - the witness on the robot is on the segment axis: the segment point closest to coal's
//   obstacle witness p2 (the capsule's nearest point lies on the line from it to p2), or,
//   where the axis itself is (nearly) in contact, coal's p1 + r n; the normal points from
//   the obstacle to the robot.
//
// Output columns (sd_kernel.OUT_*): d, p_robot (3), p_obstacle (3), normal (3),
// velocity (3); flags: converged, evaluated, penetrating.

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <coal/collision_data.h>
#include <coal/narrowphase/narrowphase.h>
#include <coal/shape/convex.h>
#include <coal/shape/geometric_shapes.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <vector>

namespace py = pybind11;

namespace {

constexpr int kHalf = 0, kSphere = 1, kBox = 2, kEllipsoid = 3, kCylinder = 4, kConvex = 5;
constexpr int kCols = 13;
constexpr int kErrSegments = 1, kErrRadius = 2, kErrPoses = 3, kErrRho = 4;
constexpr double kInf = std::numeric_limits<double>::infinity();

using Array = py::array_t<double, py::array::c_style>;  // construction only

// A C-contiguous 1-D or 2-D numpy array, read in place. The per-tick arguments are plain
// py::array: pybind11's array_t conversion costs ~0.4 us per argument, this check ~20 ns.
template <typename T>
struct View {
  T* p;
  py::ssize_t n0, n1;
  T& operator()(py::ssize_t i, py::ssize_t j = 0) const { return p[i * n1 + j]; }
};

template <typename T>
View<T> view(const py::array& a, int ndim, bool writable, const char* what) {
  auto* ap = py::detail::array_proxy(a.ptr());
  auto* d = py::detail::array_descriptor_proxy(ap->descr);
  using api = py::detail::npy_api;
  using Elem = std::remove_const_t<T>;
  if (ap->nd != ndim || d->type_num != py::detail::npy_format_descriptor<Elem>::value ||
      !(ap->flags & api::NPY_ARRAY_C_CONTIGUOUS_) ||
      (writable && !(ap->flags & api::NPY_ARRAY_WRITEABLE_)))
    throw std::invalid_argument(std::string(what) + " must be a C-contiguous " +
                                std::to_string(ndim) + "-D array of " +
                                py::str(py::dtype::of<Elem>()).cast<std::string>() +
                                (writable ? " (writable)" : ""));
  return {reinterpret_cast<T*>(ap->data), ap->dimensions[0], ndim > 1 ? ap->dimensions[1] : 1};
}

using In = View<const double>;
using Out = View<double>;

struct Vec {
  double x, y, z;
};

inline Vec sub(const Vec& a, const Vec& b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }
inline double dot(const Vec& a, const Vec& b) { return a.x * b.x + a.y * b.y + a.z * b.z; }

// One row of results before the reduction over parts.
struct Row {
  double d;        // clearance capsule surface <-> part [m]
  Vec pr, po, n;   // axis witness, obstacle witness, normal (obstacle -> robot)
  bool evaluated;
  bool pen;
};

struct Part {
  int kind;
  int obs;
  coal::Matrix3s local_rot;
  coal::Vec3s local_pos;
  bool identity;
  Vec centre_local;  // bounding-sphere centre (part frame)
  double radius;     // bounding-sphere radius (0 for half-spaces)
  std::shared_ptr<coal::ShapeBase> geometry;  // null for half-spaces
};

std::shared_ptr<coal::ShapeBase> make_geometry(int kind, const double* p,
                                               const py::object& mesh) {
  switch (kind) {
    case kSphere:
      return std::make_shared<coal::Sphere>(p[0]);
    case kBox:
      return std::make_shared<coal::Box>(p[0], p[1], p[2]);
    case kEllipsoid:
      return std::make_shared<coal::Ellipsoid>(p[0], p[1], p[2]);
    case kCylinder:
      return std::make_shared<coal::Cylinder>(p[0], p[1]);
    case kConvex: {
      auto vt = mesh.cast<py::tuple>();
      auto v = vt[0].cast<Array>();
      auto t = vt[1].cast<py::array_t<int64_t, py::array::c_style>>();
      if (v.ndim() != 2 || v.shape(1) != 3 || t.ndim() != 2 || t.shape(1) != 3)
        throw std::invalid_argument("a convex part needs vertices (V, 3) and triangles (T, 3)");
      auto pts = std::make_shared<std::vector<coal::Vec3s>>();
      auto vr = v.unchecked<2>();
      for (py::ssize_t i = 0; i < v.shape(0); ++i)
        pts->emplace_back(vr(i, 0), vr(i, 1), vr(i, 2));
      auto tris = std::make_shared<std::vector<coal::Triangle>>();
      auto tr = t.unchecked<2>();
      for (py::ssize_t i = 0; i < t.shape(0); ++i) {
        for (int j = 0; j < 3; ++j)
          if (tr(i, j) < 0 || tr(i, j) >= v.shape(0))
            throw std::invalid_argument("a convex part's triangle indexes a missing vertex");
        tris->emplace_back(tr(i, 0), tr(i, 1), tr(i, 2));
      }
      return std::make_shared<coal::Convex<coal::Triangle>>(
          pts, static_cast<unsigned int>(pts->size()), tris,
          static_cast<unsigned int>(tris->size()));
    }
    default:
      throw std::invalid_argument("unknown part kind " + std::to_string(kind));
  }
}

// Rotation taking +z to u = d / |d| (shortest arc; identity for zero length), as
// distance._rotation_z_to_rows.
coal::Matrix3s rotation_z_to(double d0, double d1, double d2, double length) {
  coal::Matrix3s m;
  if (length <= 1e-12) {
    m.setIdentity();
    return m;
  }
  const double ux = d0 / length, uy = d1 / length, uz = d2 / length;
  if (uz < -1.0 + 1e-9) {
    m << 1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0;
    return m;
  }
  const double k = 1.0 / (1.0 + uz), kx = ux * k;
  m << 1.0 - ux * kx, -uy * kx, ux, -uy * kx, 1.0 - uy * uy * k, uy, -ux, -uy, uz;
  return m;
}

class PairSet {
 public:
  // kinds (K,), params (K, 4), local poses (K, 4, 4), part -> obstacle (K,), bounding-sphere
  // centres (K, 3) and radii (K,) in the part frames, meshes: (vertices, triangles) of each
  // kConvex part, else None; n_obs obstacles.
  PairSet(py::array_t<int64_t, py::array::c_style> kinds, Array params, Array local_poses,
          py::array_t<int64_t, py::array::c_style> part_obs, Array centre, Array radius,
          py::list meshes, int n_obs)
      : n_obs_(n_obs) {
    const py::ssize_t k = kinds.shape(0);
    if (params.ndim() != 2 || params.shape(0) != k || params.shape(1) != 4 ||
        local_poses.ndim() != 3 || local_poses.shape(0) != k || part_obs.shape(0) != k ||
        centre.ndim() != 2 || centre.shape(0) != k || radius.shape(0) != k ||
        static_cast<py::ssize_t>(meshes.size()) != k)
      throw std::invalid_argument("PairSet: inconsistent part arrays");
    auto kr = kinds.unchecked<1>();
    auto pr = params.unchecked<2>();
    auto lp = local_poses.unchecked<3>();
    auto po = part_obs.unchecked<1>();
    auto cr = centre.unchecked<2>();
    auto rr = radius.unchecked<1>();
    for (py::ssize_t i = 0; i < k; ++i) {
      Part p;
      p.kind = static_cast<int>(kr(i));
      p.obs = static_cast<int>(po(i));
      if (p.obs < 0 || p.obs >= n_obs) throw std::invalid_argument("PairSet: bad part_obs");
      p.identity = true;
      for (int r = 0; r < 3; ++r) {
        for (int c = 0; c < 3; ++c) {
          p.local_rot(r, c) = lp(i, r, c);
          if (lp(i, r, c) != (r == c ? 1.0 : 0.0)) p.identity = false;
        }
        p.local_pos(r) = lp(i, r, 3);
        if (lp(i, r, 3) != 0.0) p.identity = false;
      }
      p.centre_local = {cr(i, 0), cr(i, 1), cr(i, 2)};
      p.radius = rr(i);
      double par[4] = {pr(i, 0), pr(i, 1), pr(i, 2), pr(i, 3)};
      if (p.kind != kHalf) p.geometry = make_geometry(p.kind, par, meshes[i]);
      parts_.push_back(std::move(p));
    }
    request_.enable_signed_distance = true;
    request_.gjk_initial_guess = coal::GJKInitialGuess::CachedGuess;
  }

  // Every (segment, obstacle) row in fresh arrays, returned as result_type(distance,
  // point_robot, point_obstacle, normal, seg_index, obs_index, converged, evaluated,
  // penetrating, point_obstacle_velocity) (distance.PairDistances); an int error code on
  // bad inputs.
  py::object update_result(py::array a, py::array b, py::array r, py::array obuf,
                           bool use_twist, py::array rho, bool use_rho, py::object result_type,
                           py::object seg_index, py::object obs_index) {
    const In ob = view<const double>(obuf, 2, false, "obuf");
    const int err = tick(a, b, r, ob, rho, use_rho);
    if (err) return py::int_(err);
    const py::ssize_t n = static_cast<py::ssize_t>(n_seg_) * n_obs_;
    // one row block and one flag block; the fields are column views of them
    py::array_t<double> rows({n, py::ssize_t(kCols)});
    py::array_t<bool> flags({n, py::ssize_t(3)});
    const Out o{rows.mutable_data(), n, kCols};
    bool* f = flags.mutable_data();
    for (py::ssize_t i = 0; i < n; ++i) {
      const Row& x = reduced_[i];
      write(o, static_cast<int>(i), x, ob, use_twist, static_cast<int>(i % n_obs_));
      f[3 * i] = f[3 * i + 1] = x.evaluated;  // exact results: converged where evaluated
      f[3 * i + 2] = x.pen;
    }
    const py::ssize_t rs = kCols * sizeof(double);
    auto col = [&](int c, int width) {
      double* p0 = o.p + c;
      if (width == 1) return py::array(py::dtype::of<double>(), {n}, {rs}, p0, rows);
      return py::array(py::dtype::of<double>(), {n, py::ssize_t(width)},
                       {rs, py::ssize_t(sizeof(double))}, p0, rows);
    };
    auto flag = [&](int c) {
      return py::array(py::dtype::of<bool>(), {n}, {py::ssize_t(3)}, f + c, flags);
    };
    py::tuple fields = py::make_tuple(col(0, 1), col(1, 3), col(4, 3), col(7, 3), seg_index,
                                      obs_index, flag(0), flag(1), flag(2), col(10, 3));
    static py::object tuple_new = py::module_::import("builtins").attr("tuple").attr("__new__");
    return tuple_new(result_type, fields);
  }

  // Only the rows with d <= range, compacted into out (>= K, 13) and index (>= K, 2)
  // (segment, obstacle) in row order. Returns (error code, K, smallest d over all rows).
  py::tuple near(py::array a, py::array b, py::array r, py::array obuf, bool use_twist,
                 py::array rho, bool use_rho, py::array out, py::array index) {
    const In ob = view<const double>(obuf, 2, false, "obuf");
    const int err = tick(a, b, r, ob, rho, use_rho);
    if (err) return py::make_tuple(err, 0, std::nan(""));
    const int n_rows = n_seg_ * n_obs_;
    const Out o = view<double>(out, 2, true, "out");
    const View<int64_t> ix = view<int64_t>(index, 2, true, "index");
    if (o.n0 < n_rows || o.n1 != kCols || ix.n0 < n_rows || ix.n1 != 2)
      throw std::invalid_argument("PairSet.near: output buffers too small");
    double min_d = kInf;
    int count = 0;
    for (int row = 0; row < n_rows; ++row) {
      const Row& x = reduced_[row];
      if (x.d < min_d) min_d = x.d;
      const int obs = row % n_obs_;
      if (use_rho && !(x.d <= rho_(obs))) continue;
      write(o, count, x, ob, use_twist, obs);
      ix(count, 0) = row / n_obs_;
      ix(count, 1) = obs;
      ++count;
    }
    return py::make_tuple(0, count, min_d);
  }

 private:
  void write(const Out& o, int i, const Row& x, const In& ob, bool use_twist, int obs) const {
    o(i, 0) = x.d;
    o(i, 1) = x.pr.x, o(i, 2) = x.pr.y, o(i, 3) = x.pr.z;
    o(i, 4) = x.po.x, o(i, 5) = x.po.y, o(i, 6) = x.po.z;
    o(i, 7) = x.n.x, o(i, 8) = x.n.y, o(i, 9) = x.n.z;
    double v[3] = {0.0, 0.0, 0.0};
    if (use_twist) {
      // obuf: 4 rows of pose per obstacle, then the linear velocities, then the angular
      const double* t = ob.p + 16 * n_obs_;
      const double* lin = t + 3 * obs;
      const double* ang = t + 3 * (n_obs_ + obs);
      const double rx = x.po.x - ob(4 * obs, 3), ry = x.po.y - ob(4 * obs + 1, 3),
                   rz = x.po.z - ob(4 * obs + 2, 3);
      v[0] = lin[0] + (ang[1] * rz - ang[2] * ry);
      v[1] = lin[1] + (ang[2] * rx - ang[0] * rz);
      v[2] = lin[2] + (ang[0] * ry - ang[1] * rx);
    }
    o(i, 10) = v[0], o(i, 11) = v[1], o(i, 12) = v[2];
  }

  int check(const In& a, const In& b, const In& r, const In& ob, bool use_rho) const {
    for (py::ssize_t i = 0; i < a.n0; ++i)
      for (int j = 0; j < 3; ++j)
        if (!std::isfinite(a(i, j)) || !std::isfinite(b(i, j))) return kErrSegments;
    for (py::ssize_t i = 0; i < r.n0; ++i)
      if (!std::isfinite(r(i))) return kErrSegments;
    for (py::ssize_t i = 0; i < r.n0; ++i)
      if (r(i) < 0.0) return kErrRadius;
    for (int i = 0; i < 16 * n_obs_; ++i)
      if (!std::isfinite(ob.p[i])) return kErrPoses;
    if (use_rho)
      for (py::ssize_t i = 0; i < rho_.n0; ++i)
        if (std::isnan(rho_(i))) return kErrRho;
    return 0;
  }

  // Evaluates every (segment, part) row and reduces them into reduced_.
  int tick(const py::array& a_arr, const py::array& b_arr, const py::array& r_arr,
           const In& ob, const py::array& rho, bool use_rho) {
    const In a = view<const double>(a_arr, 2, false, "seg_a");
    const In b = view<const double>(b_arr, 2, false, "seg_b");
    const In r = view<const double>(r_arr, 1, false, "radius");
    const int n_seg = static_cast<int>(a.n0);
    if (a.n1 != 3 || b.n0 != n_seg || b.n1 != 3 || r.n0 != n_seg)
      throw std::invalid_argument("seg_a, seg_b must be (S, 3) and radius (S,)");
    if (ob.n1 != 4 || ob.n0 < 4 * n_obs_ + (6 * n_obs_ + 3) / 4)
      throw std::invalid_argument("PairSet: obstacle buffer of the wrong shape");
    if (use_rho) {
      rho_ = view<const double>(rho, 1, false, "rho");
      if (rho_.n0 != n_obs_) throw std::invalid_argument("PairSet: one range per obstacle");
    }
    const int err = check(a, b, r, ob, use_rho);
    if (err) return err;
    place_parts(ob);
    if (n_seg != n_seg_) resize(n_seg);
    const int n_parts = static_cast<int>(parts_.size());
    reduced_.resize(static_cast<size_t>(n_seg) * n_obs_);
    filled_.assign(static_cast<size_t>(n_seg) * n_obs_, 0);
    for (int s = 0; s < n_seg; ++s) {
      const Vec pa{a(s, 0), a(s, 1), a(s, 2)}, pb{b(s, 0), b(s, 1), b(s, 2)};
      const Vec dv = sub(pb, pa);
      const double l2 = dot(dv, dv);
      const double inv_l2 = l2 > 1e-18 ? 1.0 / l2 : 0.0;
      const double rs = r(s);
      bool placed = false;
      for (int k = 0; k < n_parts; ++k) {
        const Part& part = parts_[k];
        const int obs = part.obs;
        Row x;
        if (part.kind == kHalf) {
          x = halfspace(k, pa, pb, rs);
        } else {
          // bounding-sphere lower bound (distance._broad_phase)
          const Vec c = centre_[k];
          const Vec w = sub(c, pa);
          double t = dot(w, dv) * inv_l2;
          t = t < 0.0 ? 0.0 : (t > 1.0 ? 1.0 : t);
          const Vec near{pa.x + t * dv.x, pa.y + t * dv.y, pa.z + t * dv.z};
          const Vec diff = sub(near, c);
          const double dist = std::sqrt(dot(diff, diff));
          const double bound = dist - part.radius - rs;
          if (use_rho && !(bound <= rho_(obs))) {
            Vec dir{0.0, 0.0, 1.0};
            if (dist > 1e-12) dir = {diff.x / dist, diff.y / dist, diff.z / dist};
            const double d_axis = bound + rs;
            x = Row{bound, near,
                    {near.x - dir.x * d_axis, near.y - dir.y * d_axis, near.z - dir.z * d_axis},
                    dir, false, false};
          } else {
            if (part.kind == kSphere) {
              x = sphere(k, pa, dv, inv_l2, rs);
            } else if (!(part.kind == kBox && box(k, pa, dv, rs, x))) {
              if (!placed) {
                place_capsule(s, pa, dv, std::sqrt(l2), rs);
                placed = true;
              }
              x = exact(s, k, pa, dv, inv_l2, rs);
            }
          }
        }
        const size_t row = static_cast<size_t>(s) * n_obs_ + obs;
        if (!filled_[row] || x.d < reduced_[row].d) {
          reduced_[row] = x;
          filled_[row] = 1;
        }
      }
    }
    return 0;
  }

  void resize(int n_seg) {
    n_seg_ = n_seg;
    capsules_.assign(n_seg, coal::Capsule(0.1, 1.0));
    capsule_tf_.assign(n_seg, coal::Transform3s());
    // one GJK solver per pair: it keeps the pair's last result as its warm start
    solvers_.clear();
    for (size_t i = 0; i < static_cast<size_t>(n_seg) * parts_.size(); ++i)
      solvers_.push_back(std::make_unique<coal::GJKSolver>(request_));
  }

  void place_parts(const In& ob) {
    const size_t n_parts = parts_.size();
    part_tf_.resize(n_parts);
    centre_.resize(n_parts);
    for (size_t k = 0; k < n_parts; ++k) {
      const Part& part = parts_[k];
      const int r0 = 4 * part.obs;
      coal::Matrix3s rot;
      coal::Vec3s pos;
      for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j) rot(i, j) = ob(r0 + i, j);
        pos(i) = ob(r0 + i, 3);
      }
      if (!part.identity) {
        pos = rot * part.local_pos + pos;
        rot = rot * part.local_rot;
      }
      part_tf_[k].setRotation(rot);
      part_tf_[k].setTranslation(pos);
      const Vec& cl = part.centre_local;
      centre_[k] = {rot(0, 0) * cl.x + rot(0, 1) * cl.y + rot(0, 2) * cl.z + pos(0),
                    rot(1, 0) * cl.x + rot(1, 1) * cl.y + rot(1, 2) * cl.z + pos(1),
                    rot(2, 0) * cl.x + rot(2, 1) * cl.y + rot(2, 2) * cl.z + pos(2)};
    }
  }

  void place_capsule(int s, const Vec& pa, const Vec& dv, double length, double rs) {
    coal::Capsule& cap = capsules_[s];
    cap.radius = rs;
    cap.halfLength = 0.5 * length;
    capsule_tf_[s].setRotation(rotation_z_to(dv.x, dv.y, dv.z, length));
    capsule_tf_[s].setTranslation(
        coal::Vec3s(pa.x + 0.5 * dv.x, pa.y + 0.5 * dv.y, pa.z + 0.5 * dv.z));
  }

  // Segment <-> half-space in closed form (distance._halfspace_rows).
  Row halfspace(int k, const Vec& pa, const Vec& pb, double rs) const {
    const coal::Matrix3s& rot = part_tf_[k].getRotation();
    const coal::Vec3s& org = part_tf_[k].getTranslation();
    const Vec n{rot(0, 2), rot(1, 2), rot(2, 2)};
    const Vec o{org(0), org(1), org(2)};
    const double za = dot(sub(pa, o), n), zb = dot(sub(pb, o), n);
    const double wa = za < zb - 1e-12 ? 1.0 : (zb < za - 1e-12 ? 0.0 : 0.5);
    const Vec p{wa * pa.x + (1.0 - wa) * pb.x, wa * pa.y + (1.0 - wa) * pb.y,
                wa * pa.z + (1.0 - wa) * pb.z};
    const double d = za < zb ? za : zb;
    return Row{d - rs, p, {p.x - d * n.x, p.y - d * n.y, p.z - d * n.z}, n, true, d < 0.0};
  }

  // Capsule <-> sphere in closed form (exact, penetration included): the axis point closest
  // to the centre c, pr, and d = |pr - c| - R - r.
  Row sphere(int k, const Vec& pa, const Vec& dv, double inv_l2, double rs) const {
    const Vec& c = centre_[k];  // a sphere's bounding sphere is itself
    const double big_r = parts_[k].radius;
    double t = dot(sub(c, pa), dv) * inv_l2;
    t = t < 0.0 ? 0.0 : (t > 1.0 ? 1.0 : t);
    const Vec pr{pa.x + t * dv.x, pa.y + t * dv.y, pa.z + t * dv.z};
    const Vec v = sub(pr, c);
    const double vn = std::sqrt(dot(v, v));
    Vec n;
    if (vn > 1e-12) {
      n = {v.x / vn, v.y / vn, v.z / vn};
    } else {  // the axis through the centre: any direction across the axis
      const Vec e = std::fabs(dv.x) < std::fabs(dv.z) ? Vec{1.0, 0.0, 0.0} : Vec{0.0, 0.0, 1.0};
      Vec m{dv.y * e.z - dv.z * e.y, dv.z * e.x - dv.x * e.z, dv.x * e.y - dv.y * e.x};
      const double mn = std::sqrt(dot(m, m));
      n = mn > 1e-12 ? Vec{m.x / mn, m.y / mn, m.z / mn} : Vec{0.0, 0.0, 1.0};
    }
    const double d_axis = vn - big_r;
    return Row{d_axis - rs, pr, {c.x + big_r * n.x, c.y + big_r * n.y, c.z + big_r * n.z}, n,
               true, d_axis < 0.0};
  }

  // Capsule <-> box in closed form when the axis misses the box (else false: GJK/EPA).
  // In the box frame the squared distance of the axis point p0 + t d to the box is
  // sum_i max(|p0_i + t d_i| - h_i, 0)^2: convex and piecewise quadratic in t, with breaks
  // where a coordinate crosses +-h_i; its minimum is that of the pieces' minima.
  bool box(int k, const Vec& pa, const Vec& dv, double rs, Row& x) const {
    const coal::Matrix3s& rot = part_tf_[k].getRotation();
    const coal::Vec3s& org = part_tf_[k].getTranslation();
    const coal::Box& bx = static_cast<const coal::Box&>(*parts_[k].geometry);
    double p0[3], d[3], h[3];
    const Vec w = sub(pa, Vec{org(0), org(1), org(2)});
    for (int i = 0; i < 3; ++i) {
      p0[i] = rot(0, i) * w.x + rot(1, i) * w.y + rot(2, i) * w.z;
      d[i] = rot(0, i) * dv.x + rot(1, i) * dv.y + rot(2, i) * dv.z;
      h[i] = bx.halfSide(i);
    }
    double brk[8];
    int nb = 0;
    brk[nb++] = 0.0;
    for (int i = 0; i < 3; ++i) {
      if (d[i] == 0.0) continue;
      for (double sgn : {-1.0, 1.0}) {
        const double t = (sgn * h[i] - p0[i]) / d[i];
        if (t > 0.0 && t < 1.0) brk[nb++] = t;
      }
    }
    brk[nb++] = 1.0;
    std::sort(brk, brk + nb);
    double best_f = kInf, best_t = 0.0;
    for (int j = 0; j + 1 < nb; ++j) {
      const double lo = brk[j], hi = brk[j + 1], mid = 0.5 * (lo + hi);
      double qa = 0.0, qb = 0.0;  // the piece: sum over the outside axes of (c_i + t d_i)^2
      for (int i = 0; i < 3; ++i) {
        const double xm = p0[i] + mid * d[i];
        const double ci = xm > h[i] ? p0[i] - h[i] : (xm < -h[i] ? p0[i] + h[i] : 0.0);
        if (ci == 0.0 && xm >= -h[i] && xm <= h[i]) continue;
        qa += d[i] * d[i];
        qb += ci * d[i];
      }
      double t = qa > 0.0 ? -qb / qa : lo;
      t = t < lo ? lo : (t > hi ? hi : t);
      double f = 0.0;
      for (int i = 0; i < 3; ++i) {
        const double xi = p0[i] + t * d[i];
        const double e = xi > h[i] ? xi - h[i] : (xi < -h[i] ? -h[i] - xi : 0.0);
        f += e * e;
      }
      if (f < best_f) best_f = f, best_t = t;
    }
    const double d_axis = std::sqrt(best_f);
    if (!(d_axis > 1e-9)) return false;  // the axis touches or enters the box
    double q[3];
    for (int i = 0; i < 3; ++i) {
      const double xi = p0[i] + best_t * d[i];
      q[i] = xi > h[i] ? h[i] : (xi < -h[i] ? -h[i] : xi);
    }
    const Vec po{rot(0, 0) * q[0] + rot(0, 1) * q[1] + rot(0, 2) * q[2] + org(0),
                 rot(1, 0) * q[0] + rot(1, 1) * q[1] + rot(1, 2) * q[2] + org(1),
                 rot(2, 0) * q[0] + rot(2, 1) * q[1] + rot(2, 2) * q[2] + org(2)};
    const Vec pr{pa.x + best_t * dv.x, pa.y + best_t * dv.y, pa.z + best_t * dv.z};
    const Vec v = sub(pr, po);
    const double vn = std::sqrt(dot(v, v));
    x = Row{vn - rs, pr, po, {v.x / vn, v.y / vn, v.z / vn}, true, false};
    return true;
  }

  // Capsule s <-> bounded part k with coal (distance.CoalDistance._exact_rows).
  Row exact(int s, int k, const Vec& pa, const Vec& dv, double inv_l2, double rs) {
    // GJK (EPA when they overlap) on the shape types themselves: coal's templates,
    // compiled here, without the dispatch and result bookkeeping of coal::distance (spheres
    // never come here: `sphere`)
    const coal::GJKSolver& solver = *solvers_[s * parts_.size() + k];
    const coal::Capsule& cap = capsules_[s];
    const coal::Transform3s& tc = capsule_tf_[s];
    const coal::Transform3s& tp = part_tf_[k];
    const coal::ShapeBase& g = *parts_[k].geometry;
    coal::Vec3s q1, q2, nc;
    double d;
    switch (parts_[k].kind) {
      case kBox:
        d = solver.shapeDistance(cap, tc, static_cast<const coal::Box&>(g), tp, true, q1, q2,
                                 nc);
        break;
      case kEllipsoid:
        d = solver.shapeDistance(cap, tc, static_cast<const coal::Ellipsoid&>(g), tp, true, q1,
                                 q2, nc);
        break;
      case kCylinder:
        d = solver.shapeDistance(cap, tc, static_cast<const coal::Cylinder&>(g), tp, true, q1,
                                 q2, nc);
        break;
      default:
        d = solver.shapeDistance(cap, tc, static_cast<const coal::Convex<coal::Triangle>&>(g),
                                 tp, true, q1, q2, nc);
    }
    const Vec p2{q2(0), q2(1), q2(2)};
    Vec pr, n;
    if (d < 1e-6 - rs) {
      // the axis is (nearly) in contact: p2 - p1 = d n_coal, n_coal from the capsule to the
      // obstacle, axis point = p1 + r n with n = -n_coal
      n = {-nc(0), -nc(1), -nc(2)};
      pr = {q1(0) + rs * n.x, q1(1) + rs * n.y, q1(2) + rs * n.z};
    } else {
      double u = dot(sub(p2, pa), dv) * inv_l2;
      u = u < 0.0 ? 0.0 : (u > 1.0 ? 1.0 : u);
      pr = {pa.x + u * dv.x, pa.y + u * dv.y, pa.z + u * dv.z};
      const Vec v = sub(pr, p2);
      const double vn = std::sqrt(dot(v, v));
      const double k = 1.0 / (vn > 1e-300 ? vn : 1e-300);
      n = {v.x * k, v.y * k, v.z * k};
      // p2 is a point of the obstacle: |pr - p2| - r bounds the distance from above too,
      // tighter where GJK stopped early (distance._axis_witness)
      const double tight = vn - rs;
      if (d > 0.0 && tight > 0.0 && tight < d) d = tight;
    }
    return Row{d, pr, p2, n, true, d + rs < 0.0};
  }

  int n_obs_;
  int n_seg_ = -1;
  In rho_{nullptr, 0, 1};  // the ranges of the current tick
  std::vector<Part> parts_;
  std::vector<coal::Transform3s> part_tf_;
  std::vector<Vec> centre_;
  std::vector<coal::Capsule> capsules_;
  std::vector<coal::Transform3s> capsule_tf_;
  std::vector<std::unique_ptr<coal::GJKSolver>> solvers_;  // s * K + k
  std::vector<Row> reduced_;
  std::vector<char> filled_;
  coal::DistanceRequest request_;
};

// A float64 C-contiguous ndarray of n elements (any shape with that size), or null.
const double* exact_array(PyObject* o, py::ssize_t n) {
  if (!py::detail::npy_api::get().PyArray_Check_(o)) return nullptr;
  auto* ap = py::detail::array_proxy(o);
  auto* d = py::detail::array_descriptor_proxy(ap->descr);
  if (d->type_num != py::detail::npy_api::NPY_DOUBLE_ ||
      !(ap->flags & py::detail::npy_api::NPY_ARRAY_C_CONTIGUOUS_))
    return nullptr;
  py::ssize_t size = 1;
  for (int i = 0; i < ap->nd; ++i) size *= ap->dimensions[i];
  return size == n ? reinterpret_cast<const double*>(ap->data) : nullptr;
}

// Pack the poses and twists of a list of distance.PosedObstacle tuples (id, shape, pose
// (4, 4), linear velocity (3,) or None, angular velocity (3,) or None) into obuf (the
// `_Packed` layout). Returns 1 if any velocity was given (the missing ones are zero), 0 if
// none, -1 if an item is not in that exact form (float64 C-contiguous arrays; the caller
// then packs with numpy, which converts and reports what is wrong), -2 if key (a list of
// (id, shape), or None: not checked) is not the list's (id, shape) sequence.
int pack_obstacles(py::list obstacles, py::array obuf, py::object key) {
  const py::ssize_t n = PyList_GET_SIZE(obstacles.ptr());
  PyObject* kl = key.ptr();
  if (kl != Py_None && (!PyList_Check(kl) || PyList_GET_SIZE(kl) != n)) return -2;
  const Out ob = view<double>(obuf, 2, true, "obuf");
  if (ob.n1 != 4 || ob.n0 < 4 * n + (6 * n + 3) / 4)
    throw std::invalid_argument("pack_obstacles: obuf of the wrong shape");
  double* twist = ob.p + 16 * n;
  int any = 0;
  for (py::ssize_t i = 0; i < n; ++i) {
    PyObject* t = PyList_GET_ITEM(obstacles.ptr(), i);
    if (!PyTuple_Check(t) || PyTuple_GET_SIZE(t) < 5) return -1;
    if (kl != Py_None) {  // the obstacle set of the packed layout: (id, shape) per obstacle
      PyObject* k = PyList_GET_ITEM(kl, i);
      if (!PyTuple_Check(k) || PyTuple_GET_SIZE(k) != 2) return -2;
      for (int j = 0; j < 2; ++j) {
        const int eq = PyObject_RichCompareBool(PyTuple_GET_ITEM(t, j), PyTuple_GET_ITEM(k, j),
                                                Py_EQ);
        if (eq < 0) throw py::error_already_set();
        if (!eq) return -2;
      }
    }
    const double* pose = exact_array(PyTuple_GET_ITEM(t, 2), 16);
    if (!pose) return -1;
    std::copy(pose, pose + 16, ob.p + 16 * i);
    for (int j = 0; j < 2; ++j) {
      PyObject* v = PyTuple_GET_ITEM(t, 3 + j);
      double* dst = twist + 3 * (j * n + i);
      if (v == Py_None) {
        dst[0] = dst[1] = dst[2] = 0.0;
        continue;
      }
      const double* src = exact_array(v, 3);
      if (!src) return -1;
      std::copy(src, src + 3, dst);
      any = 1;
    }
  }
  return any;
}

}  // namespace

PYBIND11_MODULE(_coal_pairs, m) {
  m.doc() = "All (capsule, convex part) pairs of a tick through coal (see distance.py).";
  m.attr("KIND_HALF") = kHalf;
  m.attr("KIND_SPHERE") = kSphere;
  m.attr("KIND_BOX") = kBox;
  m.attr("KIND_ELLIPSOID") = kEllipsoid;
  m.attr("KIND_CYLINDER") = kCylinder;
  m.attr("KIND_CONVEX") = kConvex;
  m.def("pack_obstacles", &pack_obstacles, py::arg("obstacles"), py::arg("obuf").noconvert(),
        py::arg("key") = py::none());
  py::class_<PairSet>(m, "PairSet")
      .def(py::init<py::array_t<int64_t, py::array::c_style>, Array, Array,
                    py::array_t<int64_t, py::array::c_style>, Array, Array, py::list, int>(),
           py::arg("kinds"), py::arg("params"), py::arg("local_poses"), py::arg("part_obs"),
           py::arg("centre"), py::arg("radius"), py::arg("meshes"), py::arg("n_obs"))
      .def("update_result", &PairSet::update_result)
      .def("near", &PairSet::near, py::arg("a"), py::arg("b"), py::arg("r"), py::arg("obuf"),
           py::arg("use_twist"), py::arg("rho"), py::arg("use_rho"),
           py::arg("out").noconvert(), py::arg("index").noconvert());
}
