// The shapes of the steepest-descent estimator at a point of a part's frame (thesis ch. 4).
//
// The implicit functions of follower_controller.core.shapes (4.1-4.6, 4.19-4.28) and what the
// descent needs of them: Z and grad Z of the quadric, superellipsoid and intersection parts,
// the forces (4.10, 4.13, 4.14) on quadric parts with edges and corners treated exactly, the
// depth of a point in a part and the deepest point of a segment (the penetration check).
// Included by _sd_estimator.cpp only.
#pragma once

#include <Eigen/Core>

#include <algorithm>
#include <cmath>
#include <limits>
#include <tuple>
#include <utility>
#include <vector>

namespace sd {

using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;
using Mat4 = Eigen::Matrix4d;

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kGolden = 0.6180339887498949;  // (sqrt 5 - 1) / 2

enum class Kind { kHalfSpace, kQuadric, kSuperellipsoid, kIntersection };
enum class ChildType { kHalfSpace, kSphere, kEllipsoid, kSuperellipsoid, kBox, kCylinder };

inline double sign(double x) { return x > 0.0 ? 1.0 : (x < 0.0 ? -1.0 : 0.0); }

// Z = max_i t_i of up to three folded quadric terms t_i = c_i (sum_j w_ij x_j^2 - 1)
// (shapes.QuadricBatch): sphere, ellipsoid (1 term), cylinder (2), box (3).
struct Quadric {
  Mat3 weight = Mat3::Zero();  // row i: the weights w_ij of term i
  Vec3 coef = Vec3::Zero();    // c_i (fold factor included); 0: unused slot
  Vec3 bias = Vec3::Zero();
  Vec3 size = Vec3::Zero();    // smallest semi-axis of term i [m]
  Mat3 axis = Mat3::Zero();    // row i: unit axis of that semi-axis
  int n_terms = 0;
};

// The gauge of nested p-norms (shapes.SuperellipsoidBatch).
struct Superellipsoid {
  Vec3 inv_a = Vec3::Zero();  // 1 / semi-axes [1/m]
  double scale = 0.0;         // min semi-axis [m]
  double p1 = 2.0, p2 = 2.0;  // 2 / e1, 2 / e2
  Vec3 axis = Vec3::UnitZ();  // fallback direction at the centre
};

// A primitive child of an intersection composite, in the part frame.
struct Child {
  ChildType type = ChildType::kHalfSpace;
  Mat3 rot = Mat3::Identity();
  Vec3 pos = Vec3::Zero();
  double par[5] = {0.0, 0.0, 0.0, 0.0, 0.0};  // sizes [m] (and e1, e2 of a superellipsoid)
};

struct Part {
  int obs = 0;  // index of its obstacle
  Kind kind = Kind::kHalfSpace;
  bool composed = false;  // local pose != identity
  Mat4 local = Mat4::Identity();
  Vec3 centre = Vec3::Zero();  // bounding sphere, part frame
  double radius = 0.0;         // [m] (0 for half-spaces)
  Quadric quad;
  Superellipsoid super;
  std::vector<Child> children;
};

// Z, grad Z of a sphere / ellipsoid / superellipsoid / box / cylinder child at a point of
// its frame (shapes.evaluate_local, thesis 4.1).
struct Value {
  double z;
  Vec3 grad;
};

// p-norm of (a, b) >= 0 and its partials (shapes._pnorm_grad_rows).
struct PNorm {
  double n, da, db;
};
inline PNorm pnorm(double a, double b, double p) {
  const double m = std::max(a, b);
  if (!(m > 0.0)) return {m, 0.0, 0.0};
  const double ta = a / m, tb = b / m;
  const double n = std::pow(std::pow(ta, p) + std::pow(tb, p), 1.0 / p);
  const double pm1 = p - 1.0;
  return {m * n, std::pow(ta / n, pm1), std::pow(tb / n, pm1)};
}

// Superellipsoid Z = s (g^2 - 1) / 2 with the gauge g = ||(||(x/a0, y/a1)||_p2, z/a2)||_p1
// and its gradient.
inline Value superellipsoid_value(const Vec3& inv_a, double s, double p1, double p2,
                                  const Vec3& x) {
  const PNorm r = pnorm(std::abs(x.x()) * inv_a.x(), std::abs(x.y()) * inv_a.y(), p2);
  const PNorm g = pnorm(r.n, std::abs(x.z()) * inv_a.z(), p1);
  const double sg = s * g.n;
  return {0.5 * s * (g.n * g.n - 1.0),
          Vec3(sg * (g.da * r.da * sign(x.x()) * inv_a.x()),
               sg * (g.da * r.db * sign(x.y()) * inv_a.y()),
               sg * (g.db * sign(x.z()) * inv_a.z()))};
}

// Z1(b0, b1) = b0 + b1 + |b0 - b1| and its partials phi, 2 - phi (4.4, 4.21-4.26).
struct Fold {
  double z, d0, d1;
};
inline Fold fold_z1(double b0, double b1) {
  const double diff = b0 - b1;
  const double phi = 1.0 + sign(diff);
  return {b0 + b1 + std::abs(diff), phi, 2.0 - phi};
}

inline Value child_value(const Child& c, const Vec3& x) {
  switch (c.type) {
    case ChildType::kHalfSpace:
      return {x.z(), Vec3::UnitZ()};
    case ChildType::kSphere:
    case ChildType::kEllipsoid: {
      Vec3 inv;
      double s;
      if (c.type == ChildType::kSphere) {
        inv.setConstant(1.0 / (c.par[0] * c.par[0]));
        s = c.par[0];
      } else {
        inv = Vec3(1.0 / (c.par[0] * c.par[0]), 1.0 / (c.par[1] * c.par[1]),
                   1.0 / (c.par[2] * c.par[2]));
        s = std::min(c.par[0], std::min(c.par[1], c.par[2]));
      }
      const double q = x.x() * x.x() * inv.x() + x.y() * x.y() * inv.y() + x.z() * x.z() * inv.z();
      return {0.5 * s * (q - 1.0), Vec3(s * x.x() * inv.x(), s * x.y() * inv.y(),
                                        s * x.z() * inv.z())};
    }
    case ChildType::kSuperellipsoid: {
      const Vec3 inv(1.0 / c.par[0], 1.0 / c.par[1], 1.0 / c.par[2]);
      const double s = std::min(c.par[0], std::min(c.par[1], c.par[2]));
      return superellipsoid_value(inv, s, 2.0 / c.par[3], 2.0 / c.par[4], x);
    }
    case ChildType::kBox: {
      // the Z1 fold of the three slabs (4.27-4.28): b_i = (x_i^2 - h_i^2) / (2 h_i)
      const Vec3 h(0.5 * c.par[0], 0.5 * c.par[1], 0.5 * c.par[2]);
      const double b0 = (x.x() * x.x() - h.x() * h.x()) / (2.0 * h.x());
      const double b1 = (x.y() * x.y() - h.y() * h.y()) / (2.0 * h.y());
      const double b2 = (x.z() * x.z() - h.z() * h.z()) / (2.0 * h.z());
      const Fold f12 = fold_z1(b1, b2);
      const Fold f = fold_z1(b0, f12.z);
      return {f.z, Vec3(f.d0 * (x.x() / h.x()), f.d1 * f12.d0 * (x.y() / h.y()),
                        f.d1 * f12.d1 * (x.z() / h.z()))};
    }
    case ChildType::kCylinder:
    default: {
      // Z1(radial term, slab)
      const double rr = c.par[0], hh = 0.5 * c.par[1];
      const double i0 = 1.0 / (rr * rr);
      const double br = 0.5 * rr * ((x.x() * x.x() + x.y() * x.y()) * i0 - 1.0);
      const double bz = (x.z() * x.z() - hh * hh) / (2.0 * hh);
      const Fold f = fold_z1(br, bz);
      return {f.z, Vec3(f.d0 * (rr * x.x() * i0), f.d0 * (rr * x.y() * i0),
                        f.d1 * (x.z() / hh))};
    }
  }
}

// The folded terms of a quadric part at x: q_i = sum_j w_ij x_j^2, t_i = c_i q_i + bias_i.
struct Terms {
  Vec3 q, t;
};
inline Terms quadric_terms(const Quadric& qd, const Vec3& x) {
  const Vec3 xx = x.cwiseProduct(x);
  Terms out;
  out.q = qd.weight * xx;
  out.t = out.q.cwiseProduct(qd.coef) + qd.bias;
  return out;
}

// One term's unit normal and Newton distance zeta = t / |grad t| (unused slots: invalid,
// zero normal, zeta = -inf).
struct Term {
  double grad_norm = 0.0;
  bool valid = false;
  Vec3 n = Vec3::Zero();
  double zeta = -kInf;
};
inline Term quadric_term(const Quadric& qd, int i, double t, const Vec3& x) {
  Term out;
  if (i >= qd.n_terms) return out;
  const Vec3 g = (2.0 * qd.coef[i]) * qd.weight.row(i).transpose().cwiseProduct(x);
  out.grad_norm = g.norm();
  out.valid = out.grad_norm > 1e-12;
  const double safe = out.valid ? out.grad_norm : 1.0;
  out.n = g / safe;
  out.zeta = out.valid ? t / safe : -kInf;
  return out;
}

// The value of each child of an intersection at the point being evaluated (work memory).
struct ChildValue {
  double z = 0.0;
  Vec3 grad = Vec3::Zero();
  double phi = 0.0;  // 1 + sign(b_i - Z^{i+1}) of the right fold
};
using Scratch = std::vector<ChildValue>;

// The forces of one iteration: F_t (4.14), the clipped normal step, the Newton step, kappa.
struct Forces {
  double z;
  Vec3 n, tangent, normal_step, newton;
  double kappa;
};

// The segment in the part frame: a + p d, p in [0, 1].
struct Segment {
  Vec3 a, d;
  double inv_l2;  // 1 / |d|^2, 0 for a point
};

// (4.12): the closest point of the segment to psi, c = a + Sat((psi - a) . d / l^2) d.
inline Vec3 closest_on_segment(const Segment& s, const Vec3& psi) {
  const double p = std::min(std::max((psi - s.a).dot(s.d) * s.inv_l2, 0.0), 1.0);
  return s.a + p * s.d;
}


// Z, grad Z of an intersection composite: the right fold of Z1 over its children (4.4-4.5),
// gradient J_beta^T P (4.21-4.26).
inline Value intersection_value(const Part& part, const Vec3& x, Scratch& scratch) {
  const std::size_t nc = part.children.size();
  for (std::size_t i = 0; i < nc; ++i) {
    const Child& c = part.children[i];
    const Value v = child_value(c, c.rot.transpose() * (x - c.pos));
    scratch[i].z = v.z;
    scratch[i].grad = c.rot * v.grad;
  }
  double acc = scratch[nc - 1].z;
  for (std::size_t i = nc - 1; i-- > 0;) {
    const double diff = scratch[i].z - acc;
    scratch[i].phi = 1.0 + sign(diff);
    acc = scratch[i].z + acc + std::abs(diff);
  }
  double carry = 1.0;
  Vec3 g = Vec3::Zero();
  for (std::size_t i = 0; i < nc; ++i) {
    double p = carry;
    if (i + 1 < nc) {
      p = scratch[i].phi * carry;
      carry *= 2.0 - scratch[i].phi;
    }
    g += p * scratch[i].grad;
  }
  return {acc, g};
}

inline Value smooth_value(const Part& part, const Vec3& x, Scratch& scratch) {
  if (part.kind == Kind::kSuperellipsoid)
    return superellipsoid_value(part.super.inv_a, part.super.scale, part.super.p1,
                                part.super.p2, x);
  return intersection_value(part, x, scratch);
}

// The function the penetration check minimises along the segment: for quadrics minus the
// Euclidean depth, max_i size_i (sqrt q_i - 1) (exact for boxes, cylinders, spheres; convex
// along a segment), else Z (4.1).
inline double depth_value(const Part& part, const Vec3& x, Scratch& scratch) {
  if (part.kind == Kind::kQuadric) {
    const Terms tm = quadric_terms(part.quad, x);
    double v = -kInf;
    for (int i = 0; i < 3; ++i)
      if (part.quad.coef[i] > 0.0)
        v = std::max(v, part.quad.size[i] * (std::sqrt(tm.q[i]) - 1.0));
    return v;
  }
  return smooth_value(part, x, scratch).z;
}

// The deepest point of a segment in a part: 9 samples bracket the minimum (the depth is
// convex along the segment), 12 golden-section steps refine it. Returns (point, value).
inline std::pair<Vec3, double> deepest_point(const Part& part, const Segment& s,
                                              Scratch& scratch) {
  int j_best = 0;
  double z_best = kInf;
  for (int e = 0; e < 9; ++e) {
    const double v = depth_value(part, s.a + (e / 8.0) * s.d, scratch);
    if (v < z_best) {
      z_best = v;
      j_best = e;
    }
  }
  double lo = std::max(j_best - 1, 0) / 8.0, hi = std::min(j_best + 1, 8) / 8.0;
  double best_p = j_best / 8.0;
  double x1 = hi - kGolden * (hi - lo), x2 = lo + kGolden * (hi - lo);
  double f1 = depth_value(part, s.a + x1 * s.d, scratch);
  double f2 = depth_value(part, s.a + x2 * s.d, scratch);
  for (int e = 0; e < 12; ++e) {
    if (f1 < f2) {
      hi = x2;
      const double x = hi - kGolden * (hi - lo);
      x2 = x1;
      f2 = f1;
      x1 = x;
      f1 = depth_value(part, s.a + x * s.d, scratch);
    } else {
      lo = x1;
      const double x = lo + kGolden * (hi - lo);
      x1 = x2;
      f1 = f2;
      x2 = x;
      f2 = depth_value(part, s.a + x * s.d, scratch);
    }
    if (f1 < z_best) {
      z_best = f1;
      best_p = x1;
    }
    if (f2 < z_best) {
      z_best = f2;
      best_p = x2;
    }
  }
  return {s.a + best_p * s.d, z_best};
}

// For a point inside every term of a quadric part: the term whose boundary is nearest and
// its depth size_i (1 - sqrt q_i).
inline std::pair<int, double> nearest_term(const Quadric& qd, const Vec3& q,
                                           const bool valid[3]) {
  int sel = 0;
  double depth = kInf;
  for (int i = 0; i < qd.n_terms; ++i) {
    const double dk = (valid[i] || qd.coef[i] > 0.0)
                          ? qd.size[i] * (1.0 - std::sqrt(std::min(q[i], 1.0)))
                          : kInf;
    if (dk < depth) {
      depth = dk;
      sel = i;
    }
  }
  return {sel, depth};
}

// The nearest boundary point and normal of an interior point of a quadric part (closed
// form: the nearest face, for the restart of a penetrating pair).
inline std::pair<Vec3, Vec3> nearest_boundary(const Quadric& qd, const Vec3& x) {
  const Terms tm = quadric_terms(qd, x);
  int sel = 0;
  double best = kInf;
  for (int i = 0; i < 3; ++i) {
    const double dk = qd.coef[i] > 0.0 ? qd.size[i] * (1.0 - std::sqrt(std::min(tm.q[i], 1.0)))
                                       : kInf;
    if (dk < best) {
      best = dk;
      sel = i;
    }
  }
  const Vec3 g = (2.0 * qd.coef[sel]) * qd.weight.row(sel).transpose().cwiseProduct(x);
  const double gn = g.norm();
  const Vec3 n = gn > 1e-12 ? Vec3(g / gn) : Vec3(qd.axis.row(sel).transpose());
  return {x + best * n, n};
}

// The forces (4.10, 4.13, 4.14) on a quadric part at psi, edges and corners exactly: the
// normal step is the Newton step of every violated term (the projection onto the box),
// F_t = S(n) F (4.14, S(n) = I - n n^T, 1.4) uses the near-active term along which F points
// most outward, clipped at the other terms' boundaries (the tangent cone); kappa is that
// term's analytic curvature along F_t.
inline Forces quadric_forces(const Quadric& qd, const Vec3& psi, const Vec3& c, double h1,
                             double eps) {
  const Terms tm = quadric_terms(qd, psi);
  const double z = tm.t.maxCoeff();  // Z = max_i t_i (4.1)
  const Vec3 f = c - psi;            // F = c - psi (4.13)
  Term term[3];
  bool valid[3];
  for (int i = 0; i < 3; ++i) {
    term[i] = quadric_term(qd, i, tm.t[i], psi);
    valid[i] = term[i].valid;
  }
  int sel = -1;
  double best = -kInf;
  for (int i = 0; i < 3; ++i) {
    if (term[i].zeta < -eps) continue;
    const double proj = term[i].n.dot(f);
    if (sel < 0 || proj > best) {
      sel = i;
      best = proj;
    }
  }
  const bool inside = sel < 0;
  double depth = 0.0;
  if (inside) std::tie(sel, depth) = nearest_term(qd, tm.q, valid);
  Vec3 n = term[sel].n;
  double g_sel = term[sel].grad_norm;
  if (g_sel <= 1e-12) {  // psi at the centre of the term: its shortest axis
    const Vec3 ax = qd.axis.row(sel).transpose();
    n = ax.dot(f) > 0.0 ? Vec3(-ax) : ax;
    g_sel = 1e-12;
  }
  Vec3 t = f - f.dot(n) * n;  // F_t = S(n) F (4.14)
  // the tangent cone: no crossing of another term's boundary
  Vec3 excess = Vec3::Zero();
  for (int i = 0; i < qd.n_terms; ++i) {
    if (i == sel) continue;
    excess += std::max(term[i].n.dot(t) - std::max(-term[i].zeta, 0.0), 0.0) * term[i].n;
  }
  t -= excess;
  const Vec3 dir = t / std::max(t.norm(), 1e-300);
  const Vec3 w_sel = qd.weight.row(sel).transpose();
  const double kappa = (2.0 * qd.coef[sel]) * w_sel.dot(dir.cwiseProduct(dir)) / g_sel;
  Vec3 newton = Vec3::Zero();
  if (inside) {
    newton = -depth * n;
  } else {
    for (int i = 0; i < 3; ++i)
      if (term[i].valid) newton += std::max(term[i].zeta, 0.0) * term[i].n;
  }
  // the normal term of (4.15) in a boundary layer one step wide (4.10-4.11, 4.17): the
  // Newton step clipped to h1
  const double clip = std::min(1.0, h1 / std::max(newton.norm(), 1e-300));
  return {z, n, t, clip * newton, newton, kappa};
}

}  // namespace sd
