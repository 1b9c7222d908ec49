// The per-tick Pinocchio work of a KR16 in one call each from Python.
//
// From Python, every Pinocchio call costs its dispatch and its argument conversions, so the
// integrator step of cell.core.dynamics (4 ABA evaluations, friction, stops, saturation) and
// the model update of cell.core.robot.RobotModel.kinematics (5 Pinocchio calls) are done
// here, each in one call (~8 us and ~4 us, bench/bench_plant.py; the step's 4 ABA
// evaluations are most of its cost), with Pinocchio's own algorithms from its headers (and,
// for the ones its library instantiates, such as aba and computeAllTerms on Eigen::Ref
// arguments, the very code of libpinocchio_default that the Python bindings run).
//
// The model is the Python one: the caller passes `model.saveToString()` (boost text
// archive, 17 significant digits: exact) and it is rebuilt with Model::loadFromString, so
// payloads, the base placement folded into joint 1 and every inertia are those of the
// Python pin.Model at that moment (the Python side rebuilds this object after
// RobotModel.add_payload).
//
// Arm.step is the integrator of cell.core.dynamics (the equations of its module docstring:
// M q̈ + h = τ_m + τ_f + τ_s, RK4 or semi-implicit Euler with the torque held), the only
// implementation of it; its oracle is the numpy transcription test/dynamics_reference.py
// (compared within rounding, test/test_pin_dynamics.py). Parameter matrix P (8, n), packed
// by RigidBodyDynamics: rows 0 -b, 1 tau_c, 2 q_min, 3 q_max, 4 k_stop, 5 c_stop, 6 effort
// limit, 7 [1/v_s, coulomb on, saturate on, 0 ...]. The results are fresh arrays: a
// DynamicsStep's fields and a copy of (q_new, v_new) for the state.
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
// Arm.leader_step is LeaderArm.step (leader_sim/core/leader.py) in one call: the model
// update of kinematics(), the pose errors, the leader's task-space PD (its module
// docstring; the only implementation of the law), step() under that torque and the tool
// rows. Its oracle is the numpy transcription test/leader_reference.py (compared within
// rounding, tick by tick, test/test_leader.py). Its 3x3 and 6x6 products are summed as
// numpy's OpenBLAS calls sum them on this machine (rotation_error, gemv6): the order of the
// Python step this call replaced, kept so that the leader's trajectories keep their bits.
// Arm.tool_state(q, v, qdd) is the tool part of leader_step alone, the same code: a reader
// of the leader's joint state with its q̈ gets the leader's tool state bit for bit.
//
// Inputs are validated here (ValueError naming the argument): q, v, tau must be n numbers
// (float64 C-contiguous arrays are read in place, anything else is converted by numpy
// first), as the vectors of a ToolState must be 3 and its rotation 3x3; P must be a float64
// C-contiguous (8, n) array; dt_s finite and > 0.

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include "lfc/numpy_in.hpp"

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
// Length of the gain vector of leader_step (LeaderArm._gains): k_p (6), k_d (6), f, max
// linear accel, max angular accel, λ, k_j, friction compensation on (> 0), 0.
constexpr py::ssize_t kGains = 19;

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

using lfc::converted_data;
using lfc::plain_data;
using lfc::vector_in;

// A float64 C-contiguous 2-D array of shape (n0, n1), else ValueError naming it (the
// parameter matrix: built once by the caller, so it is not converted).
MatrixIn matrix_in(const py::handle& a, const char* what, py::ssize_t n0, py::ssize_t n1) {
  if (const double* p = plain_data(a, n0, n1)) return {p, n1};
  throw std::invalid_argument(std::string(what) + " must be a C-contiguous float64 array of "
                              "shape (" + std::to_string(n0) + ", " + std::to_string(n1) +
                              "), got " + py::repr(a).cast<std::string>());
}

// An input 3x3 matrix (converted by numpy when it is not a float64 C-contiguous one), else
// ValueError.
const double* matrix3_in(const py::handle& a, const char* what, py::object& keep) {
  if (const double* p = converted_data(a, 3, 3, keep)) return p;
  throw std::invalid_argument(std::string(what) + " must be a 3x3 matrix of numbers, got " +
                              py::repr(a).cast<std::string>());
}

constexpr int kDouble = py::detail::npy_api::NPY_DOUBLE_, kBool = py::detail::npy_api::NPY_BOOL_;

// A C-contiguous array (float64 or bool) of the given shape (numpy's C API, ~0.1 us:
// cheaper than handing out rows of one buffer from Python, ~0.3 us per view): fresh, or with
// `data` (and the flags of its memory) an array on that memory.
py::array new_array(std::initializer_list<py::ssize_t> shape, int type_num = kDouble,
                    void* data = nullptr, int flags = 0) {
  auto& api = py::detail::npy_api::get();
  Py_intptr_t dims[2];
  int nd = 0;
  for (py::ssize_t s : shape) dims[nd++] = s;
  PyObject* descr = api.PyArray_DescrFromType_(type_num);
  PyObject* a = api.PyArray_NewFromDescr_(api.PyArray_Type_, descr, nd, dims, nullptr, data,
                                          flags, nullptr);
  if (!a) throw py::error_already_set();
  return py::reinterpret_steal<py::array>(a);
}

py::array fresh(std::initializer_list<py::ssize_t> shape, int type_num = kDouble) {
  return new_array(shape, type_num);
}

// A writeable C-contiguous float64 view of the given shape into `base` (a C-contiguous
// float64 array), from its `offset`-th number on; the view keeps `base` alive.
py::array view_of(const py::array& base, py::ssize_t offset,
                  std::initializer_list<py::ssize_t> shape) {
  using api = py::detail::npy_api;
  double* p = reinterpret_cast<double*>(py::detail::array_proxy(base.ptr())->data) + offset;
  py::array v = new_array(shape, kDouble, p, api::NPY_ARRAY_C_CONTIGUOUS_ |
                                                 api::NPY_ARRAY_ALIGNED_ |
                                                 api::NPY_ARRAY_WRITEABLE_);
  if (api::get().PyArray_SetBaseObject_(v.ptr(), base.inc_ref().ptr()) != 0)
    throw py::error_already_set();
  return v;
}

template <typename T = double>
T* data_of(const py::array& a) {
  return reinterpret_cast<T*>(py::detail::array_proxy(a.ptr())->data);
}

// tau_f of joint i: viscous, minus the tanh-smoothed Coulomb term when enabled.
inline double friction_i(const MatrixIn& P, py::ssize_t i, double vi, bool coulomb,
                         double inv_vs) {
  double tf = P(0, i) * vi;
  if (coulomb) tf -= P(1, i) * std::tanh(vi * inv_vs);
  return tf;
}

// tau_s of joint i: the spring-damper of a joint-limit stop (pushing only), else 0.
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
                    &total_, &tf_, &qdd_des_, &tau_cmd_, &qdd_, &tf_step_, &ts_step_})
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
    check_dt(dt);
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
    double tw[6];
    const pinocchio::Motion acc = update_kinematics(q, v, tw);
    last_q_ = q;
    last_v_ = v;
    py::array pos = fresh({3}), rot = fresh({3, 3}), J = fresh({6, n}), dJdq = fresh({6}),
              twist = fresh({6}), h = fresh({n}), g = fresh({n});
    double *jp = data_of(J), *ap = data_of(dJdq), *tp = data_of(twist), *hp = data_of(h),
           *gp = data_of(g);
    pose_out(data_of(pos), data_of(rot));
    const auto& av = acc.toVector();
    for (int i = 0; i < 6; ++i) {
      for (py::ssize_t j = 0; j < n; ++j) jp[i * n + j] = J_(i, j);
      tp[i] = tw[i];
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

  // LeaderArm.step (leader_sim/core/leader.py) in one call, from the state (q, v) and the
  // path's ToolState `ref` at t (position, rotation, v, ω, a, α):
  //  1. the model update of kinematics() at (q, v);
  //  2. the errors e_p = p_d − p and R_d Rᵀ (rotation_error), then e_o = pinocchio::log3 of
  //     it (the function pin.log3 runs);
  //  3. the torque of the law (leader_control below), gains G (kGains, LeaderArm._gains),
  //     compensating τ_f(q̇) of friction_i when G[17] > 0;
  //  4. step() under that torque;
  //  5. the tool rows (8, 3): p, R, J q̇, J q̈ + J̇q̇, with q̈ the step's acceleration at the
  //     start and J q̈ summed as numpy's J.dot(q̈) (gemv6).
  // Returns (code, tau_m, saturated, q_new, v_new, tool, |e_p|, |e_o|, q̈), fresh arrays, code
  // as step()'s; tool is the fields of the ToolState, (p, R, v, ω, a, α), views of the
  // rows (as sync_reference.tool_state_from_rows makes them, ~1.5 us cheaper here). With
  // kStepBadTau, tau_m holds the (non-finite) command, for the caller's message.
  py::tuple leader_step(const py::handle& ref, const py::handle& gains_in,
                        const py::handle& q_in, const py::handle& v_in, const py::handle& P_in,
                        double dt, bool rk4) {
    const py::ssize_t n = n_;
    if (n != 6)
      throw std::invalid_argument("leader_step: needs 6 joints (gemv6), the model has " +
                                  std::to_string(n));
    if (!PyTuple_Check(ref.ptr()) || PyTuple_GET_SIZE(ref.ptr()) != 6)
      throw std::invalid_argument("ref must be a ToolState (6 fields), got " +
                                  py::repr(ref).cast<std::string>());
    py::object keep[9];
    const auto field = [&](int i) { return py::handle(PyTuple_GET_ITEM(ref.ptr(), i)); };
    const double* p_d = vector_in(field(0), 3, "ref.position", keep[0]);
    const double* R_d = matrix3_in(field(1), "ref.rotation", keep[1]);
    const double* ref_v = vector_in(field(2), 3, "ref.linear_velocity", keep[2]);
    const double* ref_w = vector_in(field(3), 3, "ref.angular_velocity", keep[3]);
    const double* ref_a = vector_in(field(4), 3, "ref.linear_acceleration", keep[4]);
    const double* ref_al = vector_in(field(5), 3, "ref.angular_acceleration", keep[5]);
    const double* G = vector_in(gains_in, kGains, "gains", keep[6]);
    const CMap q(vector_in(q_in, n, "q", keep[7]), n), v(vector_in(v_in, n, "v", keep[8]), n);
    const MatrixIn P = matrix_in(P_in, "P", kParamRows, n);
    check_dt(dt);
    double tw[6];
    const pinocchio::Motion acc = update_kinematics(q, v, tw);
    const auto& av = acc.toVector();
    py::array rows = fresh({8, 3}), tm = fresh({n}), sat_a = fresh({n}, kBool),
              q_new = fresh({n}), v_new = fresh({n});
    double* rw = data_of(rows);
    // rows p, R, J q̇ now (step() reuses data_), then e_p = p_d − p and e_o = log(R_d Rᵀ)
    pose_out(rw, rw + 3);
    for (int i = 0; i < 3; ++i) {
      rw[12 + i] = tw[i];
      rw[15 + i] = tw[3 + i];
    }
    double e_p[3];
    for (int i = 0; i < 3; ++i) e_p[i] = p_d[i] - rw[i];
    Eigen::Matrix3d Re;
    rotation_error(R_d, rw + 3, Re);
    const Eigen::Vector3d e_o = pinocchio::log3(Re);
    if (G[17] > 0.0) {
      const bool coulomb = P(7, 1) > 0.0;
      for (py::ssize_t i = 0; i < n; ++i) tf_[i] = friction_i(P, i, v[i], coulomb, P(7, 0));
    }
    double n_p = 0.0, n_o = 0.0;
    leader_control(G, e_p, e_o.data(), ref_v, ref_w, ref_a, ref_al, tw, av.data(), v.data(),
                   tf_.data(), tau_cmd_.data(), n_p, n_o);
    const int code = step_into(tau_cmd_.data(), q.data(), v.data(), P, dt, rk4, data_of(tm),
                               tf_step_.data(), ts_step_.data(), data_of<bool>(sat_a),
                               qdd_.data(), data_of(q_new), data_of(v_new));
    py::array qdd_a = fresh({n});
    if (code == kStepBadTau) {
      std::copy(tau_cmd_.data(), tau_cmd_.data() + n, data_of(tm));
    } else {
      accel_rows(qdd_.data(), av.data(), rw);
    }
    std::copy(qdd_.data(), qdd_.data() + n, data_of(qdd_a));
    return py::make_tuple(code, tm, sat_a, q_new, v_new, tool_of(rows), n_p, n_o, qdd_a);
  }

  // The tool state at (q, v, qdd), as leader_step() makes it (the same model update, rows
  // and sums: bitwise its tool for the step's q̈): the fields (p, R, J q̇, ω, J q̈ + J̇q̇
  // linear, angular) as views of one (8, 3) block. For a reader of the leader's joint
  // state, q̈ included (cell.core.tool_kinematics.ToolKinematics).
  py::tuple tool_state(const py::handle& q_in, const py::handle& v_in,
                       const py::handle& qdd_in) {
    const py::ssize_t n = n_;
    if (n != 6)
      throw std::invalid_argument("tool_state: needs 6 joints (gemv6), the model has " +
                                  std::to_string(n));
    py::object k1, k2, k3;
    const CMap q(vector_in(q_in, n, "q", k1), n), v(vector_in(v_in, n, "v", k2), n);
    const double* qdd = vector_in(qdd_in, n, "qdd", k3);
    double tw[6];
    const pinocchio::Motion acc = update_kinematics(q, v, tw);
    py::array rows = fresh({8, 3});
    double* rw = data_of(rows);
    pose_out(rw, rw + 3);
    for (int i = 0; i < 3; ++i) {
      rw[12 + i] = tw[i];
      rw[15 + i] = tw[3 + i];
    }
    accel_rows(qdd, acc.toVector().data(), rw);
    return tool_of(rows);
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
  // ValueError unless the step dt [s] is finite and > 0.
  static void check_dt(double dt) {
    if (!(dt > 0.0 && std::isfinite(dt)))
      throw std::invalid_argument("dt_s must be > 0, got " +
                                  py::repr(py::float_(dt)).cast<std::string>());
  }

  // The model update of kinematics() at (q, v), on data_ and J_: computeAllTerms,
  // updateFramePlacement of the end-effector frame (data_.oMf), its LOCAL_WORLD_ALIGNED
  // Jacobian J_ and forwardKinematics(q, v, 0). Writes twist = J v (6, each row summed over
  // the joints in order) and returns the frame's classical acceleration J̇q̇ (LOCAL_WORLD_
  // ALIGNED).
  pinocchio::Motion update_kinematics(const CMap& q, const CMap& v, double* twist) {
    const CRef qr(q), vr(v), zr(zeros_);
    pinocchio::computeAllTerms(model_, data_, qr, vr);
    pinocchio::updateFramePlacement(model_, data_, ee_);
    J_.setZero();
    pinocchio::getFrameJacobian(model_, data_, ee_, pinocchio::LOCAL_WORLD_ALIGNED, J_);
    for (int i = 0; i < 6; ++i) {
      double s = 0.0;
      for (py::ssize_t j = 0; j < n_; ++j) s += J_(i, j) * v[j];
      twist[i] = s;
    }
    pinocchio::forwardKinematics(model_, data_, qr, vr, zr);
    return pinocchio::getFrameClassicalAcceleration(model_, data_, ee_,
                                                    pinocchio::LOCAL_WORLD_ALIGNED);
  }

  // The tool's acceleration rows of (8, 3) tool rows rw: J q̈ + J̇q̇ (linear, angular) on the
  // last update_kinematics() (J_), dJdq its classical acceleration.
  void accel_rows(const double* qdd, const double* dJdq, double* rw) const {
    double jq[6];
    gemv6(qdd, jq);
    for (int i = 0; i < 3; ++i) {
      rw[18 + i] = jq[i] + dJdq[i];
      rw[21 + i] = jq[3 + i] + dJdq[3 + i];
    }
  }

  // The ToolState fields (p, R, v, ω, a, α) of (8, 3) tool rows: views of the rows.
  static py::tuple tool_of(const py::array& rows) {
    return py::make_tuple(view_of(rows, 0, {3}), view_of(rows, 3, {3, 3}),
                          view_of(rows, 12, {3}), view_of(rows, 15, {3}),
                          view_of(rows, 18, {3}), view_of(rows, 21, {3}));
  }

  // The end-effector pose of the last update_kinematics(): position (3) and rotation (9,
  // row major).
  void pose_out(double* pos, double* rot) const {
    const pinocchio::SE3& T = data_.oMf[ee_];
    for (int i = 0; i < 3; ++i) {
      pos[i] = T.translation()[i];
      for (int j = 0; j < 3; ++j) rot[3 * i + j] = T.rotation()(i, j);
    }
  }

  // out = R_d Rᵀ of row-major R_d, R as numpy's R_d @ R.T sums it through OpenBLAS dgemm
  // (gemm3 of lfc/blas_order.hpp, with its caveat): C_ij = 0 + fma(a_i2, b_2j, fma(a_i1, b_1j,
  // a_i0 b_0j)), b_kj = R_jk.
  static void rotation_error(const double* Rd, const double* R, Eigen::Matrix3d& out) {
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j)
        out(i, j) = 0.0 + std::fma(Rd[3 * i + 2], R[3 * j + 2],
                                   std::fma(Rd[3 * i + 1], R[3 * j + 1],
                                            Rd[3 * i] * R[3 * j]));
  }

  // y = J_ x (6x6) as numpy's J.dot(x) sums it. numpy hands the row-major product to
  // OpenBLAS dgemv, i.e. dgemv_t on the transpose; its Haswell kernels (also Zen's) sum
  // the first 4 columns in a micro-kernel, the products in lanes 0-3, the upper half of
  // the lanes added to the lower one and then the two, onto y = 0; the m & 3 = 2 columns
  // left are C that the compiler contracts into a fused multiply-add:
  //   y_i = (0 + ((a_i0 x_0 + a_i2 x_2) + (a_i1 x_1 + a_i3 x_3))) + fma(a_i4, x_4, a_i5 x_5)
  // (measured bitwise against numpy on 600k random cases, zeros, signs of zero and
  // underflowing products included; as with gemm3, another CPU's kernel may sum in another
  // order).
  void gemv6(const double* x, double* y) const {
    for (int i = 0; i < 6; ++i) {
      const double s =
          (J_(i, 0) * x[0] + J_(i, 2) * x[2]) + (J_(i, 1) * x[1] + J_(i, 3) * x[3]);
      y[i] = (0.0 + s) + std::fma(J_(i, 4), x[4], J_(i, 5) * x[5]);
    }
  }

  // The leader's law: U = k_p e + k_d (ẋ_d − ẋ) (+ f ẍ_d), each half clipped to its norm
  // limit, r = U − J̇q̇, τ = dls_torque(r), minus τ_f when G[17] > 0; n_p = |e_p|,
  // n_o = |e_o|.
  void leader_control(const double* G, const double* e_p, const double* e_o,
                      const double* ref_v, const double* ref_w, const double* ref_a,
                      const double* ref_al, const double* twist, const double* dJdq,
                      const double* v, const double* tau_f, double* tau, double& n_p,
                      double& n_o) {
    double U[6];
    for (int i = 0; i < 3; ++i) {
      U[i] = G[i] * e_p[i] + G[6 + i] * (ref_v[i] - twist[i]);
      U[3 + i] = G[3 + i] * e_o[i] + G[9 + i] * (ref_w[i] - twist[3 + i]);
    }
    const double f = G[12];
    if (f > 0.0) {
      for (int i = 0; i < 3; ++i) {
        U[i] += f * ref_a[i];
        U[3 + i] += f * ref_al[i];
      }
    }
    clip_norm3(U, G[13]);
    clip_norm3(U + 3, G[14]);
    for (int i = 0; i < 6; ++i) U[i] -= dJdq[i];
    dls_torque(G[15], U, v, G[16], tau);
    if (G[17] > 0.0)
      for (py::ssize_t i = 0; i < n_; ++i) tau[i] -= tau_f[i];
    n_p = std::sqrt(e_p[0] * e_p[0] + e_p[1] * e_p[1] + e_p[2] * e_p[2]);
    n_o = std::sqrt(e_o[0] * e_o[0] + e_o[1] * e_o[1] + e_o[2] * e_o[2]);
  }

  // Scale the 3-vector u down to norm `limit` if it is longer.
  static void clip_norm3(double* u, double limit) {
    const double n = std::sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2]);
    if (n > limit) {
      const double k = limit / n;
      for (int i = 0; i < 3; ++i) u[i] = u[i] * k;
    }
  }

  // The damped least-squares torque, on the last update_kinematics():
  // τ = M (Jᵀ y − k_j q̇) + h with (J Jᵀ + λ I) y = r solved by Cholesky (J Jᵀ + λ I = L Lᵀ,
  // L y' = r forward, Lᵀ y = y' backward; M mirrored from its upper triangle).
  void dls_torque(double lam, const double* r, const double* v, double kj, double* tau) {
    const py::ssize_t n = n_;
    double A[6][6], y[6];
    for (int i = 0; i < 6; ++i)
      for (int j = 0; j <= i; ++j) {
        double s = 0.0;
        for (py::ssize_t k = 0; k < n; ++k) s += J_(i, k) * J_(j, k);
        if (i == j) s += lam;
        A[i][j] = s;
      }
    for (int j = 0; j < 6; ++j) {
      double s = A[j][j];
      for (int k = 0; k < j; ++k) s -= A[j][k] * A[j][k];
      const double d = std::sqrt(s);
      A[j][j] = d;
      for (int i = j + 1; i < 6; ++i) {
        double t = A[i][j];
        for (int k = 0; k < j; ++k) t -= A[i][k] * A[j][k];
        A[i][j] = t / d;
      }
    }
    for (int i = 0; i < 6; ++i) {
      double s = r[i];
      for (int k = 0; k < i; ++k) s -= A[i][k] * y[k];
      y[i] = s / A[i][i];
    }
    for (int i = 5; i >= 0; --i) {
      double s = y[i];
      for (int k = i + 1; k < 6; ++k) s -= A[k][i] * y[k];
      y[i] = s / A[i][i];
    }
    for (py::ssize_t k = 0; k < n; ++k) {
      double s = 0.0;
      for (int i = 0; i < 6; ++i) s += J_(i, k) * y[i];
      qdd_des_[k] = s - kj * v[k];
    }
    const Eigen::MatrixXd& M = data_.M;
    for (py::ssize_t i = 0; i < n; ++i) {
      double s = 0.0;
      for (py::ssize_t k = 0; k < n; ++k) s += (i <= k ? M(i, k) : M(k, i)) * qdd_des_[k];
      tau[i] = s + data_.nle[i];
    }
  }

  // The arithmetic of step() into n-vectors: tau_m, tau_f, tau_s and sat at the start,
  // qdd there, q_new and v_new after the step.
  int step_into(const double* tc, const double* q, const double* v, const MatrixIn& P,
                double dt, bool rk4, double* tau_m, double* tau_f, double* tau_s, bool* sat,
                double* qdd, double* q_new, double* v_new) {
    const py::ssize_t n = n_;
    // saturate the command; τ_m, τ_f, τ_s and their sum at the start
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
      // the RK4 combination x + dt/6 (k1 + k4 + 2 (k2 + k3))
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
      // semi-implicit Euler: v' = v + dt a1, q' = q + dt v'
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

  // An RK4 stage: the stage state qs = q + h kq, vs = v + h kv and its torque
  // ts = (tau_m + tau_f(vs)) + tau_s(qs, vs).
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
  // leader_step(): τ_f compensated, the PD's joint accelerations and torque, the step's q̈,
  // τ_f and τ_s at the start
  Eigen::VectorXd tf_, qdd_des_, tau_cmd_, qdd_, tf_step_, ts_step_;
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
  m.attr("GAINS") = kGains;
  py::class_<Arm>(m, "Arm")
      .def(py::init<const std::string&, const std::string&>(), py::arg("model_string"),
           py::arg("ee_frame"))
      .def_property_readonly("nv", &Arm::nv)
      .def("step", &Arm::step, py::arg("tau"), py::arg("q"), py::arg("v"), py::arg("P"),
           py::arg("dt_s"), py::arg("rk4"))
      .def("kinematics", &Arm::kinematics, py::arg("q"), py::arg("v"))
      .def("task_model", &Arm::task_model, py::arg("q"), py::arg("v"))
      .def("leader_step", &Arm::leader_step, py::arg("ref"), py::arg("gains"), py::arg("q"),
           py::arg("v"), py::arg("P"), py::arg("dt_s"), py::arg("rk4"))
      .def("tool_state", &Arm::tool_state, py::arg("q"), py::arg("v"), py::arg("qdd"))
      .def("last_state", &Arm::last_state)
      .def("aba", &Arm::aba_py, py::arg("q"), py::arg("v"), py::arg("tau"))
      .def("crba", &Arm::crba_py, py::arg("q"))
      .def("nle", &Arm::nle_py, py::arg("q"), py::arg("v"))
      .def("model_string", &Arm::model_string);
}
