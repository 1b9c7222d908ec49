// The per-tick Pinocchio work of a KR16 in one call each from Python.
//
// From Python, every Pinocchio call and every numba kernel costs its dispatch and its
// argument conversions, so the integrator step of cell.core.dynamics (4 pin.aba calls plus
// 5 numba kernels, ~31 us on the 2 shared cores) and the model update of
// cell.core.robot.RobotModel.kinematics (5 Pinocchio calls plus numpy glue, ~26 us) are done
// here, each in one call (~18 us and ~10 us, bench/bench_plant.py; ABA itself is ~3 us of
// each of the step's 4 evaluations), with Pinocchio's own algorithms from its headers (and,
// for the ones its library instantiates, such as aba and computeAllTerms on Eigen::Ref
// arguments, the very code of libpinocchio_default that the Python bindings run).
//
// The model is the Python one: the caller passes `model.saveToString()` (boost text
// archive, 17 significant digits: exact) and it is rebuilt with Model::loadFromString, so
// payloads, the base placement folded into joint 1 and every inertia are those of the
// Python pin.Model at that moment (the Python side rebuilds this object after
// RobotModel.add_payload).
//
// Arm.step repeats the arithmetic of the numba kernels of cell.core.fast_dynamics
// (begin_step, rk4_stage, rk4_combine, _torque, _friction_i, _stop_i) and of the
// semi-implicit Euler branch of RigidBodyDynamics._reference_step, operation by operation
// and in the same order; compiled with -ffp-contract=off so that no multiply-add is fused
// (bitwise equal results, test/test_pin_dynamics.py). Parameter
// matrix P (8, n), as fast_dynamics: rows 0 -b, 1 tau_c, 2 q_min, 3 q_max, 4 k_stop,
// 5 c_stop, 6 effort limit, 7 [1/v_s, coulomb on, saturate on, 0 ...]. The results are
// fresh arrays: a DynamicsStep's fields and a copy of (q_new, v_new) for the state.
//
// Arm.kinematics runs the sequence of RobotModel.kinematics: computeAllTerms,
// updateFramePlacement of the end-effector frame, its LOCAL_WORLD_ALIGNED frame Jacobian,
// forwardKinematics(q, v, 0) and the classical acceleration (J̇q̇) of the frame, and
// returns fresh arrays (position, rotation, J, dJdq, J v, M, nle, g): bitwise those of the
// Python sequence but for J v (numpy's product goes through BLAS: ~1e-16 apart).
//
// Arm.task_model runs the model update that starts FollowerController.step
// (follower_controller/core/controller.py): computeAllTerms, updateFramePlacement, the
// LOCAL_WORLD_ALIGNED frame Jacobian and its time variation, and returns fresh arrays
// (T, J, dJ, M, nle, data.J): bitwise those of the four Python calls and data's arrays
// (~9.3 us from Python, ~5.6 us in this one call, of which computeAllTerms ~3.5 us; the
// controller step ~7-9 us faster, bench/bench_controller.py).
//
// Inputs are validated here (ValueError naming the argument): q, v, tau must be n numbers
// (float64 C-contiguous arrays are read in place, anything else is converted by numpy
// first); P must be a float64 C-contiguous (8, n) array; dt_s finite and > 0.

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/compute-all-terms.hpp>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/serialization.hpp>

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

namespace py = pybind11;

namespace {

// Result codes of Arm.step.
constexpr int kStepOk = 0, kStepBadTau = 1, kStepDiverged = 2;
constexpr py::ssize_t kParamRows = 8;

// The arguments of the instantiations in libpinocchio_default (aba, crba, rnea,
// computeAllTerms, forwardKinematics are declared `extern template` on these).
using CRef = Eigen::Ref<const Eigen::VectorXd>;
using CMap = Eigen::Map<const Eigen::VectorXd>;

// A (n0, n1) matrix read in place from a C-contiguous float64 numpy array.
struct MatrixIn {
  const double* p;
  py::ssize_t n1;
  double operator()(py::ssize_t i, py::ssize_t j) const { return p[i * n1 + j]; }
};

// A float64 C-contiguous 2-D array of shape (n0, n1), else ValueError naming it (the
// parameter matrix: built once by the caller, so it is not converted).
MatrixIn matrix_in(const py::handle& a, const char* what, py::ssize_t n0, py::ssize_t n1) {
  using api = py::detail::npy_api;
  if (api::get().PyArray_Check_(a.ptr())) {
    auto* ap = py::detail::array_proxy(a.ptr());
    auto* d = py::detail::array_descriptor_proxy(ap->descr);
    if (ap->nd == 2 && d->type_num == api::NPY_DOUBLE_ &&
        (ap->flags & api::NPY_ARRAY_C_CONTIGUOUS_) && ap->dimensions[0] == n0 &&
        ap->dimensions[1] == n1)
      return {reinterpret_cast<const double*>(ap->data), n1};
  }
  throw std::invalid_argument(std::string(what) + " must be a C-contiguous float64 array of "
                              "shape (" + std::to_string(n0) + ", " + std::to_string(n1) +
                              "), got " + py::repr(a).cast<std::string>());
}

// An input vector of n float64: read in place when it is a float64 C-contiguous 1-D array
// (the per-tick case, ~20 ns), else converted by numpy into `keep`; ValueError otherwise.
const double* vector_in(const py::handle& a, py::ssize_t n, const char* what, py::object& keep) {
  using api = py::detail::npy_api;
  if (api::get().PyArray_Check_(a.ptr())) {
    auto* ap = py::detail::array_proxy(a.ptr());
    auto* d = py::detail::array_descriptor_proxy(ap->descr);
    if (ap->nd == 1 && ap->dimensions[0] == n && d->type_num == api::NPY_DOUBLE_ &&
        (ap->flags & api::NPY_ARRAY_C_CONTIGUOUS_))
      return reinterpret_cast<const double*>(ap->data);
  }
  // (ensure returns a null array and clears the Python error when numpy cannot convert)
  auto arr = py::array_t<double, py::array::c_style | py::array::forcecast>::ensure(a);
  if (!arr || arr.ndim() != 1 || arr.shape(0) != n)
    throw std::invalid_argument(std::string(what) + " must be " + std::to_string(n) +
                                " numbers, got " + py::repr(a).cast<std::string>());
  keep = arr;
  return arr.data();
}

constexpr int kDouble = py::detail::npy_api::NPY_DOUBLE_, kBool = py::detail::npy_api::NPY_BOOL_;

// A fresh C-contiguous array (float64 or bool) of the given shape (numpy's C API, ~0.1 us:
// cheaper than handing out rows of one buffer, ~0.3 us per view from Python).
py::array fresh(std::initializer_list<py::ssize_t> shape, int type_num = kDouble) {
  auto& api = py::detail::npy_api::get();
  Py_intptr_t dims[2];
  int nd = 0;
  for (py::ssize_t s : shape) dims[nd++] = s;
  PyObject* descr = api.PyArray_DescrFromType_(type_num);
  PyObject* a = api.PyArray_NewFromDescr_(api.PyArray_Type_, descr, nd, dims, nullptr, nullptr,
                                          0, nullptr);
  if (!a) throw py::error_already_set();
  return py::reinterpret_steal<py::array>(a);
}

template <typename T = double>
T* data_of(const py::array& a) {
  return reinterpret_cast<T*>(py::detail::array_proxy(a.ptr())->data);
}

// tau_f of joint i (fast_dynamics._friction_i): viscous, minus the tanh-smoothed Coulomb
// term when enabled.
inline double friction_i(const MatrixIn& P, py::ssize_t i, double vi, bool coulomb,
                         double inv_vs) {
  double tf = P(0, i) * vi;
  if (coulomb) tf -= P(1, i) * std::tanh(vi * inv_vs);
  return tf;
}

// tau_s of joint i (fast_dynamics._stop_i): the spring-damper of a joint-limit stop
// (pushing only), else 0.
inline double stop_i(const MatrixIn& P, py::ssize_t i, double x, double vi) {
  if (x > P(3, i)) {
    const double f = P(4, i) * (x - P(3, i)) + P(5, i) * vi;
    if (f > 0.0) return -f;
  } else if (x < P(2, i)) {
    const double f = P(4, i) * (P(2, i) - x) - P(5, i) * vi;
    if (f > 0.0) return f;
  }
  return 0.0;
}

class Arm {
 public:
  // model_string: pin.Model.saveToString(); ee_frame: name of the frame of kinematics().
  Arm(const std::string& model_string, const std::string& ee_frame) {
    try {
      model_.loadFromString(model_string);
    } catch (const std::exception& exc) {
      throw std::invalid_argument(std::string("Arm: model_string is not a serialized "
                                              "pinocchio Model (") + exc.what() + ")");
    }
    if (model_.nq != model_.nv)
      throw std::invalid_argument("Arm: needs nq == nv (revolute/prismatic joints only), "
                                  "got nq=" + std::to_string(model_.nq) + ", nv=" +
                                  std::to_string(model_.nv));
    if (model_.nv < 3)
      throw std::invalid_argument("Arm: needs at least 3 joints (the parameter row 7)");
    if (!model_.existFrame(ee_frame))
      throw std::invalid_argument("Arm: unknown ee_frame '" + ee_frame + "'");
    ee_ = model_.getFrameId(ee_frame);
    data_ = pinocchio::Data(model_);
    n_ = model_.nv;
    J_ = pinocchio::Data::Matrix6x::Zero(6, n_);
    dJ_ = pinocchio::Data::Matrix6x::Zero(6, n_);
    zeros_ = Eigen::VectorXd::Zero(n_);
    last_q_ = Eigen::VectorXd::Zero(n_);
    last_v_ = Eigen::VectorXd::Zero(n_);
    for (auto* x : {&q2_, &v2_, &t2_, &q3_, &v3_, &t3_, &q4_, &v4_, &t4_, &a2_, &a3_, &a4_,
                    &total_})
      x->setZero(n_);
  }

  py::ssize_t nv() const { return n_; }

  // One step of RigidBodyDynamics from (q, v) under the command tau_cmd held over dt [s]:
  // RK4 (rk4 = true) or semi-implicit Euler. Returns (code, q_new, v_new, qdd, tau_m,
  // tau_f, tau_s, saturated, q_state, v_state): the fields of a DynamicsStep, then a second
  // copy of (q_new, v_new) for the integrator's state, all fresh arrays; code is
  // kStepOk, kStepBadTau (tau_cmd not finite: the arrays mean nothing) or kStepDiverged
  // (q_new or v_new not finite).
  py::tuple step(const py::handle& tau_cmd, const py::handle& q_in, const py::handle& v_in,
                 const py::handle& P_in, double dt, bool rk4) {
    const py::ssize_t n = n_;
    py::object k1, k2, k3;
    const double* tc = vector_in(tau_cmd, n, "tau", k1);
    const double* q = vector_in(q_in, n, "q", k2);
    const double* v = vector_in(v_in, n, "v", k3);
    const MatrixIn P = matrix_in(P_in, "P", kParamRows, n);
    if (!(dt > 0.0 && std::isfinite(dt)))
      throw std::invalid_argument("dt_s must be > 0, got " +
                                  py::repr(py::float_(dt)).cast<std::string>());
    py::array q_out = fresh({n}), v_out = fresh({n}), qdd_a = fresh({n}), tm = fresh({n}),
              tf_a = fresh({n}), ts_a = fresh({n}), sat_a = fresh({n}, kBool),
              q_st = fresh({n}), v_st = fresh({n});
    const int code = step_into(tc, q, v, P, dt, rk4, data_of(tm), data_of(tf_a), data_of(ts_a),
                               data_of<bool>(sat_a), data_of(qdd_a), data_of(q_out),
                               data_of(v_out));
    std::copy(data_of(q_out), data_of(q_out) + n, data_of(q_st));
    std::copy(data_of(v_out), data_of(v_out) + n, data_of(v_st));
    return py::make_tuple(code, q_out, v_out, qdd_a, tm, tf_a, ts_a, sat_a, q_st, v_st);
  }

  // RobotModel.kinematics at (q, v): (position (3,), rotation (3, 3), J (6, n) LOCAL_WORLD_
  // ALIGNED, dJdq (6,) classical, twist = J v (6,), M (n, n), nle (n,), g (n,)), fresh
  // arrays. Remembers (q, v) for last_state().
  py::tuple kinematics(const py::handle& q_in, const py::handle& v_in) {
    const py::ssize_t n = n_;
    py::object k1, k2;
    const CMap q(vector_in(q_in, n, "q", k1), n), v(vector_in(v_in, n, "v", k2), n);
    const CRef qr(q), vr(v), zr(zeros_);
    pinocchio::computeAllTerms(model_, data_, qr, vr);
    pinocchio::updateFramePlacement(model_, data_, ee_);
    J_.setZero();
    pinocchio::getFrameJacobian(model_, data_, ee_, pinocchio::LOCAL_WORLD_ALIGNED, J_);
    pinocchio::forwardKinematics(model_, data_, qr, vr, zr);
    const pinocchio::Motion acc = pinocchio::getFrameClassicalAcceleration(
        model_, data_, ee_, pinocchio::LOCAL_WORLD_ALIGNED);
    last_q_ = q;
    last_v_ = v;
    const pinocchio::SE3& T = data_.oMf[ee_];
    py::array pos = fresh({3}), rot = fresh({3, 3}), J = fresh({6, n}), dJdq = fresh({6}),
              twist = fresh({6}), h = fresh({n}), g = fresh({n});
    double *pp = data_of(pos), *rp = data_of(rot), *jp = data_of(J), *ap = data_of(dJdq),
           *tp = data_of(twist), *hp = data_of(h), *gp = data_of(g);
    for (int i = 0; i < 3; ++i) {
      pp[i] = T.translation()[i];
      for (int j = 0; j < 3; ++j) rp[3 * i + j] = T.rotation()(i, j);
    }
    const auto& av = acc.toVector();
    for (int i = 0; i < 6; ++i) {
      double s = 0.0;
      for (py::ssize_t j = 0; j < n; ++j) {
        jp[i * n + j] = J_(i, j);
        s += J_(i, j) * v[j];
      }
      tp[i] = s;
      ap[i] = av[i];
    }
    // computeAllTerms fills the upper triangle of M; mirrored as pin.computeAllTerms does
    const py::array M = symmetric_out(data_.M);
    for (py::ssize_t i = 0; i < n; ++i) {
      hp[i] = data_.nle[i];
      gp[i] = data_.g[i];
    }
    return py::make_tuple(pos, rot, J, dJdq, twist, M, h, g);
  }

  // The model update of FollowerController.step at (q, v): computeAllTerms,
  // updateFramePlacement of the end-effector frame, its LOCAL_WORLD_ALIGNED frame Jacobian
  // and getFrameJacobianTimeVariation. Returns (T (4, 4) homogeneous pose of the frame,
  // J (6, n), dJ (6, n) the Jacobian's time variation, M (n, n) mirrored, nle (n,),
  // Jw (6, n) = data.J: the joint Jacobians in the world frame), fresh C-contiguous arrays
  // holding the numbers that the Python calls leave (the Python computeAllTerms mirrors M,
  // as symmetric_out does). Does not change last_state().
  py::tuple task_model(const py::handle& q_in, const py::handle& v_in) {
    const py::ssize_t n = n_;
    py::object k1, k2;
    const CMap q(vector_in(q_in, n, "q", k1), n), v(vector_in(v_in, n, "v", k2), n);
    const CRef qr(q), vr(v);
    pinocchio::computeAllTerms(model_, data_, qr, vr);
    const pinocchio::SE3& T = pinocchio::updateFramePlacement(model_, data_, ee_);
    py::array T_out = fresh({4, 4});
    double* tp = data_of(T_out);
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) tp[4 * i + j] = T.rotation()(i, j);
      tp[4 * i + 3] = T.translation()[i];
    }
    tp[12] = tp[13] = tp[14] = 0.0;
    tp[15] = 1.0;
    // (the Python bindings hand both functions a zero 6 x n matrix)
    J_.setZero();
    pinocchio::getFrameJacobian(model_, data_, ee_, pinocchio::LOCAL_WORLD_ALIGNED, J_);
    dJ_.setZero();
    pinocchio::getFrameJacobianTimeVariation(model_, data_, ee_, pinocchio::LOCAL_WORLD_ALIGNED,
                                             dJ_);
    py::array J = fresh({6, n}), dJ = fresh({6, n}), Jw = fresh({6, n}), h = fresh({n});
    double *jp = data_of(J), *dp = data_of(dJ), *wp = data_of(Jw), *hp = data_of(h);
    for (int i = 0; i < 6; ++i)
      for (py::ssize_t j = 0; j < n; ++j) {
        jp[i * n + j] = J_(i, j);
        dp[i * n + j] = dJ_(i, j);
        wp[i * n + j] = data_.J(i, j);
      }
    const py::array M = symmetric_out(data_.M);
    for (py::ssize_t i = 0; i < n; ++i) hp[i] = data_.nle[i];
    return py::make_tuple(T_out, J, dJ, M, h, Jw);
  }

  // (q, v) of the last kinematics() call (copies; zeros before the first).
  py::tuple last_state() const {
    py::array q = fresh({n_}), v = fresh({n_});
    std::copy(last_q_.data(), last_q_.data() + n_, data_of(q));
    std::copy(last_v_.data(), last_v_.data() + n_, data_of(v));
    return py::make_tuple(q, v);
  }

  // -- single algorithms, for the tests (this model against the Python one) --------------

  py::array aba_py(const py::handle& q_in, const py::handle& v_in, const py::handle& tau_in) {
    py::object k1, k2, k3;
    const CMap q(vector_in(q_in, n_, "q", k1), n_), v(vector_in(v_in, n_, "v", k2), n_),
        tau(vector_in(tau_in, n_, "tau", k3), n_);
    py::array out = fresh({n_});
    aba(q, v, tau, data_of(out));
    return out;
  }

  py::array crba_py(const py::handle& q_in) {
    py::object k1;
    const CMap q(vector_in(q_in, n_, "q", k1), n_);
    const CRef qr(q);
    pinocchio::crba(model_, data_, qr, pinocchio::Convention::LOCAL);
    return symmetric_out(data_.M);
  }

  py::array nle_py(const py::handle& q_in, const py::handle& v_in) {
    py::object k1, k2;
    const CMap q(vector_in(q_in, n_, "q", k1), n_), v(vector_in(v_in, n_, "v", k2), n_);
    const CRef qr(q), vr(v);
    pinocchio::nonLinearEffects(model_, data_, qr, vr);
    py::array out = fresh({n_});
    std::copy(data_.nle.data(), data_.nle.data() + n_, data_of(out));
    return out;
  }

  std::string model_string() const { return model_.saveToString(); }

 private:
  // The arithmetic of step() into n-vectors: tau_m, tau_f, tau_s and sat at the start,
  // qdd there, q_new and v_new after the step.
  int step_into(const double* tc, const double* q, const double* v, const MatrixIn& P,
                double dt, bool rk4, double* tau_m, double* tau_f, double* tau_s, bool* sat,
                double* qdd, double* q_new, double* v_new) {
    const py::ssize_t n = n_;
    // fast_dynamics.begin_step
    double s = 0.0;
    for (py::ssize_t i = 0; i < n; ++i) s += tc[i] * tc[i];
    if (!std::isfinite(s)) return kStepBadTau;
    const bool clip = P(7, 2) > 0.0;
    const bool coulomb = P(7, 1) > 0.0;
    const double inv_vs = P(7, 0);
    for (py::ssize_t i = 0; i < n; ++i) {
      const double x = tc[i];
      const double y = clip ? std::min(std::max(x, -P(6, i)), P(6, i)) : x;
      tau_m[i] = y;
      sat[i] = y != x;
      const double tf = friction_i(P, i, v[i], coulomb, inv_vs);
      tau_f[i] = tf;
      const double ts = stop_i(P, i, q[i], v[i]);
      tau_s[i] = ts;
      total_[i] = (y + tf) + ts;
    }
    const CMap qm(q, n), vm(v, n);
    aba(qm, vm, total_, qdd);
    double sq = 0.0, sv = 0.0;
    if (rk4) {
      // k1 = (v, a1), k2 = f(x + dt/2 k1), k3 = f(x + dt/2 k2), k4 = f(x + dt k3)
      const double h = 0.5 * dt;
      stage(q, v, v, qdd, h, tau_m, P, coulomb, inv_vs, q2_, v2_, t2_);
      aba(q2_, v2_, t2_, a2_.data());
      stage(q, v, v2_.data(), a2_.data(), h, tau_m, P, coulomb, inv_vs, q3_, v3_, t3_);
      aba(q3_, v3_, t3_, a3_.data());
      stage(q, v, v3_.data(), a3_.data(), dt, tau_m, P, coulomb, inv_vs, q4_, v4_, t4_);
      aba(q4_, v4_, t4_, a4_.data());
      // fast_dynamics.rk4_combine: x + dt/6 (k1 + k4 + 2 (k2 + k3))
      const double c = dt / 6.0;
      for (py::ssize_t i = 0; i < n; ++i) {
        const double x = q[i] + c * ((v[i] + v4_[i]) + 2.0 * (v2_[i] + v3_[i]));
        const double y = v[i] + c * ((qdd[i] + a4_[i]) + 2.0 * (a2_[i] + a3_[i]));
        q_new[i] = x;
        v_new[i] = y;
        sq += x * x;
        sv += y * y;
      }
    } else {
      // RigidBodyDynamics._reference_step, semi-implicit Euler: v' = v + dt a1, q' = q + dt v'
      for (py::ssize_t i = 0; i < n; ++i) {
        const double y = v[i] + dt * qdd[i];
        const double x = q[i] + dt * y;
        q_new[i] = x;
        v_new[i] = y;
        sq += x * x;
        sv += y * y;
      }
    }
    return std::isfinite(sq) && std::isfinite(sv) ? kStepOk : kStepDiverged;
  }

  // q̈ = ABA(q, v, tau) into out (n doubles), on the instantiation of libpinocchio_default
  // (Eigen::Ref arguments, Convention::LOCAL: pin.aba's default).
  void aba(const CRef& q, const CRef& v, const CRef& tau, double* out) {
    const auto& a = pinocchio::aba(model_, data_, q, v, tau, pinocchio::Convention::LOCAL);
    std::copy(a.data(), a.data() + n_, out);
  }

  // fast_dynamics.rk4_stage: stage state qs = q + h kq, vs = v + h kv and its torque
  // ts = (tau_m + tau_f(vs)) + tau_s(qs, vs) (fast_dynamics._torque).
  void stage(const double* q, const double* v, const double* kq, const double* kv, double h,
             const double* tau_m, const MatrixIn& P, bool coulomb, double inv_vs,
             Eigen::VectorXd& qs, Eigen::VectorXd& vs, Eigen::VectorXd& ts) const {
    for (py::ssize_t i = 0; i < n_; ++i) {
      qs[i] = q[i] + h * kq[i];
      vs[i] = v[i] + h * kv[i];
    }
    for (py::ssize_t i = 0; i < n_; ++i)
      ts[i] = (tau_m[i] + friction_i(P, i, vs[i], coulomb, inv_vs)) +
              stop_i(P, i, qs[i], vs[i]);
  }

  // A fresh (n, n) array of the symmetric matrix whose upper triangle m holds.
  py::array symmetric_out(const Eigen::MatrixXd& m) const {
    py::array out = fresh({n_, n_});
    double* p = data_of(out);
    for (py::ssize_t i = 0; i < n_; ++i)
      for (py::ssize_t j = 0; j < n_; ++j) p[i * n_ + j] = i <= j ? m(i, j) : m(j, i);
    return out;
  }

  pinocchio::Model model_;
  pinocchio::Data data_;
  pinocchio::FrameIndex ee_ = 0;
  py::ssize_t n_ = 0;
  pinocchio::Data::Matrix6x J_, dJ_;
  Eigen::VectorXd zeros_, last_q_, last_v_;
  Eigen::VectorXd q2_, v2_, t2_, q3_, v3_, t3_, q4_, v4_, t4_, a2_, a3_, a4_, total_;
};

}  // namespace

PYBIND11_MODULE(_pin_dynamics, m) {
  m.doc() = "RigidBodyDynamics.step, RobotModel.kinematics and the model update of "
            "FollowerController.step in one C++ call each (see cell/core/dynamics.py, "
            "robot.py and follower_controller/core/controller.py).";
  m.attr("STEP_OK") = kStepOk;
  m.attr("STEP_BAD_TAU") = kStepBadTau;
  m.attr("STEP_DIVERGED") = kStepDiverged;
  m.attr("PARAM_ROWS") = kParamRows;
  py::class_<Arm>(m, "Arm")
      .def(py::init<const std::string&, const std::string&>(), py::arg("model_string"),
           py::arg("ee_frame"))
      .def_property_readonly("nv", &Arm::nv)
      .def("step", &Arm::step, py::arg("tau"), py::arg("q"), py::arg("v"), py::arg("P"),
           py::arg("dt_s"), py::arg("rk4"))
      .def("kinematics", &Arm::kinematics, py::arg("q"), py::arg("v"))
      .def("task_model", &Arm::task_model, py::arg("q"), py::arg("v"))
      .def("last_state", &Arm::last_state)
      .def("aba", &Arm::aba_py, py::arg("q"), py::arg("v"), py::arg("tau"))
      .def("crba", &Arm::crba_py, py::arg("q"))
      .def("nle", &Arm::nle_py, py::arg("q"), py::arg("v"))
      .def("model_string", &Arm::model_string);
}
