"""Implicit obstacle functions beta(x) and their gradients (thesis ch. 4.1 and 4.3.2).

Every shape of :mod:`cell.core.obstacles` gets an implicit representation (4.1): negative
inside, zero on the boundary, positive outside, evaluated together with its closed-form
gradient for many points at once, in world coordinates for a posed shape
(:func:`evaluate`) or in the shape frame (:func:`evaluate_local`).

Choice of beta (thesis 4.3: "Z is constructed using linear and quadratic arguments such that
grad Z^2 has a globally stable equilibrium where Z = 0"): every bounded primitive is a
quadratic form of a gauge, scaled so that |grad beta| is about 1 on the boundary (beta is then
a first-order signed distance there, which makes the Newton step Z / |grad Z| of the distance
estimator a length in metres):

===============  ============================================================================
half-space       ``beta = z``  (exact signed distance)
sphere           ``beta = (|x|^2 - r^2) / (2 r)``
ellipsoid        ``beta = (s / 2) (sum (x_i / a_i)^2 - 1)``, s = min(a)
superellipsoid   ``beta = (s / 2) (g(x)^2 - 1)``, g the gauge of
                 :func:`cell.core.obstacles.superellipsoid_gauge` (g^2 = sum (x_i/a_i)^2 for
                 e1 = e2 = 1, so it reduces to the ellipsoid), s = min(a)
box              ``Z1(b_x, Z1(b_y, b_z))``, slabs ``b_i = (x_i^2 - h_i^2) / (2 h_i)``,
                 h = size / 2 (the 3-D form of 4.27-4.28)
cylinder         ``Z1(b_r, b_z)``, ``b_r = (x^2 + y^2 - r^2) / (2 r)``,
                 ``b_z = (z^2 - (H/2)^2) / H``
composite        ``Z1`` (intersection, 4.5) or ``Z2`` (union, 4.6) folded right to left (4.4)
===============  ============================================================================

Gradient of a composition: closed form (4.21-4.26), ``grad Z = J_beta^T P``. Two remarks
on the printed thesis: (4.21) and (4.22) have their labels swapped -- from
``Z1(a, b) = a + b + |a - b|`` one gets ``dZ1/da = 1 + sign(a - b)`` and
``dZ2/da = 1 - sign(a - b)`` (the thesis' own example 4.29-4.30 uses the former for Z1);
and the thesis writes ``||a - b||`` for the absolute value. Where ``a == b`` the R-function is
not differentiable; we use ``sign(0) = 0``, i.e. ``phi = 1``, which gives the mean of the two
one-sided gradients.

Besides the per-shape functions, :class:`QuadricBatch`, :class:`SuperellipsoidBatch` and
:class:`GenericBatch` evaluate many *different* shapes at once (row i of the points against
shape i), which is what the vectorised distance estimator needs.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import numpy as np

try:  # the C einsum without the Python dispatcher (several us per call saved)
    from numpy._core._multiarray_umath import c_einsum as _einsum
except ImportError:  # pragma: no cover - other numpy versions
    _einsum = np.einsum

from cell.core.obstacles import (
    Box, Composite, Cylinder, Ellipsoid, HalfSpace, Shape, Sphere, Superellipsoid)

_TINY = 1e-300


class ShapeError(ValueError):
    """Base error of the shapes module (unsupported shape, bad composition)."""


class ImplicitValue(NamedTuple):
    """Value and gradient of an implicit function at N points.

    Attributes:
        value: (N,) Z(x) [m]-like (negative inside, zero on the boundary, positive outside).
        gradient: (N, 3) grad Z(x) [-], same frame as the points.
    """

    value: np.ndarray
    gradient: np.ndarray


# --------------------------------------------------------------------------------------------
# R-functions (4.5, 4.6) and the closed-form gradient of a composition (4.19-4.26)


def z1(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Intersection R-function (4.5): ``Z1(a, b) = a + b + |a - b|`` (= 2 max(a, b))."""
    return a + b + np.abs(a - b)


def z2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Union R-function (4.6): ``Z2(a, b) = a + b - |a - b|`` (= 2 min(a, b))."""
    return a + b - np.abs(a - b)


def _op_sign(op: str) -> float:
    if op == 'intersection':
        return 1.0
    if op == 'union':
        return -1.0
    raise ShapeError(f"op must be 'intersection' or 'union', got {op!r}")


def composition_weights(op: str, betas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Value of the right fold (4.4)/(4.19) and the partials P = dZ/dbeta_i (4.21-4.26).

    ``Z = Z^1(b_1, Z^2(b_2, ..., Z^{k-1}(b_{k-1}, b_k)))``;
    ``phi_i = 1 + s * sign(b_i - Z^{i+1})`` with s = +1 for Z1 and -1 for Z2 (see the module
    docstring for the swapped labels of 4.21/4.22); ``P_i = phi_i prod_{j<i} (2 - phi_j)``,
    ``P_k = prod_{j<k} (2 - phi_j)`` (4.26).

    Args:
        op: 'intersection' (Z1) or 'union' (Z2).
        betas: (k, N) values of the k arguments at N points, k >= 1.

    Returns:
        (Z (N,), P (k, N)).
    """
    s = _op_sign(op)
    b = np.asarray(betas, dtype=float)
    k = b.shape[0]
    if k == 1:
        return b[0].copy(), np.ones_like(b)
    acc = b[k - 1]  # Z^{i+1} while folding from the right
    phis = np.empty((k - 1,) + b.shape[1:])
    for i in range(k - 2, -1, -1):
        diff = b[i] - acc
        phis[i] = 1.0 + s * np.sign(diff)
        acc = b[i] + acc + s * np.abs(diff)
    p = np.empty_like(b)
    carry = np.ones(b.shape[1:])
    for i in range(k - 1):
        p[i] = phis[i] * carry
        carry = carry * (2.0 - phis[i])
    p[k - 1] = carry
    return acc, p


def compose(op: str, values: Sequence[ImplicitValue]) -> ImplicitValue:
    """Compose implicit functions with Z1/Z2 (4.4-4.6); gradient ``J_beta^T P`` (4.24)."""
    if len(values) == 0:
        raise ShapeError('compose needs at least one argument')
    betas = np.stack([v.value for v in values])
    z, p = composition_weights(op, betas)
    grads = np.stack([v.gradient for v in values])  # (k, N, 3) = J_beta rows per point
    return ImplicitValue(z, _einsum('kn,knj->nj', p, grads))


# --------------------------------------------------------------------------------------------
# primitives in the shape frame


def _quadric(x: np.ndarray, inv_a2: np.ndarray, scale: float) -> ImplicitValue:
    """``scale / 2 * (sum inv_a2_j x_j^2 - 1)`` and its gradient."""
    q = (x * x) @ inv_a2
    return ImplicitValue(0.5 * scale * (q - 1.0), scale * x * inv_a2)


def _slab(x: np.ndarray, axis: int, half: float) -> ImplicitValue:
    """``(x_axis^2 - h^2) / (2 h)``: the slab |x_axis| <= h (4.27-4.28)."""
    xi = x[:, axis]
    g = np.zeros_like(x)
    g[:, axis] = xi / half
    return ImplicitValue((xi * xi - half * half) / (2.0 * half), g)


def _superellipsoid(x: np.ndarray, semi_axes: np.ndarray, e1: float,
                    e2: float) -> ImplicitValue:
    """``s/2 (g^2 - 1)`` with g the superellipsoid gauge; closed-form gradient.

    ``u = |x|/a``, ``r = ||(u1, u2)||_p2``, ``g = ||(r, u3)||_p1`` with p = 2/e; each p-norm is
    evaluated max-normalised, and ``d||v||_p / dv_i = (v_i / ||v||_p)^(p-1)`` (0 at v = 0).
    """
    a = semi_axes
    s = float(a.min())
    p1, p2 = 2.0 / e1, 2.0 / e2
    u = np.abs(x) / a
    r, dr1, dr2 = _pnorm_grad(u[:, 0], u[:, 1], p2)
    g, dgr, dg3 = _pnorm_grad(r, u[:, 2], p1)
    dg = np.stack([dgr * dr1, dgr * dr2, dg3], axis=1) * np.sign(x) / a
    return ImplicitValue(0.5 * s * (g * g - 1.0), (s * g)[:, None] * dg)


def _pnorm_grad(a: np.ndarray, b: np.ndarray,
                p: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    m = np.maximum(a, b)
    pos = m > 0.0
    safe = np.where(pos, m, 1.0)
    ta, tb = a / safe, b / safe
    n = np.where(pos, (ta ** p + tb ** p) ** (1.0 / p), 1.0)  # in [1, 2^(1/p)] where m > 0
    na = np.where(pos, (ta / n) ** (p - 1.0), 0.0)
    nb = np.where(pos, (tb / n) ** (p - 1.0), 0.0)
    return m * n, na, nb


def evaluate_local(shape: Shape, points: np.ndarray) -> ImplicitValue:
    """Implicit function and gradient of a shape at points given in the shape frame.

    Args:
        shape: any shape of :mod:`cell.core.obstacles`.
        points: (N, 3) [m] in the shape frame.

    Returns:
        :class:`ImplicitValue` with the gradient in the shape frame.
    """
    x = np.asarray(points, dtype=float).reshape(-1, 3)
    if isinstance(shape, HalfSpace):
        g = np.zeros_like(x)
        g[:, 2] = 1.0
        return ImplicitValue(x[:, 2].copy(), g)
    if isinstance(shape, Sphere):
        r = shape.radius_m
        return _quadric(x, np.full(3, 1.0 / (r * r)), r)
    if isinstance(shape, Ellipsoid):
        a = np.asarray(shape.semi_axes_m)
        return _quadric(x, 1.0 / (a * a), float(a.min()))
    if isinstance(shape, Superellipsoid):
        return _superellipsoid(x, np.asarray(shape.semi_axes_m), shape.e1, shape.e2)
    if isinstance(shape, Box):
        h = 0.5 * np.asarray(shape.size_m)
        return compose('intersection', [_slab(x, i, float(h[i])) for i in range(3)])
    if isinstance(shape, Cylinder):
        r = shape.radius_m
        radial = _quadric(x, np.array([1.0 / (r * r), 1.0 / (r * r), 0.0]), r)
        return compose('intersection', [radial, _slab(x, 2, 0.5 * shape.height_m)])
    if isinstance(shape, Composite):
        parts = []
        for child, pose in shape.children:
            m = np.array(pose)
            rot, pos = m[:3, :3], m[:3, 3]
            local = (x - pos) @ rot
            v = evaluate_local(child, local)
            parts.append(ImplicitValue(v.value, v.gradient @ rot.T))
        return compose(shape.op, parts)
    raise ShapeError(f'not a shape: {shape!r}')


def evaluate(shape: Shape, pose: np.ndarray, points: np.ndarray) -> ImplicitValue:
    """Implicit function and gradient of a posed shape at world points (thesis 4.1).

    For a moving, rotating obstacle pass its pose at the time of interest:
    ``x_local = R^T (x - p)``, ``grad_world = R grad_local``.

    Args:
        shape: the shape.
        pose: (4, 4) world <- shape.
        points: (N, 3) world points [m].

    Returns:
        :class:`ImplicitValue` with the gradient in the world frame.
    """
    m = np.asarray(pose, dtype=float)
    rot, pos = m[:3, :3], m[:3, 3]
    local = (np.asarray(points, dtype=float).reshape(-1, 3) - pos) @ rot
    v = evaluate_local(shape, local)
    return ImplicitValue(v.value, v.gradient @ rot.T)


def beta(shape: Shape, pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Value only of :func:`evaluate` -> (N,)."""
    return evaluate(shape, pose, points).value


def classify(shape: Shape, pose: np.ndarray, points: np.ndarray,
             tol: float = 1e-9) -> np.ndarray:
    """Classify world points by (4.1): -1 interior, 0 boundary (|Z| <= tol), +1 exterior."""
    z = beta(shape, pose, points)
    out = np.sign(z).astype(int)
    out[np.abs(z) <= tol] = 0
    return out


# --------------------------------------------------------------------------------------------
# batches: row i of the points against shape i (for the vectorised estimator)


class QuadricBatch:
    """Spheres, ellipsoids, boxes and cylinders evaluated together, one shape per row.

    Each shape is a right fold of up to three quadric terms
    ``t_k = c_k (sum_j w_kj x_j^2 - 1)`` (sphere/ellipsoid: one term; cylinder: radial + slab;
    box: three slabs). The Z1 fold of 4.4 is ``Z1(t_1, Z1(t_2, t_3)) = max(2 t_1, 4 t_2,
    4 t_3)`` (Z1 = 2 max), so the batch keeps a per-term factor and takes the max; the
    gradient is that of the active term (4.21-4.26 with phi in {0, 2}; at exact ties the
    batch takes the first maximal term instead of the mean of :func:`compose`, a set of
    measure zero). Values and gradients equal :func:`evaluate_local` of each shape.
    """

    def __init__(self, shapes: Sequence[Shape] | None = None, *,
                 _arrays: tuple[np.ndarray, ...] | None = None) -> None:
        """Pack the shapes (sphere, ellipsoid, box, cylinder) row by row."""
        if _arrays is not None:
            self.weight, self.coef, self.bias, self.size, self.axis = _arrays
            return
        shapes = list(shapes or [])
        m = len(shapes)
        weight = np.zeros((m, 3, 3))
        coef = np.zeros((m, 3))
        bias = np.full((m, 3), -1e300)
        size = np.zeros((m, 3))
        axis = np.zeros((m, 3, 3))
        for i, shape in enumerate(shapes):
            for k, (w, c, f) in enumerate(_quadric_terms(shape)):
                weight[i, k] = w
                coef[i, k] = f * c
                bias[i, k] = -f * c
                size[i, k] = 1.0 / math.sqrt(float(w.max()))
                axis[i, k, int(np.argmax(w))] = 1.0
        self.weight = weight
        self.coef = coef
        self.bias = bias
        self.size = size  # length scale of each term (its smallest semi-axis) [m]
        self.axis = axis  # unit axis of that smallest semi-axis (fallback direction)

    def __len__(self) -> int:
        """Number of rows."""
        return self.weight.shape[0]

    def take(self, rows: np.ndarray) -> QuadricBatch:
        """Sub-batch of the given rows."""
        return QuadricBatch(_arrays=(self.weight[rows], self.coef[rows], self.bias[rows],
                                     self.size[rows], self.axis[rows]))

    @property
    def hessian_diag(self) -> np.ndarray:
        """(M, 3, 3): diagonal of the (constant) Hessian of each folded term, ``2 c_k w_k``."""
        h = self.__dict__.get('_hessian_diag')
        if h is None:  # the batch is immutable: computed once
            h = 2.0 * self.coef[:, :, None] * self.weight
            self._hessian_diag = h
        return h

    @property
    def valid(self) -> np.ndarray:
        """(M, 3) bool: which term slots are used."""
        return self.coef > 0.0

    def evaluate(self, x: np.ndarray) -> ImplicitValue:
        """Z and grad Z (shape frame) of row i at point x[i]; x (M, 3) [m]."""
        terms = _einsum('mkj,mj->mk', self.weight, x * x) * self.coef + self.bias
        k = terms.argmax(axis=1)
        rows = np.arange(x.shape[0])
        z = terms[rows, k]
        grad = (2.0 * self.coef[rows, k])[:, None] * self.weight[rows, k] * x
        return ImplicitValue(z, grad)

    def evaluate_terms(self, x: np.ndarray) -> QuadricTerms:
        """Like :meth:`evaluate`, plus every folded term's value and gradient."""
        q = _einsum('mkj,mj->mk', self.weight, x * x)
        terms = q * self.coef + self.bias
        k = terms.argmax(axis=1)
        rows = np.arange(x.shape[0])
        tgrad = (2.0 * self.coef)[:, :, None] * self.weight * x[:, None, :]
        return QuadricTerms(terms[rows, k], tgrad[rows, k], terms, tgrad, k, q)


class QuadricTerms(NamedTuple):
    """Output of :meth:`QuadricBatch.evaluate_terms`.

    Attributes:
        value: (M,) Z.
        gradient: (M, 3) grad Z (the active term's).
        term_value: (M, 3) folded terms f_k t_k (unused slots: -1e300).
        term_gradient: (M, 3, 3) their gradients (unused slots: 0).
        active: (M,) index of the active (maximal) term.
        term_q: (M, 3) the quadratic forms ``q_k = sum_j w_kj x_j^2`` (q < 1 inside term k;
            ``size_k (1 - sqrt(q_k))`` is the exact depth for slabs, spheres and the
            cylinder's radial term).
    """

    value: np.ndarray
    gradient: np.ndarray
    term_value: np.ndarray
    term_gradient: np.ndarray
    active: np.ndarray
    term_q: np.ndarray


def _quadric_terms(shape: Shape) -> list[tuple[np.ndarray, float, float]]:
    """(weights w (3,), coefficient c, fold factor f) of each term, see QuadricBatch."""
    if isinstance(shape, Sphere):
        r = shape.radius_m
        return [(np.full(3, 1.0 / (r * r)), 0.5 * r, 1.0)]
    if isinstance(shape, Ellipsoid):
        a = np.asarray(shape.semi_axes_m)
        return [(1.0 / (a * a), 0.5 * float(a.min()), 1.0)]
    if isinstance(shape, Box):
        h = 0.5 * np.asarray(shape.size_m)
        out = []
        for i, f in enumerate((2.0, 4.0, 4.0)):
            w = np.zeros(3)
            w[i] = 1.0 / (h[i] * h[i])
            out.append((w, 0.5 * float(h[i]), f))
        return out
    if isinstance(shape, Cylinder):
        r, hh = shape.radius_m, 0.5 * shape.height_m
        return [(np.array([1.0 / (r * r), 1.0 / (r * r), 0.0]), 0.5 * r, 2.0),
                (np.array([0.0, 0.0, 1.0 / (hh * hh)]), 0.5 * hh, 2.0)]
    raise ShapeError(f'not a quadric shape: {shape!r}')


def is_quadric(shape: Shape) -> bool:
    """True for the shapes :class:`QuadricBatch` handles."""
    return isinstance(shape, (Sphere, Ellipsoid, Box, Cylinder))


class SuperellipsoidBatch:
    """Superellipsoids with per-row semi-axes and exponents (same beta as evaluate_local)."""

    def __init__(self, shapes: Sequence[Superellipsoid] | None = None, *,
                 _arrays: tuple[np.ndarray, ...] | None = None) -> None:
        """Pack the superellipsoids row by row."""
        if _arrays is not None:
            self.inv_a, self.scale, self.p1, self.p2, self.axis = _arrays
            return
        shapes = list(shapes or [])
        for s in shapes:
            if not isinstance(s, Superellipsoid):
                raise ShapeError(f'not a superellipsoid: {s!r}')
        a = np.array([s.semi_axes_m for s in shapes], dtype=float).reshape(-1, 3)
        self.inv_a = 1.0 / a
        self.axis = np.eye(3)[a.argmin(axis=1)] if len(shapes) else np.zeros((0, 3))
        self.scale = a.min(axis=1) if len(shapes) else np.zeros(0)
        self.p1 = np.array([2.0 / s.e1 for s in shapes])
        self.p2 = np.array([2.0 / s.e2 for s in shapes])

    def __len__(self) -> int:
        """Number of rows."""
        return self.inv_a.shape[0]

    def take(self, rows: np.ndarray) -> SuperellipsoidBatch:
        """Sub-batch of the given rows."""
        return SuperellipsoidBatch(_arrays=(self.inv_a[rows], self.scale[rows],
                                            self.p1[rows], self.p2[rows], self.axis[rows]))

    def evaluate(self, x: np.ndarray) -> ImplicitValue:
        """Z and grad Z (shape frame) of row i at point x[i]; x (M, 3) [m]."""
        u = np.abs(x) * self.inv_a
        r, dr1, dr2 = _pnorm_grad_rows(u[:, 0], u[:, 1], self.p2)
        g, dgr, dg3 = _pnorm_grad_rows(r, u[:, 2], self.p1)
        dg = np.stack([dgr * dr1, dgr * dr2, dg3], axis=1) * np.sign(x) * self.inv_a
        return ImplicitValue(0.5 * self.scale * (g * g - 1.0), (self.scale * g)[:, None] * dg)


def _pnorm_grad_rows(a: np.ndarray, b: np.ndarray,
                     p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    m = np.maximum(a, b)
    pos = m > 0.0
    safe = np.where(pos, m, 1.0)
    ta, tb = a / safe, b / safe
    n = np.where(pos, (ta ** p + tb ** p) ** (1.0 / p), 1.0)
    pm1 = p - 1.0
    na = np.where(pos, (ta / n) ** pm1, 0.0)
    nb = np.where(pos, (tb / n) ** pm1, 0.0)
    return m * n, na, nb


class GenericBatch:
    """Any shapes (e.g. intersection composites) evaluated row by row via evaluate_local.

    Rows that share a shape object are evaluated in one vectorised call.
    """

    def __init__(self, shapes: Sequence[Shape]) -> None:
        """Keep the shapes and group rows by shape."""
        self.shapes = list(shapes)
        groups: dict[int, list[int]] = {}
        keep: dict[int, Shape] = {}
        for i, s in enumerate(self.shapes):
            groups.setdefault(id(s), []).append(i)
            keep[id(s)] = s
        self._groups = [(keep[k], np.array(v, dtype=int)) for k, v in groups.items()]

    def __len__(self) -> int:
        """Number of rows."""
        return len(self.shapes)

    def take(self, rows: np.ndarray) -> GenericBatch:
        """Sub-batch of the given rows."""
        return GenericBatch([self.shapes[int(i)] for i in rows])

    def evaluate(self, x: np.ndarray) -> ImplicitValue:
        """Z and grad Z (shape frame) of row i at point x[i]; x (M, 3) [m]."""
        z = np.empty(x.shape[0])
        g = np.empty_like(x)
        for shape, rows in self._groups:
            v = evaluate_local(shape, x[rows])
            z[rows] = v.value
            g[rows] = v.gradient
        return ImplicitValue(z, g)
