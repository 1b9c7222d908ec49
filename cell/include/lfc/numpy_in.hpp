// Reading numpy arrays in the extensions' per-tick calls: in place when they are what the
// call needs, else through numpy's conversion. Shared by cell/core/_pin_dynamics.cpp and
// plant_sim/core/_mesh_clearance.cpp (one copy; each includes it in its own namespace).
#pragma once

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <stdexcept>
#include <string>

namespace lfc {

namespace py = pybind11;

// The data of `a` if it is a float64 C-contiguous array of shape (n0,) (n1 < 0) or (n0, n1),
// else null (the per-tick case: read in place, ~20 ns).
inline const double* plain_data(const py::handle& a, py::ssize_t n0, py::ssize_t n1) {
  using api = py::detail::npy_api;
  if (!api::get().PyArray_Check_(a.ptr())) return nullptr;
  auto* ap = py::detail::array_proxy(a.ptr());
  auto* d = py::detail::array_descriptor_proxy(ap->descr);
  const int nd = n1 < 0 ? 1 : 2;
  if (ap->nd != nd || d->type_num != api::NPY_DOUBLE_ ||
      !(ap->flags & api::NPY_ARRAY_C_CONTIGUOUS_) || ap->dimensions[0] != n0 ||
      (nd == 2 && ap->dimensions[1] != n1))
    return nullptr;
  return reinterpret_cast<const double*>(ap->data);
}

// The data of `a` as plain_data, else of numpy's float64 C-contiguous conversion of it (kept
// alive in `keep`); null when numpy cannot convert it to that shape.
inline const double* converted_data(const py::handle& a, py::ssize_t n0, py::ssize_t n1,
                                    py::object& keep) {
  if (const double* p = plain_data(a, n0, n1)) return p;
  // (ensure returns a null array and clears the Python error when numpy cannot convert)
  auto arr = py::array_t<double, py::array::c_style | py::array::forcecast>::ensure(a);
  const int nd = n1 < 0 ? 1 : 2;
  if (!arr || arr.ndim() != nd || arr.shape(0) != n0 || (nd == 2 && arr.shape(1) != n1))
    return nullptr;
  keep = arr;
  return arr.data();
}

// An input vector of n float64 (converted by numpy when it is not one), else ValueError
// naming it (std::invalid_argument, which pybind11 raises as ValueError).
inline const double* vector_in(const py::handle& a, py::ssize_t n, const char* what,
                               py::object& keep) {
  if (const double* p = converted_data(a, n, -1, keep)) return p;
  throw std::invalid_argument(std::string(what) + " must be " + std::to_string(n) +
                              " numbers, got " + py::repr(a).cast<std::string>());
}

// An input of n numbers in any shape (a (6, 1) column too: the monitor takes what its
// callers hold), read in place when it is a flat float64 one, else numpy's float64
// conversion of it (kept alive in `keep`); else ValueError naming it.
inline const double* flat_vector_in(const py::handle& a, py::ssize_t n, const char* what,
                                    py::object& keep) {
  if (const double* p = plain_data(a, n, -1)) return p;
  auto arr = py::array_t<double, py::array::c_style | py::array::forcecast>::ensure(a);
  if (!arr || arr.size() != n) {
    PyErr_Clear();
    throw std::invalid_argument(std::string(what) + " must be " + std::to_string(n) +
                                " numbers, got " + py::repr(a).cast<std::string>());
  }
  keep = arr;
  return arr.data();
}

}  // namespace lfc
